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


@pytest.fixture(scope="session")
def bc_dataset(synth_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small optimal-expert LeRobot dataset of home 1 scan 1 (repo id local/aod_bc_test)."""
    from aod_lerobot.datasets import export_dataset
    from aod_lerobot.expert import generate, write_trajectories
    from aod_lerobot.expert.generate import write_trajectory_meta

    tmp = tmp_path_factory.mktemp("bcds")
    report = generate([synth_root / "Home_001_1"], "optimal", max_tasks=60, seed=0, progress=False)
    traj = tmp / "opt.jsonl"
    write_trajectories(traj, report.trajectories)
    write_trajectory_meta(traj, [synth_root / "Home_001_1"], report, 1.0)
    return Path(export_dataset(traj, "local/aod_bc_test", tmp / "ds", resolution=(80, 45), progress=False)["root"])


@pytest.fixture(scope="session")
def bc_checkpoint(bc_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`aod_bc` trained for a few steps by stock lerobot-train; returns its pretrained_model folder."""
    import subprocess
    import sys

    out = tmp_path_factory.mktemp("bctrain") / "run"
    exe = Path(sys.executable).with_name("lerobot-train")
    cmd = [
        str(exe), "--policy.type=aod_bc", "--policy.discover_packages_path=aod_lerobot", "--dataset.repo_id=local/aod_bc_test",
        f"--dataset.root={bc_dataset}", "--steps=30", "--batch_size=16", f"--output_dir={out}", "--policy.push_to_hub=false",
        "--policy.device=cpu", "--save_freq=30", "--log_freq=10", "--num_workers=0", "--wandb.enable=false",
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out / "checkpoints" / "last" / "pretrained_model"
