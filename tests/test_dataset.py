from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from aod_lerobot.avdb import ACTIONS, load_scene
from aod_lerobot.avdb.state import STATE_DIM, state_vector
from aod_lerobot.avdb.tasks import SceneTasks
from aod_lerobot.datasets import export_dataset, pull_dataset
from aod_lerobot.expert import generate, write_trajectories
from aod_lerobot.expert.generate import write_trajectory_meta


@pytest.fixture(scope="module")
def exported(synth_root: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, list]:
    tmp = tmp_path_factory.mktemp("ds")
    report = generate([synth_root / "Home_001_1", synth_root / "Home_002_1"], "optimal", max_tasks=25, seed=4, progress=False)
    traj = tmp / "opt.jsonl"
    write_trajectories(traj, report.trajectories)
    write_trajectory_meta(traj, [synth_root / "Home_001_1", synth_root / "Home_002_1"], report, 1.0)
    root = tmp / "aod_opt"
    export_dataset(traj, "local/aod_opt", root, resolution=(80, 45), progress=False)
    return traj, root, report.trajectories


def test_loads_with_lerobot_and_batches(exported: tuple[Path, Path, list]) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    _, root, trajs = exported
    ds = LeRobotDataset("local/aod_opt", root=root)
    assert ds.num_episodes == len(trajs)
    assert ds.num_frames == len(ds) == sum(len(t) for t in trajs)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=16, shuffle=False)))
    assert batch["observation.image"].shape == (16, 3, 45, 80)
    assert batch["observation.state"].shape == (16, STATE_DIM)
    assert batch["action"].dtype == torch.int64
    # Frame 0 is the first state of the first trajectory, with its action and its strings.
    t0 = trajs[0]
    assert batch["scene"][0] == t0.scene and batch["image_name"][0] == t0.images[0] and batch["task"][0] == t0.target
    assert int(batch["action"][0]) == ACTIONS.index(t0.actions[0])
    last = ds[len(t0) - 1]
    assert int(last["action"]) == ACTIONS.index("done")


def test_state_layout_and_card(exported: tuple[Path, Path, list], synth_root: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    _, root, trajs = exported
    ds = LeRobotDataset("local/aod_opt", root=root)
    scene = load_scene(synth_root / trajs[0].scene)
    expected = state_vector(SceneTasks(scene), scene.index[trajs[0].images[0]], trajs[0].target_id)
    np.testing.assert_allclose(ds[0]["observation.state"].numpy(), expected, atol=1e-6)
    assert np.all((expected[:4] >= 0) & (expected[:4] <= 1)) and expected[2] > expected[0]
    meta = json.loads((root / "meta" / "aod_lerobot.json").read_text())
    assert meta["actions"] == list(ACTIONS) and meta["strategy"] == "optimal" and meta["generator_seed"] == 3
    card = (root / "README.md").read_text()
    assert "optimal" in card and "rotate_ccw" in card and "pose_cos" in card and "target_distance" in card and "aod_lerobot.synth" in card


def test_pull_from_local_snapshot_offline(exported: tuple[Path, Path, list], monkeypatch: pytest.MonkeyPatch) -> None:
    # No Hub is reachable here: a dataset already at `root` must load without any network access.
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    _, root, trajs = exported
    ds = pull_dataset("local/aod_opt", root)
    assert ds.num_episodes == len(trajs)


def test_interrupted_export_leaves_no_dataset(exported: tuple[Path, Path, list], tmp_path: Path) -> None:
    traj, _, _ = exported
    lines = traj.read_text().splitlines()
    bad = json.loads(lines[1])
    bad["images"][0] = "000199999990101.jpg"
    broken = tmp_path / "broken.jsonl"
    broken.write_text(lines[0] + "\n" + json.dumps(bad) + "\n")
    Path(f"{broken}.meta.json").write_text(Path(f"{traj}.meta.json").read_text())
    with pytest.raises(ValueError, match="trajectory 2"):
        export_dataset(broken, "local/broken", tmp_path / "ds", progress=False)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.jsonl", "broken.jsonl.meta.json"]


def test_a_killed_exports_leftovers_are_removed(exported: tuple[Path, Path, list], tmp_path: Path) -> None:
    traj, _, _ = exported
    stale = tmp_path / ".again.abc123.tmp"
    (stale / "dataset").mkdir(parents=True)
    other = tmp_path / ".other.abc123.tmp"
    other.mkdir()
    export_dataset(traj, "local/again", tmp_path / "again", resolution=(80, 45), progress=False)
    assert not stale.exists() and other.exists() and (tmp_path / "again" / "meta" / "info.json").is_file()


def test_fast_writer_gives_the_dataset_lerobots_writer_gives(exported: tuple[Path, Path, list], tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    traj, fast_root, _ = exported  # the fixture uses the default (fast) writer
    slow_root = tmp_path / "slow"
    export_dataset(traj, "local/slow", slow_root, resolution=(80, 45), progress=False, writer="lerobot")
    fast, slow = LeRobotDataset("local/aod_opt", root=fast_root), LeRobotDataset("local/slow", root=slow_root)
    assert fast.meta.info.features == slow.meta.info.features
    assert (fast.num_episodes, fast.num_frames, fast.meta.total_tasks) == (slow.num_episodes, slow.num_frames, slow.meta.total_tasks)
    for i in range(len(slow)):
        a, b = fast[i], slow[i]
        assert a.keys() == b.keys()
        for k in a:
            assert torch.equal(a[k], b[k]) if isinstance(a[k], torch.Tensor) else a[k] == b[k], (i, k)
    for key, stats in slow.meta.stats.items():
        for stat in ("min", "max", "mean", "count"):
            np.testing.assert_allclose(fast.meta.stats[key][stat], stats[stat], rtol=1e-6, atol=1e-6, err_msg=f"{key} {stat}")
        np.testing.assert_allclose(fast.meta.stats[key]["std"], stats["std"], rtol=1e-3, atol=1e-3, err_msg=f"{key} std")
    assert list(fast.meta.episodes["length"]) == list(slow.meta.episodes["length"])
