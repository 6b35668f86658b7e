"""Inputs beyond the paper's: the target's distance from depth, its identity, and BC's history."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from aod_lerobot.avdb import MOVES
from aod_lerobot.avdb.instances import AVDB_INSTANCES
from aod_lerobot.avdb.state import DISTANCE, STATE_NAMES
from aod_lerobot.envs import AODEnv
from aod_lerobot.errors import AODInputError


def test_distance_is_the_depth_the_task_reads(detour_scan: Path, synth_root: Path) -> None:
    env = AODEnv(detour_scan, keep_in_view=False)
    obs, _ = env.reset(options={"start": "000910000010101.jpg", "target": "hunts_sauce"})
    assert obs["target_id"].tolist() == [AVDB_INSTANCES["hunts_sauce"]]
    np.testing.assert_allclose(obs["agent_pos"][DISTANCE], [2.0, 1.0])  # S: in view, 2 m of depth in its box
    obs, *_ = env.step(MOVES.index("forward"))  # A: the target is hidden, so its distance is unknown
    np.testing.assert_array_equal(obs["agent_pos"][DISTANCE], [0.0, 0.0])
    obs, *_ = env.step(MOVES.index("forward"))  # G: 0.8 m
    np.testing.assert_allclose(obs["agent_pos"][DISTANCE], [0.8, 1.0])
    # On a generated home, the entry is the task's own distance wherever the target is in view.
    env = AODEnv(synth_root / "Home_001_1")
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        d = env._scan.tasks.targets[env.target_id].distance[env.current_image]
        assert obs["agent_pos"][DISTANCE][1] == 1.0 and obs["agent_pos"][DISTANCE][0] == pytest.approx(d)


def _bc(root: Path, **kw: object):  # noqa: ANN202
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig

    policy = make_policy(AODBCConfig(device="cpu", dropout=0.0, **kw), ds_meta=LeRobotDatasetMetadata("local/aod_bc_test", root=root))
    return policy.eval()


def test_identity_comes_from_the_task(bc_dataset: Path) -> None:
    from aod_lerobot.policies.encoders import target_ids

    policy = _bc(bc_dataset, use_identity=True)
    batch = {"observation.image": torch.rand(2, 3, 45, 80), "observation.state": torch.rand(2, len(STATE_NAMES))}
    a = policy.logits({**batch, "task": ["hunts_sauce", "hunts_sauce"]})
    b = policy.logits({**batch, "task": ["coca_cola_glass_bottle", "hunts_sauce"]})
    assert not torch.allclose(a[0], b[0]) and torch.allclose(a[1], b[1])
    by_id = {"observation.target_id": torch.tensor([[AVDB_INSTANCES["coca_cola_glass_bottle"]], [AVDB_INSTANCES["hunts_sauce"]]])}
    torch.testing.assert_close(target_ids(by_id, (2,)), target_ids({"task": ["coca_cola_glass_bottle", "hunts_sauce"]}, (2,)))
    with pytest.raises(AODInputError, match="name no AVDB instance"):
        policy.logits({**batch, "task": ["a red mug", "hunts_sauce"]})
    with pytest.raises(AODInputError, match="neither a task string"):
        policy.logits(batch)
    assert _bc(bc_dataset).logits({**batch, "task": ["a red mug", "x"]}).shape == (2, 7)  # the paper's policy ignores it


def test_distance_input_refuses_an_older_dataset(bc_dataset: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    from aod_lerobot.policies.checks import check_dataset

    meta = LeRobotDatasetMetadata("local/aod_bc_test", root=bc_dataset)
    policy = _bc(bc_dataset, use_distance=True)
    assert policy.state_mlp[0].in_features == 12
    features = {k: dict(v) for k, v in meta.features.items()}
    features["observation.state"].update(shape=(14,), names=STATE_NAMES[:14])  # the layout before the distance entries
    with pytest.raises(AODInputError, match="target_distance") as err:
        check_dataset(policy, SimpleNamespace(features=features, root=meta.root))
    assert "re-export" in str(err.value) and str(meta.root) in str(err.value)
    with pytest.raises(AODInputError, match="target_distance"):  # the default reads the distance too
        check_dataset(_bc(bc_dataset), SimpleNamespace(features=features, root=meta.root))
    check_dataset(_bc(bc_dataset, use_distance=False), SimpleNamespace(features=features, root=meta.root))  # the paper's inputs are all there


def test_history_acts_as_it_trains(bc_dataset: Path) -> None:
    # select_action, one frame at a time from a task's start, sees what a training window of lerobot's
    # delta indices sees (the padded past reads as zeros in both).
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    policy = _bc(bc_dataset, history=2)
    single = LeRobotDataset("local/aod_bc_test", root=bc_dataset)
    delta = {k: [i / single.fps for i in policy.config.observation_delta_indices] for k in ("observation.image", "observation.state", "action")}
    windows = LeRobotDataset("local/aod_bc_test", root=bc_dataset, delta_timestamps=delta)
    episode = single.hf_dataset.select_columns(["episode_index"]).with_format("torch")[:]["episode_index"]
    n = int((episode == episode[0]).sum())
    assert n >= 3
    loss, _ = policy.forward({k: v[None] if isinstance(v, torch.Tensor) else [v] for k, v in windows[n - 1].items()})
    assert torch.isfinite(loss)
    policy.reset()
    for t in range(n):
        expected = policy.logits({k: v[None] for k, v in windows[t].items() if isinstance(v, torch.Tensor)})
        frame = single[t]
        decided = policy.action_scores({k: frame[k][None] for k in ("observation.image", "observation.state")})  # select_action's argmax
        policy._actions[-1] = torch.nn.functional.one_hot(frame["action"].long().view(1), 7).float()  # the expert's, as in training
        torch.testing.assert_close(decided, expected, atol=1e-5, rtol=1e-5)


def test_lerobot_train_with_every_input_then_eval(bc_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    # "BC + all": stock lerobot-train feeds windows of history with the task strings; aod eval runs it.
    import subprocess
    import sys

    from aod_lerobot.cli import main

    out = tmp_path / "run"
    exe = Path(sys.executable).with_name("lerobot-train")
    cmd = [
        str(exe), "--policy.type=aod_bc", "--policy.discover_packages_path=aod_lerobot", "--dataset.repo_id=local/aod_bc_test",
        f"--dataset.root={bc_dataset}", "--steps=4", "--batch_size=8", f"--output_dir={out}", "--policy.push_to_hub=false",
        "--policy.device=cpu", "--save_freq=4", "--log_freq=2", "--num_workers=0", "--wandb.enable=false",
        "--policy.use_distance=true", "--policy.use_identity=true", "--policy.history=2", "--policy.mirror=true",
        "--policy.box_channel=true",
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ckpt = out / "checkpoints" / "last" / "pretrained_model"
    res = tmp_path / "eval"
    assert main(["eval", "--policy", str(ckpt), "--scenes", str(synth_root / "Home_001_1"), "--tasks-per-scene", "3", "--out", str(res)]) == 0


def test_the_box_alone_moves_the_logits_of_aod_bc_and_gail_aod(bc_checkpoint: Path, bc_dataset: Path, gail_dataset: Path) -> None:
    """The target's box reaches the decision of both learners: the same frames with only the box columns of
    `observation.state` moved give other logits; a column the policies do not read (the pose) changes none."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from aod_lerobot.avdb.state import BOX, POSE
    from aod_lerobot.eval.agents import LeRobotAgent
    from aod_lerobot.policies.gail_aod.configuration_gail_aod import GAILAODConfig

    frames = LeRobotDataset("local/aod_bc_test", root=bc_dataset).hf_dataset.with_format("torch")[:32]
    image = frames["observation.image"].float()
    image = image.permute(0, 3, 1, 2) if image.shape[-1] == 3 else image
    batch = {"observation.image": image / 255.0 if image.max() > 1.5 else image, "observation.state": frames["observation.state"].float()}
    moved, posed = dict(batch), dict(batch)
    moved["observation.state"] = batch["observation.state"].clone()
    moved["observation.state"][:, BOX] = (batch["observation.state"][:, BOX] + torch.tensor([0.3, 0.0, 0.3, 0.0])).clamp(max=1.0)
    posed["observation.state"] = batch["observation.state"].clone()
    posed["observation.state"][:, POSE] += 5.0

    bc = LeRobotAgent(bc_checkpoint)
    meta = LeRobotDatasetMetadata("local/gail_test", root=gail_dataset)
    small = {"device": "cpu", "lstm_hidden_size": 32, "use_cmg_feature": False}
    gails = {
        "gail_aod started as the BC": make_policy(GAILAODConfig(**small, actor_reads_frame=True, init_from_bc=str(bc_checkpoint)), ds_meta=meta),
        "gail_aod of its own": make_policy(GAILAODConfig(**small, head_hidden_dim=32, image_feature_dim=32), ds_meta=meta),
    }
    runs = {"aod_bc": lambda b: bc.policy.logits(bc.pre(dict(b)))}
    for name, policy in gails.items():
        policy.eval()

        def step(b: dict, policy: object = policy) -> torch.Tensor:
            policy.reset()
            return policy.step(dict(b))

        runs[name] = step
    with torch.no_grad():
        for name, logits_of in runs.items():
            base = logits_of(batch)
            assert (logits_of(moved) - base).abs().max() > 1e-3, name
            torch.testing.assert_close(logits_of(posed), base, msg=name)
