"""In-memory expert data: the windows lerobot-train would give a policy, and samples stratified by scan."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import torch


def test_in_memory_windows_equal_lerobots(gail_dataset: Path) -> None:
    from lerobot.datasets.factory import resolve_delta_timestamps
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from aod_lerobot.datasets.windows import InMemoryFrames, delta_indices
    from aod_lerobot.policies.gail_aod.configuration_gail_aod import GAILAODConfig

    meta = LeRobotDataset("local/gail_test", root=gail_dataset).meta
    for window in (1, 4, 8):
        cfg = GAILAODConfig(window=window)
        stock = LeRobotDataset("local/gail_test", root=gail_dataset, delta_timestamps=resolve_delta_timestamps(cfg, meta))
        frames = InMemoryFrames(stock, list(meta.features))  # images and strings too
        deltas = delta_indices(cfg, frames.keys)
        # Episode starts and ends (padding on both sides of the clamp) and frames in between.
        rows = torch.tensor([0, 1, len(stock) - 1, *torch.randint(len(stock), (29,)).tolist()])
        want = torch.utils.data.default_collate([stock[int(i)] for i in rows])
        got = frames.batch(rows, deltas)
        assert set(want) == set(got)
        for key, value in want.items():
            if isinstance(value, torch.Tensor):
                assert got[key].dtype == value.dtype and torch.equal(got[key], value), key
            else:
                assert list(got[key]) == list(value), key
        assert window == 1 or want["observation.state_is_pad"].any()


def test_expert_samples_keep_each_scans_share(synth_root: Path) -> None:
    from aod_lerobot.expert import generate
    from aod_lerobot.expert.sample import stratified_counts, stratified_sample

    scans = [synth_root / "Home_001_1", synth_root / "Home_001_2", synth_root / "Home_002_1"]
    full = generate(scans, "optimal", progress=False)
    tasks = Counter(t.scene for t in full.trajectories)
    for n in (50, 333):
        sample = stratified_sample(full.trajectories, n, lambda t: t.scene, seed=4)
        got = Counter(t.scene for t in sample)
        assert len(sample) == n and len(set(map(id, sample))) == n
        for scan, count in tasks.items():
            assert abs(got[scan] / n - count / len(full.trajectories)) <= 1 / n + 1e-9, scan
    # `aod expert generate --max-tasks` draws so too; an ordered sample takes the same tasks whatever the list's order.
    capped = Counter(t.scene for t in generate(scans, "optimal", max_tasks=90, seed=1, progress=False).trajectories)
    assert sum(capped.values()) == 90 and all(abs(capped[s] / 90 - c / len(full.trajectories)) < 0.02 for s, c in tasks.items())
    key = lambda t: (t.scene, t.start, t.target)  # noqa: E731
    a = stratified_sample(full.trajectories, 60, lambda t: t.scene, order=key)
    b = stratified_sample(full.trajectories[::-1], 60, lambda t: t.scene, order=key)
    assert sorted(map(key, a)) == sorted(map(key, b))
    assert stratified_counts([5, 3, 2], 5) == [3, 1, 1] and sum(stratified_counts([7, 7, 7], 10)) == 10


def test_a_frame_store_grown_in_two_appends_gives_the_windows_of_the_whole(gail_dataset: Path) -> None:
    """DAgger's aggregate grows by `append`: the windows of episodes added later must read their own
    frames (episode bounds counted after the frames already stored), as if stored at once."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from aod_lerobot.datasets.windows import FrameStore, InMemoryFrames, delta_indices
    from aod_lerobot.policies.gail_aod.configuration_gail_aod import GAILAODConfig

    whole = InMemoryFrames(LeRobotDataset("local/gail_test", root=gail_dataset))
    episode = whole.columns["episode_index"].long()
    lengths = torch.bincount(episode).tolist()
    tasks = [int(whole.columns["task_index"][episode == e][0]) for e in range(len(lengths))]
    half = len(lengths) // 2
    cut = sum(lengths[:half])

    def part(a: int, b: int) -> dict:
        return {k: (whole.columns[k][a:b] if k not in whole.strings else list(whole.columns[k][a:b])) for k in whole.keys}

    grown = FrameStore(part(0, cut), lengths[:half], tasks[:half], whole.task_names, strings=whole.strings)
    grown.append(part(cut, whole.n), lengths[half:], tasks[half:])
    deltas = delta_indices(GAILAODConfig(window=4), whole.keys)
    # Every frame of the second batch (its episodes' first frames pad their windows), and some of the first.
    rows = torch.cat([torch.arange(cut, whole.n), torch.arange(0, cut, 7)])
    want, got = whole.batch(rows, deltas), grown.batch(rows, deltas)
    assert set(want) == set(got)
    for key, value in want.items():
        if isinstance(value, torch.Tensor):
            assert torch.allclose(got[key].to(value.dtype), value), key
        else:
            assert list(got[key]) == list(value), key
    assert want["observation.state_is_pad"][: whole.n - cut].any()
