"""`aod train dagger`: the oracle's labels, exact resume, the exported aggregate in stock lerobot-train."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import torch

from aod_lerobot.avdb.scene import ACTION_INDEX, DONE, load_scene


def _train(args: list[str], out: Path) -> Path:
    from aod_lerobot.cli import main

    assert main(["train", "dagger", *args, f"--output_dir={out}"]) == 0
    return out / "checkpoints" / "last" / "pretrained_model"


def _args(scans: list[Path], cache: Path, steps: int) -> list[str]:
    return [
        f"--env.scene_dirs={json.dumps([str(s) for s in scans])}", f"--steps={steps}", "--collector.num_envs=8", "--collector.frames_per_batch=64",
        "--dagger.updates_per_iteration=5", "--dagger.batch_size=16", "--env_eval_freq=0", f"--feature_cache_dir={cache}",
    ]  # fmt: skip


def test_labels_are_the_optimal_experts_actions_off_its_path(bc_checkpoint: Path, synth_root: Path, detour_scan: Path, tmp_path: Path) -> None:
    from aod_lerobot.avdb.instances import AVDB_INSTANCES
    from aod_lerobot.avdb.tasks import SceneTasks
    from aod_lerobot.expert.strategies import ExpertPlanner
    from aod_lerobot.expert.trajectory import action_between
    from aod_lerobot.rl.dagger import AGGREGATE_FILE, TASK_NAMES

    # beta = 0: the policy alone decides, and a barely trained BC policy leaves the expert's path often;
    # the relaxed view rule lets it walk on after losing the target (the detour scan's shortcut loses it).
    scans = [synth_root / "Home_001_1", detour_scan]
    _train([f"--policy.path={bc_checkpoint}", *_args(scans, tmp_path / "cache", 3), "--dagger.beta_start=0", "--env.keep_in_view=false", "--save_freq=3"],
           tmp_path / "run")  # fmt: skip
    state = torch.load(tmp_path / "run" / "checkpoints" / "last" / "training_state" / AGGREGATE_FILE, weights_only=True)
    cols = state["columns"]
    assert len(cols["action"]) == 3 * 64 and state["counts"]["labelled"] + state["counts"]["unlabelled"] == 3 * 64
    from aod_lerobot.envs.batched import load_tables

    tables = load_tables(scans, resolution=(80, 45), keep_in_view=False)
    offsets = torch.cumsum(torch.tensor([0] + [len(t) for t in tables]), 0)
    planners = {t.name: (t.scene, ExpertPlanner(SceneTasks(t.scene))) for t in tables}
    ep = cols["episode_index"]
    off_path = 0
    for row in range(len(ep)):
        g = int(cols["image_index"][row])
        s = int(torch.searchsorted(offsets, g, right=True)) - 1
        scene, planner = planners[tables[s].name]
        image = g - int(offsets[s])
        target = AVDB_INSTANCES[TASK_NAMES[int(cols["task_index"][row])]]
        cost, nxt = planner.optimal_tables(target)
        if torch.isinf(torch.tensor(cost[image])):
            want = -1
        elif nxt[image] < 0:
            want = DONE
        else:
            want = ACTION_INDEX[action_between(scene, image, int(nxt[image]))]
        assert int(cols["action"][row]) == want, (tables[s].name, scene.image_names[image])
        off_path += int(cols["observation.policy_action"][row]) != want
    assert off_path > 10  # the policy did leave the expert's path, and those states got the expert's labels


def test_resume_equals_an_uninterrupted_run_and_the_export_trains_in_lerobot(bc_checkpoint: Path, synth_root: Path, tmp_path: Path) -> None:
    from safetensors.torch import load_file

    from aod_lerobot.cli import main

    args = [f"--policy.path={bc_checkpoint}", *_args([synth_root / "Home_001_1"], tmp_path / "cache", 3), "--save_freq=1",
            f"--dagger.export_root={tmp_path / 'export_a'}"]  # fmt: skip
    _train(args, tmp_path / "a")
    shutil.copytree(tmp_path / "a", tmp_path / "b", symlinks=True)
    shutil.rmtree(tmp_path / "b" / "checkpoints" / "000003")
    (tmp_path / "b" / "checkpoints" / "last").unlink()
    (tmp_path / "b" / "checkpoints" / "last").symlink_to("000002")
    config = tmp_path / "b" / "checkpoints" / "000002" / "pretrained_model" / "train_config.json"
    assert main(["train", "dagger", f"--config_path={config}", "--resume=true", f"--output_dir={tmp_path / 'b'}",
                 f"--dagger.export_root={tmp_path / 'export_b'}"]) == 0  # fmt: skip
    w_a = load_file(tmp_path / "a" / "checkpoints" / "000003" / "pretrained_model" / "model.safetensors")
    w_b = load_file(tmp_path / "b" / "checkpoints" / "000003" / "pretrained_model" / "model.safetensors")
    w_2 = load_file(tmp_path / "a" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors")
    assert any(not torch.equal(w_a[k], w_2[k]) for k in w_a)
    for k in w_a:
        torch.testing.assert_close(w_a[k], w_b[k], msg=k)
    # The aggregate as a LeRobot dataset: stock LeRobotDataset reads it, stock lerobot-train trains on it.
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset("local/aod_dagger", root=tmp_path / "export_a")
    item = ds[0]
    assert {"observation.state", "observation.view_features", "action", "observation.policy_action"} <= set(item)
    assert ds.num_frames > 0 and int(item["action"]) in range(7)
    exe = Path(sys.executable).with_name("lerobot-train")
    cmd = [
        str(exe), "--policy.type=aod_bc", "--policy.discover_packages_path=aod_lerobot", "--dataset.repo_id=local/aod_dagger",
        f"--dataset.root={tmp_path / 'export_a'}", "--steps=2", "--batch_size=8", f"--output_dir={tmp_path / 'retrain'}", "--policy.push_to_hub=false",
        "--policy.device=cpu", "--save_freq=2", "--num_workers=0", "--wandb.enable=false", f"--policy.pretrained_backbone_weights={bc_checkpoint}",
        "--policy.use_cmg_feature=false",
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]


def test_validation_leaves_every_module_training_as_it_found_it(bc_checkpoint: Path, synth_root: Path) -> None:
    """A validation point runs the policy in eval mode, then hands it back as it was: a policy that went on in
    eval mode would train every later update without its dropout (and a resumed run would differ from an
    uninterrupted one: test_an_interrupted_aod_train_step_goes_on_from_its_last_checkpoint)."""
    from aod_lerobot.eval.agents import LeRobotAgent
    from aod_lerobot.rl.validation import validate

    agent = LeRobotAgent(bc_checkpoint)
    policy = agent.policy
    policy.train()
    policy.encoder.eval()  # a frozen encoder under a training policy
    modes = [m.training for m in policy.modules()]
    validate(policy, agent.pre, agent.post, [synth_root / "Home_001_1"], 2, 0)
    assert [m.training for m in policy.modules()] == modes and policy.training and not policy.encoder.training


def test_gail_aod_trains_on_windows_of_its_own_rollouts(gail_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    small = ["--policy.lstm_hidden_size=32", "--policy.head_hidden_dim=32", "--policy.discriminator_hidden_dim=32", "--policy.image_feature_dim=32"]
    ckpt = _train(["--policy.type=gail_aod", "--policy.push_to_hub=false", *small, "--policy.window=4", "--dataset.repo_id=local/gail_test",
                   f"--dataset.root={gail_dataset}", *_args([synth_root / "Home_001_1"], tmp_path / "cache", 2), "--env.observation_width=80",
                   "--env.observation_height=45", "--env_eval_freq=2", "--eval_tasks_per_scene=2"], tmp_path / "run")  # fmt: skip
    rows = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    train = [r for r in rows if r["kind"] == "train"]
    assert [r["step"] for r in train] == [1, 2] and all(0 <= r["agreement"] <= 1 and r["loss"] > 0 for r in train)
    assert train[-1]["aggregate_frames"] == 2 * 64 and [r["step"] for r in rows if r["kind"] == "val"] == [0, 2]
    assert (ckpt / "model.safetensors").is_file() and load_scene(synth_root / "Home_001_1")
