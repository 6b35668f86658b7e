from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from aod_lerobot.avdb import ACTIONS
from aod_lerobot.avdb.state import STATE_DIM
from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig


def test_registered_with_lerobot() -> None:
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    assert "aod_bc" in PreTrainedConfig.get_known_choices()
    assert get_policy_class("aod_bc").__name__ == "AODBCPolicy"
    with pytest.raises(ValueError, match="encoder"):
        AODBCConfig(encoder="vit")


def test_the_cnns_width_is_its_name_and_a_saved_policy_keeps_it(tmp_path: Path) -> None:
    """`--policy.encoder=cnn:<width>`: the first layer's channels (the lever of encoder capacity); `cnn` is
    `cnn:32`; the saved config alone rebuilds the width."""
    from aod_lerobot.policies.encoders import build_encoder

    def n_params(encoder: str) -> int:
        return sum(p.numel() for p in build_encoder(encoder, 64)[0].parameters())

    assert n_params("cnn") == n_params("cnn:32") and n_params("cnn:8") < n_params("cnn:16") < n_params("cnn") < n_params("cnn:64")
    assert build_encoder("cnn:8", 64)[0].net[0].out_channels == 8
    for bad in ("cnn:wide", "cnn:0", "classifier:7"):
        with pytest.raises(ValueError, match="encoder"):
            AODBCConfig(encoder=bad)
    from lerobot.configs.types import FeatureType, PolicyFeature

    from aod_lerobot.policies.aod_bc.modeling_aod_bc import AODBCPolicy

    cfg = AODBCConfig(encoder="cnn:8", device="cpu")
    cfg.input_features = {
        "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 45, 80)),
        "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
    }
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (1,))}
    AODBCPolicy(cfg).save_pretrained(tmp_path / "p")
    again = AODBCPolicy.from_pretrained(tmp_path / "p")
    assert again.config.encoder == "cnn:8" and again.backbone.backbone.net[0].out_channels == 8


def test_lerobot_train_checkpoint_loads_and_acts(bc_checkpoint: Path, synth_root: Path) -> None:
    from aod_lerobot.envs import AODEnv
    from aod_lerobot.eval.agents import LeRobotAgent

    cfg = json.loads((bc_checkpoint / "config.json").read_text())
    assert cfg["type"] == "aod_bc"
    agent = LeRobotAgent(bc_checkpoint)
    assert agent.resolution == (80, 45)
    env = AODEnv(synth_root / "Home_001_2", resolution=agent.resolution)
    obs, _ = env.reset(seed=0)
    agent.reset_scan(env)
    a = agent.act(obs, env)
    assert 0 <= a < len(ACTIONS)


def test_save_load_same_decisions(bc_checkpoint: Path, tmp_path: Path) -> None:
    from aod_lerobot.policies.aod_bc.modeling_aod_bc import AODBCPolicy

    policy = AODBCPolicy.from_pretrained(bc_checkpoint)
    policy.eval()
    batch = {"observation.image": torch.rand(4, 3, 45, 80), "observation.state": torch.rand(4, STATE_DIM)}
    policy.save_pretrained(tmp_path / "copy")
    again = AODBCPolicy.from_pretrained(tmp_path / "copy")
    again.eval()
    torch.testing.assert_close(policy.logits(batch), again.logits(batch))
    assert policy.select_action(batch).shape == (4, 1) and policy.select_action(batch).dtype == torch.int64


def test_loss_goes_down_on_real_batches(bc_dataset: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    ds = LeRobotDataset("local/aod_bc_test", root=bc_dataset)
    cfg = AODBCConfig(device="cpu", dropout=0.0)
    policy = make_policy(cfg, ds_meta=ds.meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=64, shuffle=True, generator=torch.Generator().manual_seed(0)))))
    opt = torch.optim.Adam(policy.get_optim_params(), lr=1e-3)
    first = None
    for _ in range(40):
        loss, info = policy.forward(batch)
        first = first if first is not None else loss.item()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.5 * first and info["accuracy"] > 0.6


def test_torchvision_backbone_builds() -> None:
    from lerobot.configs.types import FeatureType, PolicyFeature

    from aod_lerobot.policies.aod_bc.modeling_aod_bc import AODBCPolicy

    cfg = AODBCConfig(encoder="torchvision:resnet18", freeze_backbone=True, device="cpu")
    cfg.input_features = {
        "observation.image": PolicyFeature(FeatureType.VISUAL, (3, 64, 64)),
        "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
    }
    cfg.output_features = {"action": PolicyFeature(FeatureType.ACTION, (1,))}
    policy = AODBCPolicy(cfg)
    assert not any(p.requires_grad for p in policy.backbone.parameters())
    out = policy.select_action({"observation.image": torch.rand(2, 3, 64, 64), "observation.state": torch.rand(2, STATE_DIM)})
    assert out.shape == (2, 1)


def test_backbone_weights_must_fit(tmp_path: Path) -> None:
    import torchvision

    from aod_lerobot.errors import AODInputError
    from aod_lerobot.policies.encoders import build_encoder

    full = torchvision.models.resnet18(weights=None).state_dict()
    torch.save(full, tmp_path / "resnet18.pth")  # with its classification head: the encoder drops it
    model, dim = build_encoder("torchvision:resnet18", 128, str(tmp_path / "resnet18.pth"), freeze=True)
    assert dim == 512
    torch.testing.assert_close(model.module.conv1.weight, full["conv1.weight"])
    model.train()
    assert not model.module.training and not any(p.requires_grad for p in model.parameters())
    torch.save({k: v for k, v in full.items() if not k.startswith("layer4.")}, tmp_path / "partial.pth")
    with pytest.raises(AODInputError, match="missing keys .*layer4"):
        build_encoder("torchvision:resnet18", 128, str(tmp_path / "partial.pth"))
    torch.save({**full, "extra.weight": torch.zeros(1)}, tmp_path / "extra.pth")
    with pytest.raises(AODInputError, match="unexpected keys .*extra.weight"):
        build_encoder("torchvision:resnet18", 128, str(tmp_path / "extra.pth"))
    with pytest.raises(AODInputError, match="does not exist"):
        build_encoder("cnn", 128, str(tmp_path / "nope.pt"))


def test_distance_is_read_by_default_and_the_pose_is_not(bc_dataset: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy

    ds = LeRobotDataset("local/aod_bc_test", root=bc_dataset)
    default = make_policy(AODBCConfig(device="cpu", dropout=0.0), ds_meta=ds.meta).eval()
    paper = make_policy(AODBCConfig(device="cpu", dropout=0.0, use_distance=False), ds_meta=ds.meta).eval()
    posed = make_policy(AODBCConfig(device="cpu", dropout=0.0, use_pose=True), ds_meta=ds.meta)
    assert (default.state_mlp[0].in_features, paper.state_mlp[0].in_features, posed.state_mlp[0].in_features) == (12, 10, 16)
    batch = {"observation.image": torch.rand(2, 3, 45, 80), "observation.state": torch.rand(2, STATE_DIM)}
    moved = {**batch, "observation.state": batch["observation.state"].clone()}
    moved["observation.state"][:, 10:14] += 5.0  # another home's frame
    far = {**batch, "observation.state": batch["observation.state"].clone()}
    far["observation.state"][:, 14] += 3.0  # the target 3 m further away
    for policy in (default, paper):
        torch.testing.assert_close(policy.logits(batch), policy.logits(moved))
    assert not torch.allclose(default.logits(batch), default.logits(far))
    torch.testing.assert_close(paper.logits(batch), paper.logits(far))


def test_lerobot_eval_runs_on_avdb(bc_checkpoint: Path, synth_root: Path, tmp_path: Path) -> None:
    """Stock lerobot-eval on the avdb env type, the lifelong memory deciding beside the policy."""
    exe = Path(sys.executable).with_name("lerobot-eval")
    cmd = [
        str(exe), "--env.type=avdb", "--env.discover_packages_path=aod_lerobot", f"--env.scene_dirs=[\"{synth_root / 'Home_002_1'}\"]",
        "--env.observation_width=80", "--env.observation_height=45", f"--policy.path={bc_checkpoint}", "--policy.device=cpu",
        "--eval.n_episodes=2", "--eval.batch_size=1", f"--output_dir={tmp_path / 'eval'}", "--env.cmg_mode=lifelong",
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    info = json.loads((tmp_path / "eval" / "eval_info.json").read_text())
    assert info["overall"]["n_episodes"] == 2
    assert np.isfinite(info["overall"]["pc_success"])


def test_the_policy_sees_which_object_it_is_asked_for(bc_checkpoint: Path, synth_root: Path) -> None:
    """Only the target box of the observation changes: the action logits must follow it."""
    from conftest import target_box_logit_change

    assert target_box_logit_change(bc_checkpoint, synth_root / "Home_002_1") > 1e-3


def test_the_image_free_reference_trains_reads_no_image_and_evaluates(bc_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    """`use_image=false`: no encoder, the logits never change with the image, the box still moves them, and
    a saved copy runs through the long-term harness at the dataset's resolution."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.errors import AODInputError
    from aod_lerobot.eval import run_long_term
    from aod_lerobot.eval.agents import make_eval_agent

    ds = LeRobotDataset("local/aod_bc_test", root=bc_dataset)
    cfg = AODBCConfig(device="cpu", dropout=0.0, use_image=False, use_distance=True)
    policy = make_policy(cfg, ds_meta=ds.meta)
    assert policy.backbone is None and not any(p.ndim == 4 for p in policy.parameters())  # no convolution anywhere
    with pytest.raises(AODInputError, match="no image encoder"):
        _ = policy.encoder
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    real = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=64, shuffle=True, generator=torch.Generator().manual_seed(0)))))
    opt = torch.optim.Adam(policy.get_optim_params(), lr=3e-3)
    first = policy.forward(real)[0].item()
    for _ in range(60):
        loss, _ = policy.forward(real)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert loss.item() < 0.7 * first
    policy.eval()
    batch = {"observation.image": torch.rand(4, 3, 45, 80), "observation.state": torch.rand(4, STATE_DIM)}
    other = {**batch, "observation.image": torch.rand(4, 3, 45, 80)}
    torch.testing.assert_close(policy.logits(batch), policy.logits(other))
    boxed = {**batch, "observation.state": batch["observation.state"].clone()}
    boxed["observation.state"][:, :4] = torch.tensor([0.0, 0.4, 0.1, 0.6])
    assert not torch.allclose(policy.logits(batch), policy.logits(boxed))
    policy.save_pretrained(tmp_path / "free")
    pre.save_pretrained(tmp_path / "free")
    post.save_pretrained(tmp_path / "free")
    agent, resolution = make_eval_agent(str(tmp_path / "free"), 0)
    assert resolution == (80, 45)
    summary, _ = run_long_term(agent, [synth_root / "Home_002_1"], tasks_per_scene=5, seed=0, resolution=resolution, progress=False)
    assert summary["tasks"] == 5 and 0.0 <= summary["sr"] <= 1.0


def test_random_shifts_reach_the_training_forward_and_never_evaluation(bc_dataset: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.errors import ConfigFieldError
    from aod_lerobot.policies.augmentation import random_shift

    ds = LeRobotDataset("local/aod_bc_test", root=bc_dataset)
    shifted = make_policy(AODBCConfig(device="cpu", dropout=0.0, random_shift=4), ds_meta=ds.meta)
    plain = make_policy(AODBCConfig(device="cpu", dropout=0.0), ds_meta=ds.meta)
    plain.load_state_dict(shifted.state_dict())
    pre, _ = make_pre_post_processors(shifted.config, dataset_stats=ds.meta.stats)
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=16, shuffle=False))))
    shifted.train()
    plain.train()
    losses = {shifted.forward(batch)[0].item() for _ in range(3)}
    assert len(losses) == 3 and plain.forward(batch)[0].item() not in losses  # a new shift every batch
    assert plain.forward(batch)[0].item() == plain.forward(batch)[0].item()
    shifted.eval()
    plain.eval()
    torch.testing.assert_close(shifted.logits(batch), plain.logits(batch))  # evaluation sees the images as they are
    torch.testing.assert_close(shifted.select_action(batch), plain.select_action(batch))
    # The shift moves content, never values: each output is a window of the edge-padded image.
    img = torch.arange(2 * 3 * 5 * 7, dtype=torch.float32).reshape(2, 3, 5, 7)
    out = random_shift(img, 2, torch.Generator().manual_seed(0))
    padded = torch.nn.functional.pad(img, (2, 2, 2, 2), mode="replicate")
    for i in range(2):
        assert any(torch.equal(out[i], padded[i, :, y : y + 5, x : x + 7]) for y in range(5) for x in range(5))
    with pytest.raises(ConfigFieldError, match="use_image=false"):
        AODBCConfig(random_shift=2, use_image=False)


def test_mirror_reflects_the_view_the_box_the_moves_and_the_label() -> None:
    from aod_lerobot.avdb.state import OBS_OPTIMAL
    from aod_lerobot.policies.augmentation import mirror, mirror_state

    a = ACTIONS.index
    row = torch.zeros(STATE_DIM)
    row[:4] = torch.tensor([0.1, 0.2, 0.3, 0.5])
    row[4:10] = torch.tensor([1.0, 0.0, 1.0, 0.0, 1.0, 0.0])  # forward, left and rotate_ccw feasible
    row[10:16] = torch.tensor([2.0, 3.0, 1.0, 0.0, 1.5, 1.0])
    out = mirror_state(row)
    torch.testing.assert_close(out[:4], torch.tensor([0.7, 0.2, 0.9, 0.5]))
    assert out[4:10].tolist() == [1.0, 0.0, 0.0, 1.0, 0.0, 1.0]  # now right and rotate_cw
    assert torch.equal(out[10:], row[10:])  # pose (refused with mirror) and distance as they were
    torch.testing.assert_close(mirror_state(out), row)
    unseen = row.clone()
    unseen[:4] = 0
    assert mirror_state(unseen)[:4].tolist() == [0.0] * 4  # a target out of view stays out of view

    # A batch of windows (B, T, ...) as lerobot's sampler gives with `history`, in normalised units.
    mean, std = torch.rand(STATE_DIM), torch.rand(STATE_DIM) + 0.5
    raw = row.repeat(2, 3, 1)
    image = torch.rand(2, 3, 3, 5, 7)
    action = torch.tensor([[a("left"), a("rotate_ccw"), a("done")], [a("left"), a("right"), a("forward")]])
    optimal = torch.nn.functional.one_hot(action, len(ACTIONS)).float()
    batch = {"observation.image": image, "observation.state": (raw - mean) / std, "action": action, OBS_OPTIMAL: optimal}
    got = mirror(batch, torch.tensor([True, False]), mean, std)
    assert torch.equal(got["observation.image"][0], image[0].flip(-1)) and torch.equal(got["observation.image"][1], image[1])
    torch.testing.assert_close(got["observation.state"][0] * std + mean, mirror_state(raw[0]))
    assert torch.equal(got["observation.state"][1], batch["observation.state"][1])
    assert got["action"].tolist() == [[a("right"), a("rotate_cw"), a("done")], action[1].tolist()]
    assert torch.equal(got[OBS_OPTIMAL].argmax(-1), got["action"])  # the optimal set reflected with its label


def test_mirror_reaches_the_training_forward_and_never_evaluation(bc_dataset: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.errors import ConfigFieldError
    from aod_lerobot.policies.augmentation import mirror, mirror_state

    ds = LeRobotDataset("local/aod_bc_test", root=bc_dataset)
    mirrored = make_policy(AODBCConfig(device="cpu", dropout=0.0, mirror=True), ds_meta=ds.meta)
    plain = make_policy(AODBCConfig(device="cpu", dropout=0.0), ds_meta=ds.meta)
    plain.load_state_dict(mirrored.state_dict(), strict=False)  # all but the mirror's statistics
    pre, _ = make_pre_post_processors(mirrored.config, dataset_stats=ds.meta.stats)
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=16, shuffle=False))))
    # The statistics are the preprocessor's: a reflected sample is the env's reflected state, normalised as lerobot does.
    raw = batch["observation.state"] * mirrored.state_std + mirrored.state_mean
    torch.testing.assert_close(raw, torch.stack([ds[i]["observation.state"] for i in range(16)]), atol=1e-5, rtol=0)
    mirrored.train()
    plain.train()
    torch.manual_seed(3)
    loss = mirrored.forward(batch)[0]
    torch.manual_seed(3)
    which = torch.rand(16) < 0.5
    assert 0 < int(which.sum()) < 16
    torch.testing.assert_close(loss, plain.forward(mirror(batch, which, mirrored.state_mean, mirrored.state_std))[0])
    assert loss.item() != plain.forward(batch)[0].item()
    assert len({mirrored.forward(batch)[0].item() for _ in range(3)}) == 3  # a new draw every batch
    mirrored.eval()
    plain.eval()
    torch.testing.assert_close(mirrored.logits(batch), plain.logits(batch))  # evaluation sees the view as it is
    torch.testing.assert_close(mirrored.select_action(batch), plain.select_action(batch))
    torch.testing.assert_close(mirror_state(mirror_state(raw)), raw)
    with pytest.raises(ConfigFieldError, match="use_pose"):
        AODBCConfig(mirror=True, use_pose=True)


def test_the_box_channel_marks_the_target_and_reaches_the_encoder(bc_dataset: Path, tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.errors import AODInputError, ConfigFieldError
    from aod_lerobot.policies.encoders import box_mask, build_encoder

    mask = box_mask(torch.tensor([[0.25, 0.0, 0.5, 1.0], [0.0, 0.0, 0.0, 0.0]]), 2, 8)
    assert mask.shape == (2, 1, 2, 8)
    assert mask[0, 0].tolist() == [[0, 0, 1, 1, 0, 0, 0, 0]] * 2 and mask[1].sum() == 0  # pixel centres inside; none out of view
    ds = LeRobotDataset("local/aod_bc_test", root=bc_dataset)
    policy = make_policy(AODBCConfig(device="cpu", dropout=0.0, box_channel=True), ds_meta=ds.meta).eval()
    assert policy.backbone.backbone.net[0].in_channels == 4
    pre, post = make_pre_post_processors(policy.config, dataset_stats=ds.meta.stats)
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=8, shuffle=False))))
    box = policy.raw_box(batch)
    torch.testing.assert_close(box, torch.stack([ds[i]["observation.state"][:4] for i in range(8)]), atol=1e-5, rtol=0)
    moved = {**batch, "observation.state": batch["observation.state"].clone()}
    moved["observation.state"][:, 0] += 0.5  # x1 only: a wider box in the same image
    dim = policy.image_dim
    with torch.no_grad():
        assert (policy.frame_features(moved)[:, :dim] - policy.frame_features(batch)[:, :dim]).abs().max() > 1e-4  # the encoder sees the box
    with pytest.raises(AODInputError, match="fourth channel"):
        _ = policy.encoder  # no features of an image alone, for gail_aod or a feature dataset
    policy.save_pretrained(tmp_path / "p")
    with pytest.raises(AODInputError, match="fourth image channel"):
        build_encoder("cnn", 128, str(tmp_path / "p"))
    with pytest.raises(AODInputError, match="encoder=cnn"):
        make_policy(AODBCConfig(device="cpu", box_channel=True, encoder="torchvision:resnet18"), ds_meta=ds.meta)
    with pytest.raises(ConfigFieldError, match="random_shift"):
        AODBCConfig(box_channel=True, random_shift=2)


def _labelled_dataset(scan: Path, tmp_path: Path, repo_id: str, **labels: bool) -> tuple[object, object]:
    """The exact expert's report on 40 tasks of `scan` and its dataset exported with these label columns."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from aod_lerobot.datasets import export_dataset
    from aod_lerobot.expert import generate, write_trajectories
    from aod_lerobot.expert.generate import write_trajectory_meta

    report = generate([scan], "optimal", max_tasks=40, seed=1, progress=False)
    traj = tmp_path / "opt.jsonl"
    write_trajectories(traj, report.trajectories)
    write_trajectory_meta(traj, [scan], report, 1.0)
    root = Path(export_dataset(traj, repo_id, tmp_path / "ds", resolution=(80, 45), progress=False, **labels)["root"])
    return report, LeRobotDataset(repo_id, root=root)


def test_the_optimal_set_label_is_exported_trained_on_and_never_read(bc_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    """`--optimal-actions` writes the exact expert's optimal actions beside each frame (its own action among
    them, ties present); `optimal_set_loss` is -log P(that set), and the column is never an input."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.avdb.scene import load_scene
    from aod_lerobot.avdb.state import OBS_OPTIMAL
    from aod_lerobot.avdb.tasks import SceneTasks
    from aod_lerobot.errors import AODInputError
    from aod_lerobot.expert.information import optimal_actions
    from aod_lerobot.expert.strategies import ExpertPlanner

    scan = synth_root / "Home_001_1"
    report, ds = _labelled_dataset(scan, tmp_path, "local/aod_opt_test", optimal=True)
    flags = np.stack([np.asarray(x) for x in ds.hf_dataset[OBS_OPTIMAL]])
    actions = np.asarray(ds.hf_dataset["action"]).reshape(-1)
    assert flags.shape == (len(actions), len(ACTIONS)) and set(np.unique(flags)) <= {0.0, 1.0}
    assert flags[np.arange(len(actions)), actions].all()  # the trajectory's own pick is one of them
    assert (flags.sum(1) > 1).any()  # the expert's ties: what the set label is for
    tasks = SceneTasks(load_scene(scan), 1.0)
    planner = ExpertPlanner(tasks)
    first = report.trajectories[0]
    table = optimal_actions(planner, first.target_id)
    np.testing.assert_array_equal(flags[: len(first.images)], table[[tasks.scene.index[n] for n in first.images]])

    cfg = AODBCConfig(device="cpu", dropout=0.0, optimal_set_loss=True)
    policy = make_policy(cfg, ds_meta=ds.meta)
    assert OBS_OPTIMAL not in cfg.input_features  # a label, not an input
    pre, _ = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=64, shuffle=False))))
    assert OBS_OPTIMAL in batch  # lerobot's processors pass it through, unnormalised
    torch.testing.assert_close(batch[OBS_OPTIMAL], torch.as_tensor(flags[:64]))
    policy.eval()  # no dropout: the same logits twice
    loss, info = policy.forward(batch)
    p = policy.logits(batch).softmax(-1)
    torch.testing.assert_close(loss, -(p * batch[OBS_OPTIMAL]).sum(-1).log().mean())
    assert 0.0 <= info["accuracy"] <= info["optimal_accuracy"] <= 1.0
    blind = {**batch, OBS_OPTIMAL: torch.zeros_like(batch[OBS_OPTIMAL])}
    torch.testing.assert_close(policy.logits(blind), policy.logits(batch))
    # With no optimal action flagged, the trajectory's own label stands: the cross-entropy.
    torch.testing.assert_close(policy.forward(blind)[0], torch.nn.functional.cross_entropy(policy.logits(batch), batch["action"].long().reshape(-1)))
    plain = make_policy(AODBCConfig(device="cpu"), ds_meta=ds.meta)  # the same dataset, the usual label
    assert OBS_OPTIMAL not in plain.config.input_features
    with pytest.raises(AODInputError, match=r"needs observation\.optimal_actions in the dataset at .*--optimal-actions"):
        make_policy(AODBCConfig(device="cpu", optimal_set_loss=True), ds_meta=LeRobotDataset("local/aod_bc_test", root=bc_dataset).meta)


def test_the_move_outcome_label_is_the_scans_graph_and_trains_a_head_never_read(bc_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    """`--move-outcomes` writes, per move, whether it is feasible and leaves the target in view (every move's,
    not only the trajectory's); `move_outcome_loss` adds a BCE of a second head on the same features to the
    action loss, the head never decides, the mirror swaps the moves' flags as it swaps the moves, and a policy
    saved with the head loads and acts like one without."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.avdb.scene import MOVES, load_scene
    from aod_lerobot.avdb.state import OBS_MOVE_OUTCOMES
    from aod_lerobot.avdb.tasks import SceneTasks
    from aod_lerobot.errors import AODInputError
    from aod_lerobot.policies.aod_bc.modeling_aod_bc import AODBCPolicy
    from aod_lerobot.policies.augmentation import ACTION_MIRROR, mirror

    scan = synth_root / "Home_001_1"
    report, ds = _labelled_dataset(scan, tmp_path, "local/aod_mo_test", move_outcomes=True)
    flags = np.stack([np.asarray(x) for x in ds.hf_dataset[OBS_MOVE_OUTCOMES]])
    actions = np.asarray(ds.hf_dataset["action"]).reshape(-1)
    assert flags.shape == (len(actions), len(MOVES)) and set(np.unique(flags)) == {0.0, 1.0}
    moved = actions < len(MOVES)
    assert flags[np.nonzero(moved)[0], actions[moved]].all()  # the expert's own moves keep the target in view
    tasks = SceneTasks(load_scene(scan), 1.0)
    first = report.trajectories[0]
    in_view = tasks.targets[first.target_id].in_view
    for k, name in enumerate(first.images):
        nxt = tasks.scene.pointers[tasks.scene.index[name]]
        np.testing.assert_array_equal(flags[k], [float(j >= 0 and in_view[j]) for j in nxt])

    cfg = AODBCConfig(device="cpu", dropout=0.0, move_outcome_loss=0.5, done_from_distance=False)  # the veto beside done: the gate's own test
    policy = make_policy(cfg, ds_meta=ds.meta)
    assert OBS_MOVE_OUTCOMES not in cfg.input_features  # a label, not an input
    pre, _ = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    batch = pre(next(iter(torch.utils.data.DataLoader(ds, batch_size=64, shuffle=False))))
    torch.testing.assert_close(batch[OBS_MOVE_OUTCOMES], torch.as_tensor(flags[:64]))
    policy.eval()
    loss, info = policy.forward(batch)
    ce = torch.nn.functional.cross_entropy(policy.logits(batch), batch["action"].long().reshape(-1))
    bce = torch.nn.functional.binary_cross_entropy_with_logits(policy.outcome_head(policy.fused_features(batch)), batch[OBS_MOVE_OUTCOMES])
    torch.testing.assert_close(loss, ce + 0.5 * bce)
    assert 0.0 <= info["move_outcome_accuracy"] <= 1.0
    blind = {**batch, OBS_MOVE_OUTCOMES: 1 - batch[OBS_MOVE_OUTCOMES]}
    torch.testing.assert_close(policy.logits(blind), policy.logits(batch))  # never read when deciding
    assert abs(float(policy.forward(blind)[0] - loss)) > 1e-5  # the labels reach the loss
    which = torch.ones(64, dtype=torch.bool)
    width = batch["observation.state"].shape[-1]
    swapped = mirror(batch, which, torch.zeros(width), torch.ones(width))  # the state's statistics do not matter here
    torch.testing.assert_close(swapped[OBS_MOVE_OUTCOMES], batch[OBS_MOVE_OUTCOMES][:, list(ACTION_MIRROR[: len(MOVES)])])
    # The veto: a move the head expects to lose the target is pushed below every other action, unless all are.
    scores = policy.action_scores(batch)
    last = policy.outcome_head[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([-9.0, 9.0, 9.0, 9.0, 9.0, 9.0]))  # forward alone loses the target
    torch.testing.assert_close(policy.action_scores(batch), scores)  # the head decides nothing unless asked
    policy.config.move_outcome_veto = 0.5
    vetoed = policy.action_scores(batch)
    assert (vetoed.argmax(-1) != MOVES.index("forward")).all()
    torch.testing.assert_close(vetoed[:, 1:], scores[:, 1:])
    with torch.no_grad():
        last.bias.fill_(-9.0)  # every move: nothing to choose between, nothing vetoed
    torch.testing.assert_close(policy.action_scores(batch), scores)
    policy.config.move_outcome_veto = 0.0
    policy.save_pretrained(tmp_path / "saved")
    again = AODBCPolicy.from_pretrained(tmp_path / "saved")
    torch.testing.assert_close(again.logits(batch), policy.logits(batch))
    assert again.outcome_head is not None and make_policy(AODBCConfig(device="cpu"), ds_meta=ds.meta).outcome_head is None
    with pytest.raises(AODInputError, match="--move-outcomes"):
        make_policy(AODBCConfig(device="cpu", move_outcome_loss=1.0), ds_meta=LeRobotDataset("local/aod_bc_test", root=bc_dataset).meta)


def test_done_from_distance_gates_done_on_the_distance_alone_and_learns_the_goal_threshold(bc_dataset: Path, tmp_path: Path) -> None:
    """`done_from_distance`: the scores are the log-probabilities of a gate on the target's distance (in metres)
    followed by the full head's moves; P(done) moves with the distance and with nothing else the policy reads
    (image, box, moves), never stops while the distance is unknown, its loss is the gate's binary cross-entropy
    plus the moves' cross-entropy, a few hundred updates put the threshold where the expert stops, and it saves
    and loads; it needs the distance, and gail_aod refuses to start as such a BC (its generator has no gate)."""
    from types import SimpleNamespace

    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.avdb.state import DISTANCE
    from aod_lerobot.errors import AODInputError, ConfigFieldError
    from aod_lerobot.policies.aod_bc.modeling_aod_bc import DONE, AODBCPolicy
    from aod_lerobot.policies.gail_aod.configuration_gail_aod import GAILAODConfig
    from aod_lerobot.policies.gail_aod.modeling_gail_aod import start_as_bc

    ds = LeRobotDataset("local/aod_bc_test", root=bc_dataset)
    cfg = AODBCConfig(device="cpu", dropout=0.0, done_from_distance=True)
    policy = make_policy(cfg, ds_meta=ds.meta)
    pre, _ = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    loader = torch.utils.data.DataLoader(ds, batch_size=64, shuffle=True, generator=torch.Generator().manual_seed(0))
    batch = pre(next(iter(loader)))
    policy.eval()
    scores = policy.logits(batch)
    torch.testing.assert_close(scores.logsumexp(-1), torch.zeros(64))  # log-probabilities
    other = {**batch, "observation.image": torch.rand_like(batch["observation.image"])}
    state = batch["observation.state"].clone()
    state[:, :10] = torch.randn_like(state[:, :10])  # the box and the moves
    other["observation.state"] = state
    torch.testing.assert_close(policy.logits(other)[:, DONE], scores[:, DONE])
    assert not torch.allclose(policy.logits(other)[:, :DONE], scores[:, :DONE])  # the moves read everything
    label = batch["action"].long().reshape(-1)
    loss, _ = policy.forward(batch)
    torch.testing.assert_close(loss, torch.nn.functional.nll_loss(scores, label))

    policy.train()
    optim = torch.optim.Adam(policy.parameters(), lr=3e-3)
    for _, raw in zip(range(300), iter(lambda: next(iter(loader)), None), strict=False):
        loss, _ = policy.forward(pre(raw))
        optim.zero_grad()
        loss.backward()
        optim.step()
    policy.eval()

    def p_done(metres: float, known: float = 1.0) -> float:
        return torch.sigmoid(policy.done_head(torch.tensor([metres, known]))).item()

    raw_state = ds.hf_dataset.with_format("numpy")["observation.state"]
    stops = np.asarray(ds.hf_dataset.with_format("numpy")["action"]).reshape(-1) == DONE
    d = np.asarray(raw_state)[:, DISTANCE.start]
    assert p_done(float(d[stops].max()) - 0.1) > 0.5 > p_done(float(d[~stops & (d > 0)].min()) + 0.5)  # the expert's threshold, learned
    assert p_done(0.1, known=0.0) < 1e-6  # no stop while the distance is unknown
    # The outcome head's veto acts among the moves: a vetoed forward's share goes to the other moves, not to the stop.
    from aod_lerobot.avdb.scene import MOVES
    from aod_lerobot.policies.encoders import outcome_head

    policy.outcome_head = outcome_head(policy.head[0].in_features, policy.config.hidden_dim, len(MOVES))
    with torch.no_grad():
        policy.outcome_head[-1].weight.zero_()
        policy.outcome_head[-1].bias.copy_(torch.tensor([-9.0, 9.0, 9.0, 9.0, 9.0, 9.0]))  # forward alone loses the target
    policy.config.move_outcome_veto = 0.5
    vetoed, free = policy.action_scores(batch), policy.logits(batch)
    assert (vetoed[:, MOVES.index("forward")] < -1e8).all()
    torch.testing.assert_close(vetoed[:, DONE], free[:, DONE])
    torch.testing.assert_close(vetoed.logsumexp(-1), torch.zeros(64))
    policy.config.move_outcome_veto, policy.outcome_head = 0.0, None
    policy.save_pretrained(tmp_path / "saved")
    again = AODBCPolicy.from_pretrained(tmp_path / "saved")
    torch.testing.assert_close(again.logits(batch), policy.logits(batch))
    with pytest.raises(ConfigFieldError, match="use_distance"):
        AODBCConfig(device="cpu", done_from_distance=True, use_distance=False)
    generator = SimpleNamespace(config=GAILAODConfig(device="cpu", use_distance=True, actor_reads_frame=True))  # what the check reads
    with pytest.raises(AODInputError, match="done_from_distance True"):
        start_as_bc(generator, tmp_path / "saved")


def test_the_done_gate_is_on_wherever_the_distance_is_read_and_a_folder_saved_before_it_loads_without(bc_dataset: Path, tmp_path: Path) -> None:
    """`done_from_distance`'s default follows `use_distance`; a saved folder whose config.json predates the
    field loads as the gate-less policy it was, by `from_pretrained` and by lerobot's `--policy.path` route."""
    import json

    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy

    from aod_lerobot.policies.aod_bc.modeling_aod_bc import AODBCPolicy

    assert AODBCConfig().done_from_distance is True
    assert AODBCConfig(use_distance=False).done_from_distance is False
    assert AODBCConfig(done_from_distance=False).done_from_distance is False
    ds = LeRobotDataset("local/aod_bc_test", root=bc_dataset)
    old = make_policy(AODBCConfig(device="cpu", dropout=0.0, done_from_distance=False), ds_meta=ds.meta).eval()
    assert old.done_head is None
    old.save_pretrained(tmp_path / "old")
    path = tmp_path / "old" / "config.json"
    saved = json.loads(path.read_text())
    del saved["done_from_distance"]
    path.write_text(json.dumps(saved))
    assert PreTrainedConfig.from_pretrained(tmp_path / "old").done_from_distance is True  # what the default alone gives
    again = AODBCPolicy.from_pretrained(tmp_path / "old")
    assert again.config.done_from_distance is False and again.done_head is None
    via_path = AODBCPolicy.from_pretrained(tmp_path / "old", config=PreTrainedConfig.from_pretrained(tmp_path / "old"))
    assert via_path.done_head is None
    for a, b in zip(again.state_dict().values(), old.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b)


def test_the_target_crop_reads_the_pixels_around_the_box_and_nowhere_else(bc_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    """`target_crop`: the crop is the image around the box (in image coordinates although the policy reads the
    state normalised), pixels far from the box never move the logits of a crop-only policy, pixels inside it
    do, no box gives no crop features, and a saved copy runs through the long-term harness."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from lerobot.policies.factory import make_policy, make_pre_post_processors

    from aod_lerobot.errors import AODInputError, ConfigFieldError
    from aod_lerobot.eval import run_long_term
    from aod_lerobot.eval.agents import make_eval_agent

    ds = LeRobotDataset("local/aod_bc_test", root=bc_dataset)
    cfg = AODBCConfig(device="cpu", dropout=0.0, use_image=False, target_crop=12)
    policy = make_policy(cfg, ds_meta=ds.meta).eval()
    pre, post = make_pre_post_processors(cfg, dataset_stats=ds.meta.stats)
    image = torch.zeros(2, 3, 45, 80)
    image[:, 0, 20:30, 40:50] = 1.0  # a red square where the box is
    state = ds.hf_dataset.with_format("torch")[:2]["observation.state"].float().clone()  # two real frames' moves and distance
    state[:, :4] = torch.tensor([40 / 80, 20 / 45, 50 / 80, 30 / 45])
    state[1, :4] = 0.0  # the second frame: the target out of view
    batch = pre({"observation.image": image, "observation.state": state, "task": ["a", "b"]})
    raw_box = batch["observation.state"][:, :4] * policy.box_std + policy.box_mean
    torch.testing.assert_close(raw_box, state[:, :4], atol=1e-5, rtol=1e-5)  # undone as the preprocessor did it
    crops = policy.crop.crops(image, state[:, :4]) * policy.crop.std + policy.crop.mean
    assert crops[0, 0, 4:8, 4:8].min() > 0.9 and crops[0, 1:].abs().max() < 1e-6  # the centre of the crop is the square
    assert policy.crop(image, state[:, :4])[1].abs().max() == 0  # no box, no crop features
    far = {**batch, "observation.image": batch["observation.image"].clone()}
    far["observation.image"][:, :, :, :20] = torch.rand(2, 3, 45, 20)  # the left quarter: outside any crop of that box
    torch.testing.assert_close(policy.logits(batch), policy.logits(far))
    near = {**batch, "observation.image": batch["observation.image"].clone()}
    near["observation.image"][:, 1, 22:28, 42:48] = 1.0
    assert not torch.allclose(policy.logits(batch)[0], policy.logits(near)[0])
    policy.save_pretrained(tmp_path / "crop")
    pre.save_pretrained(tmp_path / "crop")
    post.save_pretrained(tmp_path / "crop")
    agent, resolution = make_eval_agent(str(tmp_path / "crop"), 0)
    torch.testing.assert_close(agent.policy.box_std, policy.box_std)
    summary, _ = run_long_term(agent, [synth_root / "Home_002_1"], tasks_per_scene=4, seed=0, resolution=resolution, progress=False)
    assert summary["tasks"] == 4
    with pytest.raises(ConfigFieldError, match="at least 4 pixels"):
        AODBCConfig(target_crop=2)
    feats = AODBCConfig(device="cpu", target_crop=12)
    feats.input_features = {**make_policy(AODBCConfig(device="cpu"), ds_meta=ds.meta).config.input_features}
    feats.input_features["observation.view_features"] = feats.input_features.pop("observation.image")
    with pytest.raises(AODInputError, match="target_crop"):
        feats.validate_features()
