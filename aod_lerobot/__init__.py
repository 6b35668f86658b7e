"""aod_lerobot: long-term active object detection (GAIL-AOD + CMG) on LeRobot, torchrl and gymnasium."""

__version__ = "0.1.0"
