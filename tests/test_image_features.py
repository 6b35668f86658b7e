from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from aod_lerobot.avdb import load_scene
from aod_lerobot.policies.image_features import FeatureCacheError, cache_path, encode_pixels, frozen_encoder, load_features, scan_features


def test_cached_features_are_the_encoders_output(bc_checkpoint: Path, synth_root: Path, tmp_path: Path) -> None:
    scene = load_scene(synth_root / "Home_002_1")
    enc = frozen_encoder("cnn", str(bc_checkpoint))
    first = scan_features(scene, enc, (80, 45), tmp_path)
    again = scan_features(scene, enc, (80, 45), tmp_path)  # from the file this time
    pixels = np.stack([scene.rgb_resized(n, (80, 45)) for n in scene.image_names[:7]])
    direct = enc(torch.from_numpy(pixels).permute(0, 3, 1, 2).float() / 255.0).detach().numpy()
    assert first.shape == (len(scene), enc.dim)
    np.testing.assert_allclose(first[:7], direct, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(first, again)
    np.testing.assert_allclose(encode_pixels(enc, pixels), direct, rtol=1e-5, atol=1e-5)


def test_a_cache_of_other_weights_or_resolution_is_refused(bc_checkpoint: Path, synth_root: Path, tmp_path: Path) -> None:
    from aod_lerobot.policies.encoders import fingerprint

    scene = load_scene(synth_root / "Home_002_1")
    trained, fresh = frozen_encoder("cnn", str(bc_checkpoint)), frozen_encoder("cnn", None)
    scan_features(scene, trained, (80, 45), tmp_path)
    key = fingerprint(trained, (80, 45))
    assert key != fingerprint(fresh, (80, 45)) and key != fingerprint(trained, (160, 90))
    path = cache_path(tmp_path, scene, key)
    with pytest.raises(FeatureCacheError, match="field 'fingerprint'"):
        load_features(path, scene, fingerprint(fresh, (80, 45)), (80, 45))
    with pytest.raises(FeatureCacheError, match="field 'resolution'"):
        load_features(path, scene, key, (160, 90))
    other = load_scene(synth_root / "Home_001_1")
    with pytest.raises(FeatureCacheError, match="field 'images'"):
        load_features(path, other, key, (80, 45))
    # Other weights never find the file: they are computed afresh, not read from it.
    assert not np.allclose(scan_features(scene, fresh, (80, 45), tmp_path), load_features(path, scene, key, (80, 45)))


@pytest.fixture(scope="module")
def feature_dataset(bc_checkpoint: Path, synth_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    from aod_lerobot.datasets import export_dataset
    from aod_lerobot.expert import generate, write_trajectories
    from aod_lerobot.expert.generate import write_trajectory_meta

    tmp = tmp_path_factory.mktemp("featds")
    report = generate([synth_root / "Home_001_1"], "optimal", max_tasks=40, seed=3, progress=False)
    traj = tmp / "opt.jsonl"
    write_trajectories(traj, report.trajectories)
    write_trajectory_meta(traj, [synth_root / "Home_001_1"], report, 1.0)
    r = export_dataset(traj, "local/feat", tmp / "ds", resolution=(80, 45), image_features=str(bc_checkpoint), images=False,
                       feature_cache_dir=tmp / "cache", progress=False)  # fmt: skip
    return Path(r["root"])


@pytest.mark.slow
def test_policies_train_on_features_and_run_on_pixels(feature_dataset: Path, bc_checkpoint: Path, synth_root: Path, tmp_path: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    from aod_lerobot.cli import main

    meta = json.loads((feature_dataset / "meta" / "aod_lerobot.json").read_text())
    assert meta["image_features"]["weights"] == str(bc_checkpoint) and not meta["images"]
    ds = LeRobotDataset("local/feat", root=feature_dataset)
    assert "observation.image" not in ds[0] and ds[0]["observation.view_features"].shape == (128,)
    for policy_type, extra in (("aod_bc", []), ("gail_aod", ["--policy.lstm_hidden_size=32", "--policy.window=2", "--policy.use_cmg_feature=false"])):
        out = tmp_path / policy_type
        exe = Path(sys.executable).with_name("lerobot-train")
        cmd = [
            str(exe), f"--policy.type={policy_type}", "--policy.discover_packages_path=aod_lerobot", "--dataset.repo_id=local/feat",
            f"--dataset.root={feature_dataset}", f"--policy.pretrained_backbone_weights={bc_checkpoint}", "--steps=5", "--batch_size=8",
            f"--output_dir={out}", "--policy.push_to_hub=false", "--policy.device=cpu", "--save_freq=5", "--num_workers=0", "--wandb.enable=false", *extra,
        ]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
        ckpt = out / "checkpoints" / "last" / "pretrained_model"
        cfg = json.loads((ckpt / "config.json").read_text())
        assert cfg["image_features_fingerprint"] == meta["image_features"]["fingerprint"] and cfg["image_resolution"] == [80, 45]
        _loads_again_on_its_dataset(ckpt, feature_dataset)
        if policy_type == "aod_bc":
            _same_input_from_features_and_pixels(ckpt, ds[3], synth_root)
        assert main(["eval", "--policy", str(ckpt), "--scenes", str(synth_root / "Home_002_1"), "--tasks-per-scene", "3", "--out", str(out / "eval")]) == 0
        if policy_type != "aod_bc":  # lerobot-eval's own path for gail_aod: test_reliability's saved folder
            continue
        exe = Path(sys.executable).with_name("lerobot-eval")
        cmd = [
            str(exe), "--env.type=avdb", "--env.discover_packages_path=aod_lerobot", f'--env.scene_dirs=["{synth_root / "Home_002_1"}"]',
            "--env.observation_width=80", "--env.observation_height=45", f"--policy.path={ckpt}", "--policy.device=cpu", "--eval.n_episodes=2",
            "--eval.batch_size=1", f"--output_dir={out / 'lerobot_eval'}",
        ]  # fmt: skip
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]


def _loads_again_on_its_dataset(ckpt: Path, feature_dataset: Path) -> None:
    """Fine-tuning or the adversarial phase (`--policy.path` on the same feature dataset): the dataset's
    fingerprint check runs on the folder's weights, not on the architecture before they are loaded."""
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    cfg = PreTrainedConfig.from_pretrained(ckpt)
    cfg.pretrained_path = ckpt
    policy = make_policy(cfg, ds_meta=LeRobotDatasetMetadata("local/feat", root=feature_dataset))
    assert policy.config.image_features_fingerprint == json.loads((ckpt / "config.json").read_text())["image_features_fingerprint"]


def _same_input_from_features_and_pixels(ckpt: Path, frame: dict, synth_root: Path) -> None:
    """What the policy sees of a frame in training (the dataset's features, through its preprocessor) is
    what it sees at evaluation (the same image's pixels through the same preprocessor, encoded inside)."""
    from lerobot.policies.factory import make_pre_post_processors

    from aod_lerobot.policies.aod_bc.modeling_aod_bc import AODBCPolicy

    policy = AODBCPolicy.from_pretrained(ckpt).eval()
    pre, _ = make_pre_post_processors(policy.config, pretrained_path=str(ckpt))
    rgb = load_scene(synth_root / frame["scene"]).rgb_resized(frame["image_name"], (80, 45))
    pixels = torch.from_numpy(rgb).permute(2, 0, 1).float()[None] / 255.0
    state, task = frame["observation.state"][None], [frame["task"]]
    with torch.no_grad():
        trained = policy.frame_features(pre({"observation.view_features": frame["observation.view_features"][None], "observation.state": state, "task": task}))
        evaluated = policy.frame_features(pre({"observation.image": pixels, "observation.state": state, "task": task}))
    torch.testing.assert_close(trained, evaluated, atol=1e-5, rtol=1e-5)


def test_features_of_another_encoder_are_refused(feature_dataset: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata
    from lerobot.policies.factory import make_policy

    from aod_lerobot.errors import AODInputError
    from aod_lerobot.policies.aod_bc.configuration_aod_bc import AODBCConfig

    meta = LeRobotDatasetMetadata("local/feat", root=feature_dataset)
    with pytest.raises(AODInputError, match="computed by encoder .* but this policy's encoder"):
        make_policy(AODBCConfig(device="cpu"), ds_meta=meta)  # no weights: a random encoder
