from __future__ import annotations

from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from aod_lerobot.avdb import ACTIONS, MOVES
from aod_lerobot.avdb.state import STATE_DIM
from aod_lerobot.envs import ENV_ID, AODEnv
from aod_lerobot.expert import ExpertPlanner

# 12 headings of 30 degrees (ours) and 8 of 45 with plain walls (the paper's real scene): the env may
# depend on neither heading count nor texture.
SCANS = {"12x30": ("synth_root", ["Home_001_1", "Home_002_1"]), "8x45": ("synth_root8", ["Home_003_1"])}


@pytest.mark.parametrize("kind", SCANS)
def test_check_env(kind: str, request: pytest.FixtureRequest) -> None:
    from gymnasium.utils.env_checker import check_env

    root, names = SCANS[kind]
    env = gym.make(ENV_ID, scene_dirs=[request.getfixturevalue(root) / names[0]])
    check_env(env.unwrapped, skip_render_check=True)


@pytest.mark.parametrize("kind", SCANS)
def test_expert_replay_succeeds_and_rules_hold(kind: str, request: pytest.FixtureRequest) -> None:
    root, names = SCANS[kind]
    env = AODEnv([request.getfixturevalue(root) / n for n in names])
    for seed in range(15):
        obs, info = env.reset(seed=seed)
        assert obs["pixels"].shape == (90, 160, 3) and obs["agent_pos"].shape == (STATE_DIM,)
        planner = ExpertPlanner(env._scan.tasks)
        path = planner.optimal(env.current_image, env.target_id)
        for u, v in zip(path[:-1], path[1:], strict=True):
            a = int(np.nonzero(env.scene.pointers[u] == v)[0][0])
            obs, r, term, trunc, info = env.step(a)
            assert not term and not trunc, info
        obs, r, term, trunc, info = env.step(ACTIONS.index("done"))
        assert term and info["is_success"] and r == 1.0 and info["distance"] <= 1.0


def test_failures(synth_root: Path) -> None:
    env = AODEnv(synth_root / "Home_001_1", max_steps=3)
    env.reset(seed=0)
    s = env.scene
    blocked = np.argwhere(s.pointers < 0)
    i, k = blocked[0]
    task = next(t for t in env._scan.tasks.tasks() if t.start)  # any target for the reset
    env.reset(options={"start": s.image_names[i], "target": task.target})
    *_, term, _, info = env.step(int(k))
    assert term and info["failure"] == "collision" and not info["is_success"]
    env.reset(seed=1)
    *_, term, _, info = env.step(ACTIONS.index("done"))
    assert term and info["failure"] in {"done_too_far", "done_without_target"}
    relaxed = AODEnv(synth_root / "Home_001_1", max_steps=3, keep_in_view=False)
    relaxed.reset(seed=2)
    rot = MOVES.index("rotate_ccw")
    out = [relaxed.step(rot) for _ in range(3)]
    assert out[-1][3] and out[-1][4]["failure"] == "max_steps"


def test_losing_the_target_ends_the_task(detour_scan: Path) -> None:
    start = {"start": "000910000010101.jpg", "target": "hunts_sauce"}
    env = AODEnv(detour_scan)
    env.reset(options=start)
    *_, term, trunc, info = env.step(MOVES.index("forward"))  # into A, where the target is hidden
    assert term and not trunc and info["failure"] == "target_lost" and not info["is_success"]
    np.testing.assert_allclose(info["odometry"], [0.3, 0.0, 0.0], atol=1e-6)
    relaxed = AODEnv(detour_scan, keep_in_view=False)
    relaxed.reset(options=start)
    *_, term, trunc, info = relaxed.step(MOVES.index("forward"))
    assert not term and not trunc and info["failure"] == ""
    relaxed.step(MOVES.index("forward"))
    *_, term, _, info = relaxed.step(ACTIONS.index("done"))  # G: in view and 0.8 m away
    assert term and info["is_success"]


def test_registered_on_import_without_torch() -> None:
    import subprocess
    import sys

    code = (
        "import sys, gymnasium as gym, aod_lerobot; "
        "assert 'aod_lerobot/AOD-v0' in gym.registry; "
        "assert 'torch' not in sys.modules and 'lerobot' not in sys.modules, 'import aod_lerobot pulled in torch or lerobot'; "
        "print('ok')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_gym_make_with_module_prefix(synth_root: Path) -> None:
    env = gym.make("aod_lerobot:aod_lerobot/AOD-v0", scene_dirs=[synth_root / "Home_001_1"])
    obs, _ = env.reset(seed=0)
    assert obs["pixels"].shape == (90, 160, 3)


def test_torchrl_wrapper_and_parallel(synth_root: Path) -> None:
    from torchrl.envs import GymWrapper
    from torchrl.envs.utils import check_env_specs

    env = GymWrapper(AODEnv([synth_root / "Home_001_1"]))
    check_env_specs(env)
    vec = gym.vector.SyncVectorEnv([lambda: AODEnv([synth_root / "Home_001_1"]) for _ in range(2)])
    obs, _ = vec.reset(seed=0)
    assert obs["pixels"].shape == (2, 90, 160, 3)
    vec.step(np.array([4, 5]))


def test_unknown_target(synth_root: Path) -> None:
    env = AODEnv(synth_root / "Home_001_1")
    with pytest.raises(KeyError, match="valid targets"):
        env.reset(options={"start": "000110000010101.jpg", "target": "nope"})


def test_torchrl_parallel_env(synth_root: Path) -> None:
    from functools import partial

    from torchrl.envs import ParallelEnv

    penv = ParallelEnv(2, partial(_wrapped, str(synth_root / "Home_001_1")), mp_start_method="fork")
    try:
        td = penv.rollout(3, break_when_any_done=False)
        assert td.batch_size[0] == 2 and td["pixels"].shape[-3:] == (90, 160, 3)
    finally:
        penv.close()


def _wrapped(scan: str):  # noqa: ANN202 - a picklable env factory for ParallelEnv
    from torchrl.envs import GymWrapper

    return GymWrapper(AODEnv(scan))
