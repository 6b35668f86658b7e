"""Synthetic homes written in the AVDB layout (the embedded default for demos, tests and benchmarks)."""

from aod_lerobot.avdb.synth.generate import SynthConfig, generate_scan, home_layout, make_homes, make_split

__all__ = ["SynthConfig", "generate_scan", "home_layout", "make_homes", "make_split"]
