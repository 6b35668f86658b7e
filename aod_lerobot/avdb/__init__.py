"""The AVDB scene format: reading scan folders, the STN, and writing the same layout."""

from aod_lerobot.avdb.errors import AVDBFormatError
from aod_lerobot.avdb.scene import ACTION_INDEX, ACTIONS, DONE, MOVES, Box, Scene, find_scans, load_scene

__all__ = ["ACTIONS", "ACTION_INDEX", "DONE", "MOVES", "AVDBFormatError", "Box", "Scene", "find_scans", "load_scene"]
