"""The batched env against the gym env it mirrors: the same observations, rewards, terminations,
truncations and successes for the same actions from the same starts, episode after episode (partial
resets, the CMG living across a scan's episodes), on a 12 x 30 degree scan and an 8 x 45 degree
untextured one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from aod_lerobot.avdb.scene import ACTIONS
from aod_lerobot.cmg.memory import CMGConfig
from aod_lerobot.envs.aod_env import AODEnv
from aod_lerobot.envs.batched import FAILURES, BatchedAODEnv, load_tables
from aod_lerobot.envs.rewards import BoxReward, ClassificationReward, RewardConfig, TensorReward
from aod_lerobot.envs.wrappers import BatchedCMG, CMGObservation

RES = (80, 45)


def _features(scans: list[Path]) -> dict[str, np.ndarray]:
    """Stand-in per-image features: any table works, the env only gathers its rows."""
    from aod_lerobot.avdb.scene import load_scene

    return {p.name: np.random.default_rng(len(p.name)).random((len(load_scene(p)), 5)).astype(np.float32) for p in scans}


def _gym(scan: Path, reward: RewardConfig, classifier: object, max_steps: int, keep_in_view: bool, feats: dict) -> object:
    env = CMGObservation(AODEnv([scan], resolution=RES, max_steps=max_steps, keep_in_view=keep_in_view, image_features=feats), CMGConfig())
    return BoxReward(env, reward) if reward.kind == "box" else ClassificationReward(env, reward, classifier)


def _run_parity(scans: list[Path], *, kind: str, max_steps: int, keep_in_view: bool, n_envs: int = 6, steps: int = 60, seed: int = 0) -> int:
    """Drive both envs with the same actions (mostly the expert's, some random) for `steps` batched steps;
    returns how many episodes ended. Every quantity both report must be equal."""
    from aod_lerobot.envs.classifier import InstanceClassifier

    torch.manual_seed(0)
    classifier = InstanceClassifier(crop=16, width=8)
    reward = RewardConfig(kind=kind, discount=0.9)  # the potential form: gamma Phi(o') - Phi(o) on both backends
    feats = _features(scans)
    tables = load_tables(scans, resolution=RES, keep_in_view=keep_in_view, view_features=feats, cmg_views=True, oracle=True,
                         classifier=classifier if kind == "classification" else None)  # fmt: skip
    env = BatchedAODEnv(tables, n_envs, max_steps=max_steps, keep_in_view=keep_in_view, reward=TensorReward(reward), cmg=BatchedCMG(CMGConfig()), seed=seed)
    gyms = [_gym(scans[i % len(scans)], reward, classifier, max_steps, keep_in_view, feats) for i in range(n_envs)]
    rng = np.random.default_rng(seed)

    def start(i: int, td: TensorDict) -> dict:
        scan, image = env.image_name(int(env.current_image[i]))
        target = gyms[i].unwrapped.scan(scan).scene.id_to_name[int(env.target_id[i])]
        obs, _ = gyms[i].reset(options={"scene": scan, "start": image, "target": target})
        return obs

    def same_obs(obs: dict, td: TensorDict, i: int) -> None:
        assert np.array_equal(obs["agent_pos"], td["observation.state"][i].numpy())
        assert np.array_equal(obs["view_features"], td["observation.view_features"][i].numpy())
        assert int(obs["target_id"][0]) == int(td["observation.target_id"][i])
        np.testing.assert_array_equal(obs["cmg"], td["observation.cmg"][i].numpy())

    td = env.reset()
    for i in range(n_envs):
        same_obs(start(i, td), td, i)
    ended = 0
    for _ in range(steps):
        expert = td["expert_action"].reshape(-1)
        action = torch.where((torch.from_numpy(rng.random(n_envs)) < 0.8) & (expert >= 0), expert, torch.from_numpy(rng.integers(0, len(ACTIONS), n_envs)))
        td["action"] = action
        out, td = env.step_and_maybe_reset(td)
        nxt = out["next"]
        for i, g in enumerate(gyms):
            obs, r, term, trunc, info = g.step(int(action[i]))
            same_obs(obs, nxt, i)
            assert np.float32(r) == nxt["reward"][i].item()
            assert (term, trunc, info["is_success"]) == (nxt["terminated"][i].item(), nxt["truncated"][i].item(), nxt["is_success"][i].item())
            assert info["failure"] == FAILURES[int(nxt["failure"][i])]
            if term or trunc:  # the batched env reset this env inside the batch: the gym env starts the same task
                ended += 1
                same_obs(start(i, td), td, i)
    return ended


@pytest.mark.parametrize("kind", ["box", "classification"])
def test_parity_on_a_12x30_scan(synth_root: Path, kind: str) -> None:
    assert _run_parity([synth_root / "Home_001_1", synth_root / "Home_002_1"], kind=kind, max_steps=8, keep_in_view=True) >= 20


def test_parity_on_an_8x45_untextured_scan(synth_root8: Path) -> None:
    scans = [synth_root8 / "Home_003_1"]
    assert _run_parity(scans, kind="box", max_steps=8, keep_in_view=True) >= 20
    assert _run_parity(scans, kind="box", max_steps=5, keep_in_view=False, seed=1) >= 20  # relaxed view rule: max_steps truncates


def test_specs_and_task_sampling(synth_root: Path) -> None:
    from torchrl.envs.utils import check_env_specs

    scans = [synth_root / "Home_001_1", synth_root / "Home_002_1"]
    tables = load_tables(scans, resolution=RES, view_features=_features(scans), pixels=True, cmg_views=True, oracle=True)
    env = BatchedAODEnv(tables, 8, cmg=BatchedCMG(), seed=3)
    check_env_specs(env)
    assert env.rollout(5, break_when_any_done=False)["pixels"].shape == (8, 5, RES[1], RES[0], 3)
    # Env i samples the tasks of scan i mod 2, from AODEnv's own task list, reproducibly from its seed.
    big = BatchedAODEnv(tables, 400, seed=0)
    big.reset()
    names = [big.image_name(int(g)) for g in big.current_image]
    assert {s for s, _ in names[0::2]} == {"Home_001_1"} and {s for s, _ in names[1::2]} == {"Home_002_1"}
    gym_tasks = {(t.start, t.target_id) for t in AODEnv([scans[0]]).scan("Home_001_1").task_list}
    assert {(n, int(t)) for (_, n), t in zip(names[0::2], big.target_id[0::2], strict=True)} <= gym_tasks
    again = BatchedAODEnv(tables, 400, seed=0)
    again.reset()
    assert torch.equal(again.current_image, big.current_image)
    # Explicit tasks.
    k = big.task_index("Home_002_1", *next((t.start, t.target) for t in AODEnv([scans[1]]).scan("Home_002_1").task_list))
    td = big.reset(TensorDict({"task_index": torch.full((400,), k)}, [400]))
    assert big.image_name(int(big.current_image[7]))[0] == "Home_002_1" and td["observation.state"].unique(dim=0).shape[0] == 1


def test_an_env_with_several_scans_resets_into_each_of_them(synth_root: Path) -> None:
    """Fewer envs than scans (as `aod train` runs on a split of many homes): each env's episodes are spread
    over all of its scans, not kept in the first one."""
    from collections import Counter

    from aod_lerobot.envs.configuration_avdb import AVDBEnvConfig
    from aod_lerobot.rl.envs import make_env

    scans = [synth_root / "Home_001_1", synth_root / "Home_001_2", synth_root / "Home_002_1"]
    cfg = AVDBEnvConfig(scene_dirs=[str(s) for s in scans], observation_width=RES[0], observation_height=RES[1])
    env = make_env(cfg, num_envs=2, parallel=False, max_steps=10, pixels=False, image_features=_features(scans), backend="batched", seed=0)
    base = env.base_env
    seen = [Counter(), Counter()]
    for _ in range(60):
        env.reset()
        for i, g in enumerate(base.current_image.tolist()):
            seen[i][base.image_name(g)[0]] += 1
    assert set(seen[0]) == {"Home_001_1", "Home_002_1"} and set(seen[1]) == {"Home_001_2"}, seen
    assert min(seen[0].values()) >= 15, seen  # uniform over the env's scans


def test_expert_action_table_is_the_optimal_strategy(synth_root8: Path) -> None:
    from aod_lerobot.avdb.tasks import SceneTasks
    from aod_lerobot.expert.strategies import ExpertPlanner
    from aod_lerobot.expert.trajectory import action_between

    (tables,) = load_tables([synth_root8 / "Home_003_1"], oracle=True)
    st = SceneTasks(tables.scene)
    planner = ExpertPlanner(st)
    for k, tid in enumerate(tables.targets):
        for start, target in tables.tasks[:40]:
            if target != k:
                continue
            path = planner.optimal(int(start), int(tid))
            got = [int(tables.expert_action[k, u]) for u in path]
            want = [ACTIONS.index(action_between(tables.scene, u, v)) for u, v in zip(path[:-1], path[1:], strict=True)] + [ACTIONS.index("done")]
            assert got == want
