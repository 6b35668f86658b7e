"""Batched evaluation (`eval.batched`): the long-term harness's results for a policy without the CMG,
many tasks a step."""

from __future__ import annotations

from pathlib import Path

import pytest

from aod_lerobot.errors import AODInputError
from aod_lerobot.eval import run_long_term
from aod_lerobot.eval.agents import LeRobotAgent, make_agent
from aod_lerobot.eval.batched import run_batched


def _same(spec_or_agent: object, scan: Path, tasks: int | str, batch_size: int, resolution: tuple[int, int] | None = None) -> list:
    agent = make_agent(spec_or_agent) if isinstance(spec_or_agent, str) else spec_or_agent
    res = resolution or getattr(agent, "resolution", (160, 90))
    a, ra = run_long_term(agent, [scan], tasks_per_scene=tasks, seed=2, resolution=res, progress=False)
    b, rb = run_batched(agent, [scan], tasks_per_scene=tasks, seed=2, resolution=res, batch_size=batch_size, progress=False)
    assert len(ra) == len(rb)
    for x, y in zip(ra, rb, strict=True):
        assert (x.index, x.start, x.target, x.success, x.failure, x.path_length, x.path, x.actions, x.optimal_length) == (
            y.index, y.start, y.target, y.success, y.failure, y.path_length, y.path, y.actions, y.optimal_length)  # fmt: skip
    for key in ("sr", "spl", "apl", "failures", "tasks", "sr_first_quarter", "sr_last_quarter"):
        assert a[key] == pytest.approx(b[key], nan_ok=True) if isinstance(a[key], float) else a[key] == b[key], key
    assert b["evaluation"] == "batched" and "adt" not in b and (b["adt_batched"] > 0 or b["successes"] == 0)
    return rb


def test_batched_equals_the_harness_on_30_and_45_degree_scans(bc_checkpoint: Path, synth_root: Path, synth_root8: Path) -> None:
    for scan in (synth_root / "Home_002_1", synth_root8 / "Home_003_1"):
        results = _same(str(bc_checkpoint), scan, "all", batch_size=64)
        assert len({r.failure for r in results} - {""}) >= 2  # the rules of more than one way to fail
        assert all(r.success for r in _same("expert", scan, 40, batch_size=16))


def test_batched_keeps_each_rows_recurrent_state(gail_dataset: Path, synth_root: Path) -> None:
    """GAIL-AOD's LSTM (an untrained, deterministic one without the CMG feature): finished tasks leave the
    batch and the others' LSTM rows stay theirs (`keep_rows`)."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.policies.gail_aod.configuration_gail_aod import GAILAODConfig

    ds = LeRobotDataset("local/gail_test", root=gail_dataset)
    torch.manual_seed(0)  # initial weights whose tasks end at different steps (some draws say done at once everywhere)
    cfg = GAILAODConfig(device="cpu", use_cmg_feature=False, action_selection="argmax")
    policy = make_policy(cfg, ds_meta=ds.meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    agent = LeRobotAgent.from_policy(policy, pre, post)
    results = _same(agent, synth_root / "Home_002_1", 60, batch_size=32, resolution=(80, 45))
    assert len({r.path_length for r in results}) > 1  # rows left the batch at different steps


def test_a_sampling_policy_repeats_its_evaluation_and_leaves_the_callers_rng(gail_dataset: Path, synth_root: Path, synth_root8: Path) -> None:
    """`action_selection=sample` draws from torch's RNG: each evaluator seeds a fork of it per scan from the task
    seed, so the same evaluation gives the same tasks' outcomes twice, another task seed other draws, and the
    caller's stream (a training validating between updates) goes on as if no evaluation had run."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.policies.gail_aod.configuration_gail_aod import GAILAODConfig

    ds = LeRobotDataset("local/gail_test", root=gail_dataset)
    torch.manual_seed(0)
    cfg = GAILAODConfig(device="cpu", use_cmg_feature=False, action_selection="sample")
    policy = make_policy(cfg, ds_meta=ds.meta)
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    agent = LeRobotAgent.from_policy(policy, pre, post)
    for scan, run in ((synth_root / "Home_002_1", run_long_term), (synth_root / "Home_002_1", run_batched), (synth_root8 / "Home_003_1", run_batched)):
        kw = {"tasks_per_scene": 30, "resolution": (80, 45), "progress": False}
        torch.manual_seed(7)
        expected = torch.rand(3)
        torch.manual_seed(7)
        first = [r.actions for r in run(agent, [scan], seed=1, **kw)[1]]
        where = (scan.parent.name, run.__name__)
        assert torch.equal(torch.rand(3), expected), where  # the caller's stream, untouched
        again = [r.actions for r in run(agent, [scan], seed=1, **kw)[1]]
        other = [r.actions for r in run(agent, [scan], seed=2, **kw)[1]]
        assert first == again, where
        assert len({len(a) for a in first}) > 1, where  # drawn, not one action everywhere
        assert other != first, where  # another task seed: other tasks and other draws


def test_batched_done_rules(bc_dataset: Path, synth_root: Path) -> None:
    """An aod_bc whose head says done almost everywhere (tasks never start at a goal): done farther than
    the goal distance fails as the harness rules it (done at a goal: the expert above)."""
    import torch
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.avdb.scene import DONE
    from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig

    ds = LeRobotDataset("local/aod_bc_test", root=bc_dataset)
    torch.manual_seed(0)
    cfg = AODBCConfig(device="cpu", dropout=0.0, done_from_distance=False)  # done from the head alone
    policy = make_policy(cfg, ds_meta=ds.meta)
    with torch.no_grad():
        policy.head[-1].bias[DONE] += 3.0  # done, unless the inputs push hard the other way
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    results = _same(LeRobotAgent.from_policy(policy, pre, post), synth_root / "Home_002_1", "all", batch_size=128, resolution=(80, 45))
    assert sum(r.failure == "done_too_far" for r in results) > len(results) / 2


def test_batched_refuses_what_needs_the_harness(synth_root: Path) -> None:
    from aod_lerobot.cmg import CMGAgent

    for agent in (make_agent("random"), CMGAgent(make_agent("expert"))):
        with pytest.raises(AODInputError, match="batched evaluation runs"):
            run_batched(agent, [synth_root / "Home_002_1"], tasks_per_scene=3, progress=False)


def test_cli_batched(bc_checkpoint: Path, synth_root: Path, tmp_path: Path) -> None:
    import json

    from aod_lerobot.cli import main

    args = ["eval", "--policy", str(bc_checkpoint), "--scenes", str(synth_root / "Home_002_1"), "--tasks-per-scene", "30"]
    assert main([*args, "--out", str(tmp_path / "h")]) == 0
    assert main([*args, "--batched", "--out", str(tmp_path / "b")]) == 0
    h, b = (json.loads((tmp_path / d / "results.json").read_text()) for d in ("h", "b"))
    assert h["sr"] == b["sr"] and h["failures"] == b["failures"] and b["evaluation"] == "batched"
    assert main([*args, "--batched", "--cmg", "--out", str(tmp_path / "x")]) == 2  # the memory needs the harness
    assert main([*args, "--batched", "--view-veto", "0.25", "--out", str(tmp_path / "v")]) == 0
    assert json.loads((tmp_path / "v" / "results.json").read_text())["policy"].endswith("+view-veto0.25")
    assert main([*args, "--batched", "--view-veto", "0", "--view-occlusion", "--out", str(tmp_path / "o")]) == 0
    assert json.loads((tmp_path / "o" / "results.json").read_text())["policy"].endswith("+view-veto0+occlusion")
    assert main([*args, "--batched", "--view-occlusion", "--out", str(tmp_path / "n")]) == 2  # occlusion is part of the veto
    assert main(["eval", "--policy", "forward", "--scenes", str(synth_root / "Home_002_1"), "--view-veto", "0.25", "--out", str(tmp_path / "f")]) == 2


def test_the_harness_runs_a_saved_policys_encoder_once_per_image(bc_checkpoint: Path, synth_root: Path) -> None:
    """A saved policy's encoder output is kept per image (`LeRobotAgent._features`): the same decisions as
    running it at every step, and at most one encoder pass per distinct image visited."""
    scan = synth_root / "Home_002_1"
    runs = {}
    for cached in (False, True):
        agent = LeRobotAgent(bc_checkpoint)
        if not cached:
            agent._features = None
        calls = []
        encoder = agent.policy.encoder
        hook = encoder.register_forward_hook(lambda module, args, out, calls=calls: calls.append(out.shape[0]))
        _, results = run_long_term(agent, [scan], tasks_per_scene=30, seed=1, resolution=agent.resolution, progress=False)
        hook.remove()
        runs[cached] = ([(r.path, r.actions, r.failure) for r in results], sum(calls), {i for r in results for i in r.path[:-1]})
    assert runs[True][0] == runs[False][0]
    decisions = sum(len(actions) for _, actions, _ in runs[False][0])
    assert runs[False][1] == decisions and runs[True][1] <= len(runs[True][2]) < decisions


def test_a_sample_of_tasks_encodes_only_the_images_its_robots_reach(bc_checkpoint: Path, synth_root: Path) -> None:
    """`EncodedOnVisit`: each image the first time a robot stands there, once; the same results as the
    encoder's output on the whole scan handed in at once."""
    from aod_lerobot.envs.aod_env import LoadedScan

    agent = LeRobotAgent(bc_checkpoint)
    scan = synth_root / "Home_002_1"
    encoded: list[int] = []
    encode = agent.encode_images

    def counted(pixels, task):  # noqa: ANN001, ANN202
        encoded.append(len(pixels))
        return encode(pixels, task)

    agent.encode_images = counted
    lazy, lazy_results = run_batched(agent, [scan], tasks_per_scene=4, seed=1, resolution=agent.resolution, progress=False)
    visited = {name for r in lazy_results for name in r.path}
    pixels = LoadedScan(scan, tuple(agent.resolution), 1.0, True).pixels
    assert sum(encoded) <= 1 + len(visited) and sum(encoded) < len(pixels) / 4  # the probe, then each image decided at, once
    agent.encode_images = encode
    whole = {scan.name: encode(pixels, "x")}
    full, full_results = run_batched(agent, [scan], tasks_per_scene=4, seed=1, resolution=agent.resolution, progress=False, image_features=whole)
    assert [(r.path, r.actions, r.failure) for r in lazy_results] == [(r.path, r.actions, r.failure) for r in full_results] and lazy["sr"] == full["sr"]
