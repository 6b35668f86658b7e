from __future__ import annotations

from pathlib import Path

import pytest

from aod_lerobot.avdb.synth import SynthConfig, make_homes

# Small homes keep the suite fast on 2 cores while running every real code path.
SMALL = SynthConfig(size=(3.6, 3.0), rotations=12, resolution=(160, 90), n_objects=8)


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Home 1 (scans 1 and 2) and home 2 (scan 1) at 12 headings."""
    root = tmp_path_factory.mktemp("avdb")
    make_homes(root, [1], [1, 2], seed=3, cfg=SMALL, workers=1, progress=False)
    make_homes(root, [2], [1], seed=3, cfg=SMALL, workers=1, progress=False)
    return root


@pytest.fixture(scope="session")
def synth_root8(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One home at 8 headings of 45 degrees, like the paper's own real scene."""
    root = tmp_path_factory.mktemp("avdb8")
    cfg = SynthConfig(size=(3.6, 3.0), rotations=8, resolution=(160, 90), n_objects=8)
    make_homes(root, [3], [1], seed=5, cfg=cfg, workers=1, progress=False)
    return root
