from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from aod_lerobot.avdb.state import STATE_DIM
from aod_lerobot.policies.gail_aod.configuration_gail_aod import GAILAODConfig

SMALL = ["--policy.lstm_hidden_size=32", "--policy.head_hidden_dim=32", "--policy.discriminator_hidden_dim=32", "--policy.image_feature_dim=32"]


def _meta(root: Path):  # noqa: ANN202
    from lerobot.datasets.lerobot_dataset import LeRobotDatasetMetadata

    return LeRobotDatasetMetadata("local/gail_test", root=root)


def _policy(root: Path, **kw: object):  # noqa: ANN202
    from lerobot.policies.factory import make_policy

    cfg = GAILAODConfig(device="cpu", lstm_hidden_size=32, head_hidden_dim=32, discriminator_hidden_dim=32, image_feature_dim=32, **kw)
    return make_policy(cfg, ds_meta=_meta(root))


def _frames(root: Path, n: int):  # noqa: ANN202
    """The first `n` frames of the test dataset, and the lerobot batch of their images (CHW in [0, 1]) and states."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    frames = LeRobotDataset("local/gail_test", root=root).hf_dataset.with_format("torch")[:n]
    batch = {"observation.image": frames["observation.image"].float(), "observation.state": frames["observation.state"].float()}
    if batch["observation.image"].shape[-1] == 3:
        batch["observation.image"] = batch["observation.image"].permute(0, 3, 1, 2)
    if batch["observation.image"].max() > 1.5:
        batch["observation.image"] = batch["observation.image"] / 255.0
    return frames, batch


def _rollout(policy, synth_root: Path, steps: int):  # noqa: ANN001, ANN202
    """A torchrl rollout of the generator (sampled actions) on home 1 scan 1; returns it and the actor."""
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from aod_lerobot.cmg.memory import CMGConfig
    from aod_lerobot.envs.configuration_avdb import AVDBEnvConfig
    from aod_lerobot.rl.envs import make_env
    from aod_lerobot.rl.modules import actor_critic

    env_cfg = AVDBEnvConfig(scene_dirs=[str(synth_root / "Home_001_1")], observation_width=80, observation_height=45, keep_in_view=False)
    env = make_env(env_cfg, num_envs=1, parallel=False, max_steps=40, cmg=CMGConfig(gfe=policy.config.gfe_config()))
    actor, _, lstm = actor_critic(policy, env.action_spec, from_features=False)
    env.append_transform(lstm.make_tensordict_primer())
    env.set_seed(0)
    with set_exploration_type(ExplorationType.RANDOM), torch.no_grad():
        return env.rollout(steps, actor, break_when_any_done=False)[0], actor


def _scores_as_the_bc(bc, policy, root: Path):  # noqa: ANN001, ANN202
    """A generator started as `bc` (a `LeRobotAgent`) scores the dataset's first 40 frames as that BC: the batch, the
    BC's scores and the generator's."""
    _, batch = _frames(root, 40)
    with torch.no_grad():
        want = bc.policy.logits(bc.pre(dict(batch)))
        policy.reset()
        got = policy.step(dict(batch))
    torch.testing.assert_close(got, want, atol=1e-4, rtol=1e-4)
    return batch, want, got


def _assert_rollout_logits_are_the_steps(policy, synth_root: Path) -> None:  # noqa: ANN001
    """A torchrl rollout's logits equal the lerobot step's on the same observations, the state reset at each task's start."""
    td, _ = _rollout(policy, synth_root, 12)
    starts, logits = td["is_init"].squeeze(-1), []
    with torch.no_grad():
        for t in range(len(td)):
            if starts[t]:
                policy.reset()
            logits.append(policy.step({k: td[t][k][None] for k in ("observation.image", "observation.state")})[0])
    torch.testing.assert_close(td["logits"], torch.stack(logits), atol=1e-5, rtol=1e-5)


def _train(args: list[str], out: Path) -> Path:
    """`aod train gail` in this process, on home 1 scan 1 of the test split."""
    from aod_lerobot.cli import main

    assert main(["train", "gail", *args, f"--output_dir={out}"]) == 0
    return out / "checkpoints" / "last" / "pretrained_model"


def _gail_args(gail_dataset: Path, synth_root: Path, cache: Path, steps: int = 3) -> list[str]:
    return [
        "--dataset.repo_id=local/gail_test", f"--dataset.root={gail_dataset}", f'--env.scene_dirs=["{synth_root / "Home_001_1"}"]',
        "--env.observation_width=80", "--env.observation_height=45", f"--steps={steps}", "--collector.num_envs=2", "--collector.parallel=false",
        "--collector.frames_per_batch=32", "--gail.discriminator_batch_size=32", "--env_eval_freq=0", f"--feature_cache_dir={cache}",
    ]  # fmt: skip


def test_registered_with_lerobot_and_config_errors() -> None:
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class

    from aod_lerobot.errors import AODInputError, ConfigFieldError

    assert "gail_aod" in PreTrainedConfig.get_known_choices()
    assert get_policy_class("gail_aod").__name__ == "GAILAODPolicy"
    cfg = GAILAODConfig()
    assert cfg.lstm_hidden_size == 1024 and cfg.observation_delta_indices == list(range(-7, 1)) and cfg.optimizer_lr == 3e-4
    for bad in ({"action_selection": "greedy"}, {"discriminator_input": "image"}, {"encoder": "vit"}):
        with pytest.raises(AODInputError):
            GAILAODConfig(**bad)
    with pytest.raises(ConfigFieldError, match="--policy.window must be an integer >= 1, got 0"):  # a range: ranges.check_config
        GAILAODConfig(window=0)


def test_bc_forward_masks_the_padding(gail_dataset: Path) -> None:
    policy = _policy(gail_dataset)
    b, w = 4, policy.config.window
    batch = {
        "observation.image": torch.rand(b, w, 3, 45, 80), "observation.state": torch.rand(b, w, STATE_DIM), "observation.cmg": torch.rand(b, w, 150),
        "action": torch.randint(0, 7, (b, w, 1)), "observation.state_is_pad": torch.zeros(b, w, dtype=torch.bool),
    }  # fmt: skip
    batch["observation.state_is_pad"][0, :5] = True  # the first sample's episode starts at frame 5 of its window
    loss, info = policy.forward(batch)
    assert torch.isfinite(loss) and 0 <= info["accuracy"] <= 1
    # Whatever the padded frames hold, the loss does not change: they are never read.
    changed = {**batch, "observation.image": batch["observation.image"].clone(), "observation.state": batch["observation.state"].clone()}
    changed["observation.image"][0, :5] = 0.0
    changed["observation.state"][0, :5] = 7.0
    torch.testing.assert_close(policy.forward(changed)[0], loss)
    # The first real frame is scored from a zero LSTM state: as the window's only frame would be.
    one = {k: (v[:1, 5:] if isinstance(v, torch.Tensor) else v) for k, v in batch.items()}
    per_frame = policy.forward(batch, reduction="none")[0][: w - 5]
    torch.testing.assert_close(per_frame, policy.forward(one, reduction="none")[0])


def test_lstm_state_is_kept_within_a_task_and_cleared_at_its_start(gail_dataset: Path, synth_root: Path) -> None:
    # The lerobot path (select_action with reset() at a task start) and the torchrl path (LSTMModule with
    # is_init, single steps and recurrent mode) give the same logits on the same sequence.
    from torchrl.modules import set_recurrent_mode

    policy = _policy(gail_dataset)
    policy.eval()
    td, actor = _rollout(policy, synth_root, 30)
    starts = td["is_init"].squeeze(-1)
    assert starts[0] and starts.sum() >= 2 and (~starts).sum() >= 5  # several tasks, some longer than a step
    logits = []
    with torch.no_grad():
        for t in range(len(td)):
            if starts[t]:
                policy.reset()
            logits.append(policy.step({k: td[t][k][None] for k in ("observation.image", "observation.state", "observation.cmg")})[0])
    torch.testing.assert_close(td["logits"], torch.stack(logits), atol=1e-5, rtol=1e-5)
    with set_recurrent_mode(True), torch.no_grad():
        again = actor(td[None].clone().exclude("logits"))["logits"][0]
    torch.testing.assert_close(again, td["logits"], atol=1e-5, rtol=1e-5)
    # Without the reset the state would carry over: the second task's first logits would differ.
    k = int(torch.nonzero(starts)[1])
    policy.reset()
    with torch.no_grad():
        for t in range(k + 1):
            carried = policy.step({key: td[t][key][None] for key in ("observation.image", "observation.state", "observation.cmg")})[0]
    assert not torch.allclose(carried, td["logits"][k])


def test_gail_identity_and_distance_agree_between_torchrl_and_lerobot(gail_dataset: Path, synth_root: Path) -> None:
    # The torchrl rollout reads observation.target_id; lerobot (aod eval, lerobot-eval) the task string.
    from aod_lerobot.avdb.instances import AVDB_INSTANCES

    names = {v: k for k, v in AVDB_INSTANCES.items()}
    policy = _policy(gail_dataset, use_identity=True, use_distance=True, discriminator_input="state").eval()
    assert policy.discriminator.net[0].in_features == 12 + 1 + 7  # box, mask, pose-free distance; the absorbing flag; the action
    assert _policy(gail_dataset).discriminator.net[0].in_features == 2 * 12 + 1 + 1 + 7  # a transition: before, after, end flag
    td, _ = _rollout(policy, synth_root, 20)
    starts = td["is_init"].squeeze(-1)
    logits = []
    with torch.no_grad():
        for t in range(len(td)):
            if starts[t]:
                policy.reset()
            step = {k: td[t][k][None] for k in ("observation.image", "observation.state", "observation.cmg")}
            logits.append(policy.step({**step, "task": [names[int(td[t]["observation.target_id"])]]})[0])
    torch.testing.assert_close(td["logits"], torch.stack(logits), atol=1e-5, rtol=1e-5)


def test_discriminator_separates_expert_from_random_frames(gail_dataset: Path) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset
    from torchrl.objectives import GAILLoss

    from aod_lerobot.policies.gail_aod.modeling_gail_aod import onehot
    from aod_lerobot.rl.expert import ExpertData
    from aod_lerobot.rl.gail import DiscriminatorData
    from aod_lerobot.rl.modules import discriminator_module

    torch.manual_seed(0)
    policy = _policy(gail_dataset)
    d_data = DiscriminatorData(policy, ExpertData(LeRobotDataset("local/gail_test", root=gail_dataset), policy))
    loss = GAILLoss(discriminator_module(policy))
    opt = torch.optim.Adam(policy.discriminator.parameters(), lr=3e-3)
    e = torch.randint(len(d_data.expert_obs), (256,))
    e_obs, e_act = d_data.expert_obs[e], d_data.expert_act[e]
    rnd_obs = e_obs[torch.randperm(256)]  # expert states with random actions
    rnd_act = onehot(torch.randint(0, 7, (256,)), 7)
    for _ in range(150):
        d_data.step(loss, opt, rnd_obs, rnd_act, 128)
    with torch.no_grad():
        d_expert = policy.discriminator(e_obs, e_act).mean()
        d_random = policy.discriminator(rnd_obs, rnd_act).mean()
    assert d_expert > 0.7 and d_random < 0.3


def test_gail_reward_sign_and_scale() -> None:
    from aod_lerobot.rl.gail import gail_reward

    d = torch.tensor([0.01, 0.5, 0.99])
    r = gail_reward(d, "gail")
    assert torch.all(r > 0) and torch.all(r[1:] > r[:-1])  # always positive, more for expert-like pairs
    assert r[1].item() == pytest.approx(math.log(2))
    airl = gail_reward(d, "airl")
    assert airl[0] < 0 < airl[2] and airl[1].item() == pytest.approx(0.0, abs=1e-6)
    assert torch.all(gail_reward(d, "log_d") <= 0)


def test_imitation_reward_has_no_per_step_offset() -> None:
    """With the absorbing state, ending (`done` or a failure) is worth going on forever at the absorbing
    state's reward: the terminal step carries gamma r_abs / (1 - gamma). Centred: zero batch mean."""
    from aod_lerobot.rl.configs import GAILConfig
    from aod_lerobot.rl.gail import gail_reward, imitation_reward

    d = torch.tensor([[0.6], [0.7], [0.4]])
    d_abs = torch.tensor([0.5])
    terminated = torch.tensor([[False], [False], [True]])
    gamma = 0.9
    raw = gail_reward(d, "gail")
    absorbing = imitation_reward(d, d_abs, terminated, GAILConfig(offset="absorbing"), gamma)
    tail = gamma * gail_reward(d_abs, "gail").item() / (1 - gamma)
    torch.testing.assert_close(absorbing, raw + torch.tensor([[0.0], [0.0], [tail]]))
    # the tail equals the discounted sum of the absorbing reward from the next step on
    assert tail == pytest.approx(sum(gamma**k * gail_reward(d_abs, "gail").item() for k in range(1, 400)), rel=1e-6)
    centred = imitation_reward(d, None, terminated, GAILConfig(offset="centred"), gamma)
    assert centred.mean().item() == pytest.approx(0.0, abs=1e-6)
    torch.testing.assert_close(imitation_reward(d, None, terminated, GAILConfig(offset="none"), gamma), raw)


def test_save_load_gives_identical_actions(gail_dataset: Path, tmp_path: Path) -> None:
    from aod_lerobot.policies.gail_aod.modeling_gail_aod import GAILAODPolicy

    policy = _policy(gail_dataset)
    policy.eval()
    policy.save_pretrained(tmp_path / "p")
    again = GAILAODPolicy.from_pretrained(tmp_path / "p")
    again.eval()
    steps = [
        {"observation.image": torch.rand(3, 3, 45, 80), "observation.state": torch.rand(3, STATE_DIM), "observation.cmg": torch.rand(3, 150)} for _ in range(4)
    ]
    a = [policy.select_action(s) for s in steps]
    b = [again.select_action(s) for s in steps]
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert a[0].shape == (3, 1) and a[0].dtype == torch.int64


def test_train_gail_end_to_end_then_eval(gail_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    from aod_lerobot.cli import main

    ckpt = _train([*_gail_args(gail_dataset, synth_root, tmp_path / "cache"), "--policy.type=gail_aod", "--policy.push_to_hub=false", *SMALL,
                   "--env_eval_freq=3", "--eval_tasks_per_scene=2", "--save_freq=2"], tmp_path / "run")  # fmt: skip
    run = tmp_path / "run"
    assert sorted(p.name for p in (run / "checkpoints").iterdir()) == ["000002", "000003", "last"]
    assert (ckpt / "model.safetensors").is_file() and (ckpt / "train_config.json").is_file()
    assert (run / "checkpoints" / "last" / "training_state" / "discriminator").is_dir()
    lines = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    train = [x for x in lines if x["kind"] == "train"]
    assert [x["step"] for x in train] == [1, 2, 3] and all({"d_loss", "d_expert", "d_policy", "entropy", "loss_critic"} <= set(x) for x in train)
    assert [x["step"] for x in lines if x["kind"] == "val"] == [0, 3]
    assert (run / "val_sr.png").is_file() and (run / "train_metrics.png").is_file()
    assert not list((run / "checkpoints").glob(".*"))  # no temporary folder left
    out = tmp_path / "eval"
    assert main(["eval", "--policy", str(ckpt), "--scenes", str(synth_root / "Home_002_1"), "--tasks-per-scene", "3", "--cmg", "--out", str(out)]) == 0
    saved = json.loads((out / "results.json").read_text())
    assert saved["tasks"] == 3 and saved["policy"].startswith("gail_aod") and {"spl", "branch_share"} <= set(saved)


def test_train_gail_on_the_gym_path_in_env_processes(gail_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    """The reference path, as the benchmark runs it: AODEnv in ParallelEnv workers, no CMG feature (so no
    rollout CMG to save: the workers are never asked for one)."""
    args = [a for a in _gail_args(gail_dataset, synth_root, tmp_path / "cache", steps=2) if a != "--collector.parallel=false"]
    ckpt = _train([*args, "--env.backend=gym", "--collector.parallel=true", "--policy.type=gail_aod", "--policy.use_cmg_feature=false",
                   "--policy.push_to_hub=false", *SMALL, "--save_freq=2"], tmp_path / "run")  # fmt: skip
    assert (ckpt / "model.safetensors").is_file()


def test_a_fresh_policy_runs_at_its_datasets_resolution(gail_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    """No --env.observation_width: the env takes the resolution the dataset's frames have (80x45), not the
    env's default; features of the same encoder at 160x90 would be other inputs than the warm start saw."""
    args = [a for a in _gail_args(gail_dataset, synth_root, tmp_path / "cache", steps=0) if not a.startswith("--env.observation_")]
    ckpt = _train([*args, "--policy.type=gail_aod", "--policy.push_to_hub=false", *SMALL, "--gail.warm_start_steps=3"], tmp_path / "run")
    env = json.loads((ckpt / "train_config.json").read_text())["env"]
    assert (env["observation_width"], env["observation_height"]) == (80, 45)


def test_resume_takes_the_same_next_step(gail_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    import shutil

    from safetensors.torch import load_file

    # The default gail_aod reads the CMG feature: the rollouts' CMGs are saved with the checkpoint and go on after the resume.
    args = [*_gail_args(gail_dataset, synth_root, tmp_path / "cache", steps=2), "--policy.type=gail_aod", "--policy.push_to_hub=false", *SMALL,
            "--save_freq=1", "--env_eval_freq=1", "--eval_tasks_per_scene=2"]  # fmt: skip
    _train(args, tmp_path / "a")
    shutil.copytree(tmp_path / "a", tmp_path / "b", symlinks=True)
    shutil.rmtree(tmp_path / "b" / "checkpoints" / "000002")
    (tmp_path / "b" / "checkpoints" / "last").unlink()
    (tmp_path / "b" / "checkpoints" / "last").symlink_to("000001")
    from aod_lerobot.cli import main

    config = tmp_path / "b" / "checkpoints" / "000001" / "pretrained_model" / "train_config.json"
    assert main(["train", "gail", f"--config_path={config}", "--resume=true", f"--output_dir={tmp_path / 'b'}"]) == 0
    w_a = load_file(tmp_path / "a" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors")
    w_b = load_file(tmp_path / "b" / "checkpoints" / "000002" / "pretrained_model" / "model.safetensors")
    assert w_a.keys() == w_b.keys()
    w1 = load_file(tmp_path / "a" / "checkpoints" / "000001" / "pretrained_model" / "model.safetensors")
    assert any(not torch.equal(w_a[k], w1[k]) for k in w_a)  # step 2 did change the weights
    for k in w_a:
        torch.testing.assert_close(w_a[k], w_b[k], msg=k)
    assert (tmp_path / "a" / "checkpoints" / "000002" / "training_state" / "rollout_cmg.pt").is_file()
    # The resumed run's log holds every step once, as the uninterrupted run's does (a kill between a
    # step's metrics and its checkpoint would otherwise leave that step twice).
    rows = lambda run: [(r["kind"], r["step"]) for r in map(json.loads, (tmp_path / run / "metrics.jsonl").read_text().splitlines())]  # noqa: E731
    assert rows("b") == rows("a") == [("val", 0), ("train", 1), ("val", 1), ("train", 2), ("val", 2)]


def test_warm_start_by_stock_lerobot_train(gail_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("lerobot-train")
    cmd = [
        str(exe), "--policy.type=gail_aod", "--policy.discover_packages_path=aod_lerobot", "--dataset.repo_id=local/gail_test",
        f"--dataset.root={gail_dataset}", "--steps=4", "--batch_size=4", f"--output_dir={tmp_path / 'bc'}", "--policy.push_to_hub=false",
        "--policy.device=cpu", "--save_freq=4", "--num_workers=0", "--wandb.enable=false", "--policy.window=4", *SMALL,
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    warm = tmp_path / "bc" / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((warm / "config.json").read_text())["window"] == 4
    ckpt = _train([*_gail_args(gail_dataset, synth_root, tmp_path / "cache", steps=1), f"--policy.path={warm}"], tmp_path / "gail")
    assert (ckpt / "model.safetensors").is_file()


def test_bad_input_fails_before_training(gail_dataset: Path, bc_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    from aod_lerobot.avdb.errors import AVDBFormatError
    from aod_lerobot.errors import AODInputError
    from aod_lerobot.rl.train import main as train

    base = [*_gail_args(gail_dataset, synth_root, tmp_path / "cache", steps=1), "--policy.type=gail_aod", "--policy.push_to_hub=false", *SMALL]
    # A policy that takes the CMG feature, on a dataset without it.
    p = _policy(gail_dataset)
    p.save_pretrained(tmp_path / "with_cmg")
    with pytest.raises(AODInputError, match="lacks the input feature.*observation.cmg"):
        train("gail", [*_gail_args(bc_dataset, synth_root, tmp_path / "cache", steps=1), "--dataset.repo_id=local/aod_bc_test",
                       f"--policy.path={tmp_path / 'with_cmg'}", f"--output_dir={tmp_path / 'x1'}"])  # fmt: skip
    with pytest.raises(AVDBFormatError, match="does not exist"):
        train("gail", [*base, f'--env.scene_dirs=["{tmp_path / "nowhere"}"]', f"--output_dir={tmp_path / 'x2'}"])
    with pytest.raises(SystemExit):
        train("gail", [*base, "--collector.no_such_flag=1", f"--output_dir={tmp_path / 'x3'}"])
    with pytest.raises(AODInputError, match="frames_per_batch"):
        train("gail", [*base, "--collector.frames_per_batch=3", f"--output_dir={tmp_path / 'x4'}"])
    assert not any((tmp_path / f"x{i}" / "checkpoints").exists() for i in range(1, 5))


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one local Ray cluster at a time on the machine
def test_ray_collector(gail_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    import ray  # the ray extra, which the README's test command installs (scripts/bootstrap.sh ray)

    # A local Ray cluster of two collector workers over the batched env.
    ray.init(num_cpus=2, include_dashboard=False, ignore_reinit_error=True)
    try:
        ckpt = _train([*_gail_args(gail_dataset, synth_root, tmp_path / "cache", steps=2), "--policy.type=gail_aod", "--policy.push_to_hub=false", *SMALL,
                       "--collector.distributed=ray", "--collector.num_workers=2", "--env.backend=batched"], tmp_path / "ray")  # fmt: skip
        assert (ckpt / "model.safetensors").is_file()
    finally:
        ray.shutdown()


def test_a_generator_started_as_a_bc_with_an_outcome_head_keeps_it_and_vetoes_as_that_bc(
    gail_dataset: Path, bc_checkpoint: Path, synth_root: Path, tmp_path: Path
) -> None:  # fmt: skip
    """`init_from_bc` naming a BC trained with `move_outcome_loss` hands its outcome head over (frozen, on
    the frame columns of N): under `move_outcome_veto` the generator's step and its torchrl rollout veto the
    moves the BC's head vetoes, the behaviour-cloning loss reads the scores before the veto, and a veto
    asked of a generator without the head is refused, at the door and on a loaded policy."""
    import shutil

    from lerobot.policies.factory import make_policy

    from aod_lerobot.avdb.scene import MOVES
    from aod_lerobot.errors import AODInputError
    from aod_lerobot.eval.agents import LeRobotAgent
    from aod_lerobot.policies.encoders import VETOED, outcome_head
    from aod_lerobot.policies.gail_aod.modeling_gail_aod import GAILAODPolicy

    # A BC with an outcome head whose forward is always vetoed: the test's BC, a head added and saved.
    folder = tmp_path / "bc_mo"
    shutil.copytree(bc_checkpoint, folder)
    bc = LeRobotAgent(folder)
    bc.policy.config.move_outcome_loss = 1.0
    bc.policy.outcome_head = outcome_head(bc.policy.head[0].in_features, bc.policy.config.hidden_dim, len(MOVES))
    with torch.no_grad():
        bc.policy.outcome_head[-1].weight.zero_()
        bc.policy.outcome_head[-1].bias.copy_(torch.tensor([-9.0, 9.0, 9.0, 9.0, 9.0, 9.0]))
    bc.policy.save_pretrained(folder)
    bc = LeRobotAgent(folder)
    kw = {"use_cmg_feature": False, "actor_reads_frame": True, "init_from_bc": str(folder)}
    policy = make_policy(GAILAODConfig(device="cpu", lstm_hidden_size=32, **kw), ds_meta=_meta(gail_dataset)).eval()
    assert policy.config.move_outcome_head is True and policy.actor.outcomes is not None
    assert not any(p.requires_grad for p in policy.actor.outcomes.parameters())
    assert all(p.requires_grad for p in policy.actor.net.parameters())
    frames, batch = _frames(gail_dataset, 40)
    forward = MOVES.index("forward")
    with torch.no_grad():
        policy.reset()
        free = policy.step(dict(batch))
        for p in (policy, bc.policy):
            p.config.move_outcome_veto = 0.5
        want = bc.policy.action_scores(bc.pre(dict(batch)))
        policy.reset()
        got = policy.step(dict(batch))
    assert (want[:, forward] == VETOED).all() and (got[:, forward] == VETOED).all()
    torch.testing.assert_close(got.argmax(-1), want.argmax(-1))
    keep = [i for i in range(got.shape[-1]) if i != forward]
    torch.testing.assert_close(got[:, keep], want[:, keep], atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(got[:, len(MOVES)], free[:, len(MOVES)])  # the stop is the gate's (or done's own logit), never a vetoed move's share
    # The rollout's actor is the same head: the veto holds in training as at evaluation.
    td, _ = _rollout(policy, synth_root, 12)
    assert (td["logits"][:, forward] == VETOED).all() and (td["action"].argmax(-1) != forward).all()
    # The BC loss scores the head's logits before the decision rule (a vetoed expert action is no 1e9 loss).
    lerobot_batch = {k: v[:, None] for k, v in batch.items()} | {"action": frames["action"].long().reshape(-1, 1, 1)}
    loss, _ = policy.forward(lerobot_batch)
    assert float(loss) < 100.0
    policy.save_pretrained(tmp_path / "g")
    again = GAILAODPolicy.from_pretrained(tmp_path / "g").eval()
    assert again.config.move_outcome_veto == 0.5
    with torch.no_grad():
        again.reset()
        torch.testing.assert_close(again.step(dict(batch)), got, atol=1e-4, rtol=1e-4)
    with pytest.raises(AODInputError, match="move_outcome_veto needs the move-outcome head"):
        GAILAODConfig(move_outcome_veto=0.5)
    with pytest.raises(AODInputError, match="move_outcome_head is the head of the BC"):
        GAILAODConfig(move_outcome_head=True)
    with pytest.raises(AODInputError, match=r"move outcome head False \(gail_aod needs True\)"):
        make_policy(GAILAODConfig(device="cpu", lstm_hidden_size=32, move_outcome_head=True, **{**kw, "init_from_bc": str(bc_checkpoint)}),
                    ds_meta=_meta(gail_dataset))  # fmt: skip
    plain = make_policy(GAILAODConfig(device="cpu", lstm_hidden_size=32, **{**kw, "init_from_bc": str(bc_checkpoint)}), ds_meta=_meta(gail_dataset))
    assert plain.config.move_outcome_head is False and plain.actor.outcomes is None
    plain.config.move_outcome_veto = 0.5  # as a study's policy_config would set it on a loaded generator
    with pytest.raises(AODInputError, match="move_outcome_veto needs the move-outcome head"):
        plain.step(dict(batch))


def test_a_generator_started_as_a_bc_with_the_done_gate_keeps_it_and_scores_as_that_bc(
    gail_dataset: Path, bc_checkpoint: Path, synth_root: Path, tmp_path: Path
) -> None:  # fmt: skip
    """`init_from_bc` naming a BC with `done_from_distance` hands its gate over (both read the distance in
    metres): the generator's scores are that BC's log-probabilities, in its lerobot step and its torchrl
    rollout alike, the gate trains in the adversarial phase, and a generator told otherwise is refused."""
    import shutil

    from lerobot.policies.factory import make_policy
    from lerobot.processor import PolicyProcessorPipeline

    from aod_lerobot.avdb.state import DISTANCE
    from aod_lerobot.errors import AODInputError
    from aod_lerobot.eval.agents import LeRobotAgent
    from aod_lerobot.policies.encoders import DoneFromDistance

    # The test's BC given a gate (stopping within 1.2 m) and saved: its normaliser's statistics undo the distance's.
    folder = tmp_path / "bc_gate"
    shutil.copytree(bc_checkpoint, folder)
    bc = LeRobotAgent(folder)
    pre = PolicyProcessorPipeline.from_pretrained(folder, config_filename="policy_preprocessor.json")
    norm = next(s for s in pre.steps if getattr(s, "stats", None) and "observation.state" in s.stats)
    bc.policy.config.done_from_distance = True
    bc.policy.register_buffer("distance_mean", torch.as_tensor(norm.stats["observation.state"]["mean"], dtype=torch.float32)[DISTANCE].clone())
    bc.policy.register_buffer("distance_std", torch.as_tensor(norm.stats["observation.state"]["std"], dtype=torch.float32)[DISTANCE] + norm.eps)
    bc.policy.done_head = DoneFromDistance(tau=1.2, sharpness=30.0)
    bc.policy.save_pretrained(folder)
    bc = LeRobotAgent(folder)
    kw = {"use_cmg_feature": False, "actor_reads_frame": True, "init_from_bc": str(folder)}
    policy = make_policy(GAILAODConfig(device="cpu", lstm_hidden_size=32, **kw), ds_meta=_meta(gail_dataset)).eval()
    assert policy.config.done_from_distance is True and policy.actor.done_gate is not None
    assert all(p.requires_grad for p in policy.actor.done_gate.parameters())
    batch, want, got = _scores_as_the_bc(bc, policy, gail_dataset)
    torch.testing.assert_close(got.logsumexp(-1), torch.zeros(40), atol=1e-5, rtol=0)  # log-probabilities
    _assert_rollout_logits_are_the_steps(policy, synth_root)
    with pytest.raises(AODInputError, match=r"done_from_distance True \(gail_aod needs False\)"):
        make_policy(GAILAODConfig(device="cpu", lstm_hidden_size=32, done_from_distance=False, **kw), ds_meta=_meta(gail_dataset))
    with pytest.raises(AODInputError, match="done_from_distance reads the target's distance"):
        GAILAODConfig(done_from_distance=True, use_distance=False)


def test_init_from_bc_starts_as_that_bc_and_trains_through_torchrl(gail_dataset: Path, bc_checkpoint: Path, synth_root: Path, tmp_path: Path) -> None:
    """The generator built with `init_from_bc` computes the BC's logits (its normaliser folded into the
    state embedding, the LSTM's columns at zero), keeps them through save/load, and the torchrl
    rollout's logits (the frame's stream through `generator_trunk`) are the lerobot step's."""
    from lerobot.policies.factory import make_policy

    from aod_lerobot.errors import AODInputError
    from aod_lerobot.eval.agents import LeRobotAgent
    from aod_lerobot.policies.gail_aod.modeling_gail_aod import GAILAODPolicy

    bc = LeRobotAgent(bc_checkpoint)  # sizes of the defaults, as the BC's: only the LSTM is small
    kw = {"use_cmg_feature": False, "actor_reads_frame": True, "init_from_bc": str(bc_checkpoint)}
    policy = make_policy(GAILAODConfig(device="cpu", lstm_hidden_size=32, **kw), ds_meta=_meta(gail_dataset)).eval()
    assert policy.config.pretrained_backbone_weights == str(bc_checkpoint)
    assert policy.config.use_distance is True  # the BC's inputs (aod_bc's default reads the distance)
    paper_bc = tmp_path / "paper_bc"  # a BC of the paper's inputs: the generator started as it reads those
    paper_bc.mkdir()
    paper = {**json.loads((bc_checkpoint / "config.json").read_text()), "use_distance": False, "done_from_distance": False}
    (paper_bc / "config.json").write_text(json.dumps(paper))
    assert GAILAODConfig(actor_reads_frame=True, init_from_bc=str(paper_bc)).use_distance is False
    assert GAILAODConfig().use_distance is True and GAILAODConfig(use_distance=False).use_distance is False
    with pytest.raises(AODInputError, match="use_distance True .gail_aod needs False."):
        make_policy(GAILAODConfig(device="cpu", lstm_hidden_size=32, use_distance=False, done_from_distance=False, **kw), ds_meta=_meta(gail_dataset))
    batch, want, got = _scores_as_the_bc(bc, policy, gail_dataset)
    policy.save_pretrained(tmp_path / "p")
    again = GAILAODPolicy.from_pretrained(tmp_path / "p").eval()
    with torch.no_grad():
        torch.testing.assert_close(again.step(dict(batch)), want, atol=1e-4, rtol=1e-4)
    # The torchrl modules read the frame's stream too: rollout logits = step logits.
    _assert_rollout_logits_are_the_steps(policy, synth_root)
    with pytest.raises(AODInputError, match="actor_reads_frame"):
        GAILAODConfig(init_from_bc=str(bc_checkpoint))
    with pytest.raises(AODInputError, match="takes its encoder from that folder"):
        GAILAODConfig(init_from_bc=str(bc_checkpoint), actor_reads_frame=True, pretrained_backbone_weights=str(tmp_path / "other"))
    with pytest.raises(AODInputError, match="state_feature_dim 64 .gail_aod needs 16."):
        make_policy(GAILAODConfig(device="cpu", lstm_hidden_size=32, state_embed_dim=16, **kw), ds_meta=_meta(gail_dataset))
    with pytest.raises(AODInputError, match="must be a saved policy"):
        make_policy(GAILAODConfig(device="cpu", **{**kw, "init_from_bc": str(tmp_path)}), ds_meta=_meta(gail_dataset))
