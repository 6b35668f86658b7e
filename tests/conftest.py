from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from aod_lerobot.avdb.synth import SynthConfig, make_homes
from aod_lerobot.avdb.writer import ImageRecord, ScanWriter

# Under pytest-xdist (scripts/test.sh), each worker's torch and the trainings it starts (lerobot-train) share
# the cores with the other workers: one worker's threads on each core, not every worker's on all of them.
if os.environ.get("PYTEST_XDIST_WORKER_COUNT"):
    _threads = str(max(1, (os.cpu_count() or 1) // int(os.environ["PYTEST_XDIST_WORKER_COUNT"])))
    os.environ.setdefault("OMP_NUM_THREADS", _threads)
    import torch

    torch.set_num_threads(int(os.environ["OMP_NUM_THREADS"]))

# Small homes keep the suite fast on 2 cores while running every real code path.
SMALL = SynthConfig(size=(3.6, 3.0), rotations=12, resolution=(160, 90), n_objects=8)


def once_per_run(tmp_path_factory: pytest.TempPathFactory, name: str, build: Callable[[Path], Path]) -> Path:
    """`build(folder)` once for the whole run, its result read by every test that asks for it.

    Under pytest-xdist a session fixture is per worker: each worker would render the same scans and train the
    same checkpoint again. The first worker to ask builds it in the run's shared temporary folder; the others
    wait on its lock and read the folder. Nothing in the suite writes into these folders after they are built.
    """
    if not os.environ.get("PYTEST_XDIST_WORKER"):
        return build(tmp_path_factory.mktemp(name))
    from filelock import FileLock

    shared = tmp_path_factory.getbasetemp().parent  # the run's folder, above every worker's own
    root, built = shared / name, shared / f"{name}.built"
    with FileLock(str(shared / f"{name}.lock")):
        if not built.is_file():  # a worker whose build failed left no marker: build afresh
            shutil.rmtree(root, ignore_errors=True)
            root.mkdir()
            built.write_text(str(build(root).relative_to(root)))
    return root / built.read_text()


def _homes(root: Path) -> Path:
    make_homes(root, [1], [1, 2], seed=3, cfg=SMALL, workers=1, progress=False)
    make_homes(root, [2], [1], seed=3, cfg=SMALL, workers=1, progress=False)
    return root


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Home 1 (scans 1 and 2) and home 2 (scan 1) at 12 headings."""
    return once_per_run(tmp_path_factory, "avdb", _homes)


@pytest.fixture(scope="session")
def synth_root8(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One home at 8 headings of 45 degrees, like the paper's own real scene: a diagonal move is sqrt(2)
    times a straight one, and its walls are plain (views of different places look alike)."""
    cfg = SynthConfig(size=(3.6, 3.0), rotations=8, resolution=(160, 90), n_objects=8, textured=False)

    def build(root: Path) -> Path:
        make_homes(root, [3], [1], seed=5, cfg=cfg, workers=1, progress=False)
        return root

    return once_per_run(tmp_path_factory, "avdb8", build)


@pytest.fixture(scope="session")
def bc_dataset(synth_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small optimal-expert LeRobot dataset of home 1 scan 1 (repo id local/aod_bc_test)."""
    from aod_lerobot.datasets import export_dataset
    from aod_lerobot.expert import generate, write_trajectories
    from aod_lerobot.expert.generate import write_trajectory_meta

    def build(tmp: Path) -> Path:
        report = generate([synth_root / "Home_001_1"], "optimal", max_tasks=60, seed=0, progress=False)
        traj = tmp / "opt.jsonl"
        write_trajectories(traj, report.trajectories)
        write_trajectory_meta(traj, [synth_root / "Home_001_1"], report, 1.0)
        return Path(export_dataset(traj, "local/aod_bc_test", tmp / "ds", resolution=(80, 45), progress=False)["root"])

    return once_per_run(tmp_path_factory, "bcds", build)


@pytest.fixture(scope="session")
def gail_dataset(synth_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Optimal-expert data of home 1 scan 1 with the CMG feature (repo id local/gail_test), 80x45."""
    from aod_lerobot.datasets import export_dataset
    from aod_lerobot.expert import generate, write_trajectories
    from aod_lerobot.expert.generate import write_trajectory_meta

    def build(tmp: Path) -> Path:
        report = generate([synth_root / "Home_001_1"], "optimal", max_tasks=60, seed=1, progress=False)
        traj = tmp / "opt.jsonl"
        write_trajectories(traj, report.trajectories)
        write_trajectory_meta(traj, [synth_root / "Home_001_1"], report, 1.0)
        return Path(export_dataset(traj, "local/gail_test", tmp / "ds", resolution=(80, 45), cmg_feature=True, progress=False)["root"])

    return once_per_run(tmp_path_factory, "gailds", build)


@pytest.fixture(scope="session")
def bc_checkpoint(bc_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`aod_bc` trained for a few steps by stock lerobot-train; returns its pretrained_model folder."""
    import subprocess
    import sys

    def build(tmp: Path) -> Path:
        out = tmp / "run"
        exe = Path(sys.executable).with_name("lerobot-train")
        cmd = [
            str(exe), "--policy.type=aod_bc", "--policy.discover_packages_path=aod_lerobot", "--dataset.repo_id=local/aod_bc_test",
            f"--dataset.root={bc_dataset}", "--steps=30", "--batch_size=16", f"--output_dir={out}", "--policy.push_to_hub=false",
            "--policy.device=cpu", "--save_freq=30", "--log_freq=10", "--num_workers=0", "--wandb.enable=false",
        ]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        return out / "checkpoints" / "last" / "pretrained_model"

    return once_per_run(tmp_path_factory, "bctrain", build)


def hand_scan(root: Path, name: str, records: list[ImageRecord], depth_mm: dict[str, int], present: list[str]) -> Path:
    """A scan written by hand through the AVDB writer: blank images, each with a uniform depth."""
    w = ScanWriter(root, name)
    rgb = np.zeros((60, 80, 3), np.uint8)
    for r in records:
        w.write_pixels(r.name, rgb, np.full((60, 80), depth_mm.get(r.name, 2000), np.uint16))
        w.add(r)
    return w.close(present)


@pytest.fixture(scope="session")
def detour_scan(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A scan where the only shortest path loses the target and a longer one keeps it.

    Positions S (0, 0), A (0.3, 0), G (0.6, 0) and, 0.3 m to the left, B, C, D; four headings each.
    Facing +x, the target (hunts_sauce, id 12) is in view from S, B, C, D and G but hidden from A; G
    is within 1 m of it. From S facing +x: S -> A -> G (2 moves, A out of view) or
    S -> B -> C -> D -> G (left, forward, forward, right: 4 moves, all in view). There is no move
    from C to A, so every other way through A is longer.
    """
    import math

    from aod_lerobot.avdb.scene import difficulty_of

    pos = {"S": (0.0, 0.0), "A": (0.3, 0.0), "G": (0.6, 0.0), "B": (0.0, 0.3), "C": (0.3, 0.3), "D": (0.6, 0.3)}
    keys = list(pos)
    name = {(p, k): f"00091{keys.index(p) * 4 + k + 1:06d}0101.jpg" for p in keys for k in range(4)}
    # Translations facing +x (heading 0): forward +x, backward -x, left +y, right -y.
    moves = {("S", "forward"): "A", ("A", "forward"): "G", ("A", "backward"): "S", ("G", "backward"): "A",
             ("S", "left"): "B", ("B", "right"): "S", ("B", "forward"): "C", ("C", "backward"): "B",
             ("C", "forward"): "D", ("D", "backward"): "C", ("D", "right"): "G", ("G", "left"): "D",
             ("A", "left"): "C"}  # fmt: skip
    box = [20, 20, 50, 45, 12, difficulty_of(30, 25)]
    records = []
    for p in keys:
        for k in range(4):
            ptr = {"rotate_ccw": name[p, (k + 1) % 4], "rotate_cw": name[p, (k - 1) % 4]}
            if k == 0:
                ptr.update({m: name[q, 0] for (src, m), q in moves.items() if src == p})
            boxes = [box] if k == 0 and p != "A" else []
            records.append(ImageRecord(name[p, k], *pos[p], k * math.pi / 2, 1.0, boxes, ptr))
    root = tmp_path_factory.mktemp("detour")
    return hand_scan(root, "Home_009_1", records, {name["G", 0]: 800}, ["hunts_sauce"])


def target_box_logit_change(policy_dir: Path, scan: Path, n_starts: int = 8) -> float:
    """The largest change of a saved policy's action logits when only the target box of its observation
    moves (mirrored left-right), at the first task starts of `scan`, through the policy's own saved
    preprocessor as `aod eval` runs it: 0 means the policy never sees which object it is asked for."""
    import torch
    from lerobot.envs.utils import preprocess_observation

    from aod_lerobot.envs import AODEnv
    from aod_lerobot.eval.agents import LeRobotAgent

    agent = LeRobotAgent(policy_dir)
    policy = agent.policy
    env = AODEnv([scan], resolution=agent.resolution)
    env.reset(seed=0)

    def logits(obs: dict) -> torch.Tensor:
        batch = preprocess_observation({"pixels": obs["pixels"][None], "agent_pos": obs["agent_pos"][None]})
        batch["task"] = [env.task_description]
        if agent.uses_cmg_feature:
            batch["observation.cmg"] = torch.zeros(1, *policy.config.input_features["observation.cmg"].shape)
        batch = agent.pre(batch)
        policy.reset()
        with torch.no_grad():
            return policy.logits(batch) if hasattr(policy, "logits") else policy.step(batch)

    change = 0.0
    for task in env.task_list[:n_starts]:
        obs, _ = env.reset(options={"scene": task.scene, "start": task.start, "target": task.target})
        x1, y1, x2, y2 = obs["agent_pos"][:4].tolist()
        moved = {**obs, "agent_pos": obs["agent_pos"].copy()}
        moved["agent_pos"][:4] = [1.0 - x2, y1, 1.0 - x1, y2]
        if abs(x1 + x2 - 1.0) < 0.05:  # a box near the centre barely moves when mirrored: shrink it instead
            moved["agent_pos"][:4] = [x1, y1, (x1 + x2) / 2, (y1 + y2) / 2]
        assert torch.equal(logits(obs), logits(obs))  # deterministic: any change below is the box's
        change = max(change, float((logits(obs) - logits(moved)).abs().max()))
    return change


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    # The slowest tests first (a stable sort keeps the rest in order): under pytest-xdist, a long test that
    # starts last keeps one worker busy while the others are done.
    items.sort(key=lambda item: item.get_closest_marker("slow") is None)
