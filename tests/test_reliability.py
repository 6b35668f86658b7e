"""Reliability: one clear error for bad input, refused config changes on resume, nothing left behind by a
kill, and tests that fail when a learner's mechanism is removed (each through the code path the
command runs)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from aod_lerobot.cli import main

SMALL = ["--policy.lstm_hidden_size=32", "--policy.head_hidden_dim=32", "--policy.discriminator_hidden_dim=32", "--policy.image_feature_dim=32"]


def _gail(gail_dataset: Path, synth_root: Path, cache: Path, steps: int) -> list[str]:
    return [
        "train", "gail", "--dataset.repo_id=local/gail_test", f"--dataset.root={gail_dataset}", f'--env.scene_dirs=["{synth_root / "Home_001_1"}"]',
        "--env.observation_width=80", "--env.observation_height=45", f"--steps={steps}", "--collector.num_envs=2", "--collector.frames_per_batch=32",
        "--gail.discriminator_batch_size=32", "--env_eval_freq=0", f"--feature_cache_dir={cache}", "--policy.push_to_hub=false", *SMALL,
    ]  # fmt: skip


def _error(args: list[str], capsys: pytest.CaptureFixture, *needles: str) -> str:
    """The command fails with exit code 2 and one line naming what is wrong."""
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("aod: error:") and "\n" not in err, err
    for n in needles:
        assert n in err, err
    return err


@pytest.fixture(scope="module")
def gail_run(gail_dataset: Path, synth_root: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A two-step GAIL-AOD run from scratch (the default policy: the CMG feature), a checkpoint per step."""
    out = tmp_path_factory.mktemp("rel") / "run"
    assert main([*_gail(gail_dataset, synth_root, out.parent / "cache", 2), "--policy.type=gail_aod", "--save_freq=1", f"--output_dir={out}"]) == 0
    return out


def test_bad_inputs_are_one_clear_error(gail_run: Path, gail_dataset: Path, synth_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    base = _gail(gail_dataset, synth_root, tmp_path / "cache", 3)
    (tmp_path / "file").write_text("x")
    _error(["reproduce", "--out", str(tmp_path / "file" / "run"), "--profile", "tiny"], capsys, "is a file")
    _error(["train", "gail", "--dataset.repo_id=local/gail_test", *base[4:], f"--output_dir={tmp_path / 'a'}"], capsys, "--dataset.root")
    _error([*base, "--resume=true", f"--output_dir={gail_run}"], capsys, "needs --config_path")
    _error([*base, "--resume=true", f"--config_path={tmp_path / 'nowhere' / 'train_config.json'}"], capsys, "no such checkpoint")
    _error(["train", "dqn", "--policy.type=gail_aod", f"--env.scene_dirs={json.dumps([str(synth_root / 'Home_001_1')])}",
            f"--output_dir={tmp_path / 'b'}"], capsys, "trains an aod_dqn policy")  # fmt: skip
    # The command knows its own policy type: `--policy.variant` alone parses, and the next check speaks.
    _error(["train", "dqn", "--policy.variant=d3qn", "--collector.frames_per_batch=3", "--collector.num_envs=2",
            f"--env.scene_dirs={json.dumps([str(synth_root / 'Home_001_1')])}", f"--output_dir={tmp_path / 'c'}"], capsys, "frames_per_batch")  # fmt: skip
    _error(["show", "episode", "--tasks", str(tmp_path), "--index", "0", "--out", str(tmp_path / "x.png")], capsys, "not a file")
    # Damaged checkpoint files, each named.
    for name, damage in (("training_step.json", "{not json"), ("optimizer_state.safetensors", None)):
        run = tmp_path / f"damaged_{name}"
        shutil.copytree(gail_run, run, symlinks=True)
        target = next((run / "checkpoints" / "000001" / "training_state").rglob(name))
        target.write_text(damage) if damage is not None else target.write_bytes(target.read_bytes()[: len(target.read_bytes()) // 2])
        config = run / "checkpoints" / "000001" / "pretrained_model" / "train_config.json"
        _error(["train", "gail", f"--config_path={config}", "--resume=true", f"--output_dir={run}"], capsys, name)
    model = tmp_path / "torn_model"
    shutil.copytree(gail_run / "checkpoints" / "000001" / "pretrained_model", model)
    data = (model / "model.safetensors").read_bytes()
    (model / "model.safetensors").write_bytes(data[: len(data) // 2])
    _error([*base, f"--policy.path={model}", f"--output_dir={tmp_path / 'd'}"], capsys, "model.safetensors")


def test_an_export_refuses_an_encoder_of_another_resolution(bc_checkpoint: Path, bc_dataset: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    # bc_checkpoint's encoder was trained at 80x45; its features at 64x36 would be another encoder's.
    args = ["dataset", "export", "--trajectories", str(bc_dataset.parent / "opt.jsonl"), "--repo-id", "local/x", "--root", str(tmp_path / "ds"),
            "--resolution", "64x36", "--image-features", str(bc_checkpoint), "--no-images"]  # fmt: skip
    _error(args, capsys, "trained at 80x45", str(bc_checkpoint))
    assert not (tmp_path / "ds").exists()


def test_a_resume_refuses_other_settings_unless_asked(gail_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    run = tmp_path / "run"
    shutil.copytree(gail_run, run, symlinks=True)
    config = run / "checkpoints" / "000001" / "pretrained_model" / "train_config.json"
    resume = ["train", "gail", f"--config_path={config}", "--resume=true", f"--output_dir={run}"]
    _error([*resume, "--gail.reward=airl", "--collector.frames_per_batch=64"], capsys, "gail.reward: 'gail' -> 'airl'", "collector.frames_per_batch")
    assert main([*resume, "--gail.reward=airl", "--allow_config_change=true"]) == 0
    changes = [json.loads(x) for x in (run / "config_changes.jsonl").read_text().splitlines()]
    assert changes[-1]["changes"]["gail.reward"] == ["gail", "airl"]
    assert main([*resume, "--steps=3"]) == 0  # going on for longer is not a change of settings


def test_a_killed_write_leaves_nothing_behind(tmp_path: Path) -> None:
    from aod_lerobot.avdb.writer import ScanWriter

    stale = tmp_path / ".Home_001_1.abc123.tmp"
    (stale / "jpg_rgb").mkdir(parents=True)
    ScanWriter(tmp_path, "Home_001_1").abort()
    assert not list(tmp_path.glob(".Home_001_1.*"))
    from aod_lerobot.cmg.memory import LongTermMemory

    (tmp_path / "mem").mkdir()
    (tmp_path / "mem" / ".Home_001_1.cmg.json.x1.tmp").write_text("{")
    LongTermMemory(memory_dir=tmp_path / "mem")
    assert not list((tmp_path / "mem").iterdir())


def test_an_atomic_write_is_whole_or_absent(tmp_path: Path) -> None:
    from aod_lerobot.atomic import atomic_path, write_json

    path = write_json(tmp_path / "sub" / "record.json", {"a": 1})
    assert json.loads(path.read_text()) == {"a": 1}
    assert path.stat().st_mode & 0o777 == 0o666 & ~_umask()  # not mkstemp's private 0600
    with pytest.raises(RuntimeError), atomic_path(path) as tmp:
        tmp.write_text('{"a": 2')  # a writer that dies half-way
        raise RuntimeError
    assert json.loads(path.read_text()) == {"a": 1}
    assert sorted(p.name for p in path.parent.iterdir()) == ["record.json"]
    with atomic_path(path) as one, atomic_path(path) as two:  # two processes writing one file at once
        assert one != two and one.name.startswith(".record.json.") and one.suffix == ".tmp"
        one.write_text("1")
        two.write_text("2")
    assert path.read_text() == "1"  # the last rename wins, and each is whole
    with atomic_path(tmp_path / "f.npz", keep_suffix=True) as tmp:
        assert tmp.suffix == ".npz"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_workers_die_with_their_parent(tmp_path: Path) -> None:
    code = (
        "import multiprocessing as mp, os, sys, time\n"
        "from concurrent.futures import ProcessPoolExecutor\n"
        "from aod_lerobot.procs import die_with_parent\n"
        "ex = ProcessPoolExecutor(2, mp_context=mp.get_context('fork'), initializer=die_with_parent)\n"
        "futures = [ex.submit(time.sleep, 60) for _ in range(2)]\n"
        "time.sleep(1.0)\n"
        "print(' '.join(str(p) for p in ex._processes), flush=True)\n"
        "time.sleep(60)\n"
    )  # fmt: skip
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    pids = [int(p) for p in proc.stdout.readline().split()]
    assert len(pids) == 2
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 10
    while time.time() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.1)
    assert not any(_alive(p) for p in pids)


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split()[2]
    except FileNotFoundError:
        return False
    return state != "Z"


def test_eval_refuses_to_mix_a_killed_runs_memory(synth_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    args = ["eval", "--policy", "expert", "--scenes", str(synth_root / "Home_002_1"), "--tasks-per-scene", "3", "--cmg", "--memory-dir", str(tmp_path / "m")]
    assert main([*args, "--out", str(tmp_path / "a")]) == 0
    _error([*args, "--out", str(tmp_path / "b")], capsys, "already holds the memory of Home_002_1", "--memory-continue")
    assert main([*args, "--memory-continue", "--out", str(tmp_path / "c")]) == 0


def test_a_torn_feature_cache_is_computed_again(synth_root: Path, tmp_path: Path) -> None:
    from aod_lerobot.avdb.scene import load_scene
    from aod_lerobot.policies.encoders import fingerprint
    from aod_lerobot.policies.image_features import cache_path, frozen_encoder, scan_features

    scene = load_scene(synth_root / "Home_001_1")
    enc = frozen_encoder("cnn", None, 8)
    first = scan_features(scene, enc, (32, 18), tmp_path)
    path = cache_path(tmp_path, scene, fingerprint(enc, (32, 18)))
    for torn in (path.read_bytes()[:100], b""):
        path.write_bytes(torn)
        assert (scan_features(scene, enc, (32, 18), tmp_path) == first).all() and path.stat().st_size > 100


# -- the learners' mechanisms, each removed by a mutant these tests catch ------------------------------------------


def test_gae_discounts_at_the_configs_gamma() -> None:
    from tensordict import TensorDict

    from aod_lerobot.rl.configs import GAILTrainConfig
    from aod_lerobot.rl.gail import advantage_module

    cfg = GAILTrainConfig()
    cfg.a2c.gamma, cfg.a2c.gae_lambda = 0.5, 1.0
    t = 4
    td = TensorDict({"state_value": torch.zeros(1, t, 1), "next": TensorDict({
        "reward": torch.tensor([[0.0, 0.0, 0.0, 1.0]]).unsqueeze(-1), "state_value": torch.zeros(1, t, 1),
        "done": torch.tensor([[False, False, False, True]]).unsqueeze(-1), "terminated": torch.tensor([[False, False, False, True]]).unsqueeze(-1),
    }, [1, t])}, [1, t])  # fmt: skip
    out = advantage_module(cfg)(td)
    torch.testing.assert_close(out["value_target"][0, :, 0], torch.tensor([0.125, 0.25, 0.5, 1.0]))


def test_dqn_wiring_double_q_prioritized_replay_and_dueling() -> None:
    from tensordict import TensorDict

    from aod_lerobot.avdb.state import DISTANCE
    from aod_lerobot.policies.aod_dqn.configuration_aod_dqn import AODDQNConfig
    from aod_lerobot.policies.aod_dqn.modeling_aod_dqn import AODDQNPolicy
    from aod_lerobot.rl.configs import DQNConfig
    from aod_lerobot.rl.dqn import q_loss, replay_buffer
    from aod_lerobot.rl.modules import q_value_actor

    feats = {"observation.state": {"type": "STATE", "shape": (16,)}, "observation.view_features": {"type": "STATE", "shape": (8,)}}
    from lerobot.configs import FeatureType, PolicyFeature

    inputs = {k: PolicyFeature(type=FeatureType.STATE, shape=v["shape"]) for k, v in feats.items()}
    policies = {}
    for variant in ("dqn", "d3qn"):
        cfg = AODDQNConfig(variant=variant, encoder="cnn", freeze_backbone=True, image_feature_dim=8, hidden_dim=16, input_features=inputs)
        policies[variant] = AODDQNPolicy(cfg)
    from torchrl.data import Categorical

    spec = Categorical(7)
    assert q_loss(policies["d3qn"], q_value_actor(policies["d3qn"], spec, True), DQNConfig()).double_dqn
    assert not q_loss(policies["dqn"], q_value_actor(policies["dqn"], spec, True), DQNConfig()).double_dqn
    # The dueling head: raising V(s) raises every action's Q by as much (a plain head has no V).
    batch = {"observation.state": torch.rand(3, 16), "observation.view_features": torch.rand(3, 8)}
    duel = policies["d3qn"]
    before = duel.q_values(batch)
    with torch.no_grad():
        duel.q.value[-1].bias += 2.0
    torch.testing.assert_close(duel.q_values(batch) - before, torch.full_like(before, 2.0))
    assert policies["dqn"].q.value is None
    # The paper's inputs by default: the distance columns move a baseline's Q-values only with use_distance.
    far = {**batch, "observation.state": batch["observation.state"].clone()}
    far["observation.state"][:, DISTANCE] += 3.0
    paper = policies["dqn"]
    torch.testing.assert_close(paper.q_values(far), paper.q_values(batch))
    reads = AODDQNPolicy(AODDQNConfig(variant="dqn", encoder="cnn", freeze_backbone=True, image_feature_dim=8, hidden_dim=16, input_features=inputs,
                                      use_distance=True))  # fmt: skip
    assert not torch.allclose(reads.q_values(far), reads.q_values(batch))
    # The loop's replay samples in proportion to priority^alpha.
    rb = replay_buffer(DQNConfig(buffer_size=4, batch_size=4000, prioritized_alpha=1.0))
    rb.extend(TensorDict({"x": torch.arange(4)}, [4]))
    rb.update_priority(torch.arange(4), torch.tensor([1.0, 1.0, 2.0, 4.0]))
    freq = torch.bincount(rb.sample()["index"], minlength=4).float() / 4000
    torch.testing.assert_close(freq, torch.tensor([1, 1, 2, 4]) / 8.0, atol=0.03, rtol=0)


def test_a_real_adversarial_run_trains_d_warms_the_critic_and_logs_every_gauge(gail_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    from safetensors.torch import load_file

    from aod_lerobot.rl.logging import GAUGES, REPORTED_GAUGES, last_quarter_gauges, read_metrics

    warm = tmp_path / "warm"
    assert main([*_gail(gail_dataset, synth_root, tmp_path / "cache", 0), "--policy.type=gail_aod", "--gail.warm_start_steps=5", f"--output_dir={warm}"]) == 0
    ckpt = warm / "checkpoints" / "last" / "pretrained_model"
    out = tmp_path / "adv"
    assert main([*_gail(gail_dataset, synth_root, tmp_path / "cache", 3), f"--policy.path={ckpt}", "--a2c.critic_warmup=2", "--gail.bc_weight=0",
                 "--gail.discriminator_warmup_updates=6", "--save_freq=1", f"--output_dir={out}"]) == 0  # fmt: skip
    w = {s: load_file(out / "checkpoints" / f"00000{s}" / "pretrained_model" / "model.safetensors") for s in (1, 2, 3)}
    w0 = load_file(ckpt / "model.safetensors")
    actor = [k for k in w0 if k.startswith(("actor.", "lstm.", "step_input."))]
    critic = [k for k in w0 if k.startswith("critic.")]
    disc = [k for k in w0 if k.startswith("discriminator.")]
    # The critic's warm-up: the actor stands still for two iterations while the critic and D learn.
    assert all(torch.equal(w[2][k], w0[k]) for k in actor) and any(not torch.equal(w[3][k], w0[k]) for k in actor)
    assert any(not torch.equal(w[1][k], w0[k]) for k in critic) and any(not torch.equal(w[1][k], w0[k]) for k in disc)
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines() if '"train"' in x]
    for key, _ in GAUGES:  # every iteration logs each gauge (None where the batch had no such state, e.g. no goal)
        assert all(key in r for r in rows) and any(r[key] is not None for r in rows), key
    assert all(r["d_loss"] > 0.5 for r in rows) and rows[0]["loss_critic_before"] > rows[0]["loss_critic"]
    assert (out / "gauges.png").is_file()
    # What a benchmark reports of the run: each gauge's mean over the last quarter of its iterations (here the last one of three).
    ended = last_quarter_gauges(read_metrics(out))
    assert set(ended) <= set(REPORTED_GAUGES) and "d_auc" in ended and ended["d_auc"] == rows[-1]["d_auc"]


@pytest.mark.slow
def test_a_trained_gail_aod_loads_from_its_own_folder_anywhere(bc_checkpoint: Path, gail_dataset: Path, synth_root: Path, tmp_path: Path) -> None:
    """Backbone weights named (by a relative path) at training are read only when the policy is built
    fresh: the saved folder alone, copied elsewhere after its run is gone, evaluates with `aod eval` and
    `lerobot-eval` from another directory, and sees the target box it is asked for."""
    from conftest import target_box_logit_change

    work = tmp_path / "work"
    shutil.copytree(bc_checkpoint, work / "bc")
    aod = Path(sys.executable).with_name("aod")
    args = [a for a in _gail(gail_dataset, synth_root, tmp_path / "cache", 1) if not a.startswith("--policy.image_feature_dim")]
    cmd = [str(aod), *args, "--policy.type=gail_aod", "--policy.pretrained_backbone_weights=bc", "--policy.freeze_backbone=true",
           "--gail.warm_start_steps=2", "--output_dir=out"]  # fmt: skip
    proc = subprocess.run(cmd, cwd=work, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    saved = work / "out" / "checkpoints" / "last" / "pretrained_model"
    assert json.loads((saved / "config.json").read_text())["pretrained_backbone_weights"] == "bc"  # what training was told, kept as a record
    moved = tmp_path / "elsewhere" / "gail_aod"
    shutil.copytree(saved, moved)
    shutil.rmtree(work)
    elsewhere = tmp_path / "cwd"
    elsewhere.mkdir()
    scan = synth_root / "Home_002_1"
    evals = [
        [str(aod), "eval", "--policy", str(moved), "--scenes", str(scan), "--tasks-per-scene", "3", "--cmg", "--out", "eval"],
        [str(aod.with_name("lerobot-eval")), "--env.type=avdb", "--env.discover_packages_path=aod_lerobot", f'--env.scene_dirs=["{scan}"]',
         "--env.observation_width=80", "--env.observation_height=45", f"--policy.path={moved}", "--policy.device=cpu", "--eval.n_episodes=2",
         "--eval.batch_size=1", "--output_dir=lerobot_eval"],
    ]  # fmt: skip
    for cmd in evals:
        proc = subprocess.run(cmd, cwd=elsewhere, capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert json.loads((elsewhere / "eval" / "results.json").read_text())["tasks"] == 3
    assert target_box_logit_change(moved, scan) > 1e-3


def _refused(args: list[str], capsys: pytest.CaptureFixture, *needles: str) -> None:
    """A flag's value outside its range: argparse's exit 2 with one line naming the flag."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as exc:
        main(args)
    err = capsys.readouterr().err.strip()
    assert exc.value.code == 2 and err.startswith("aod") and "\n" not in err, err
    for n in needles:
        assert n in err, err


def test_numbers_outside_their_range_are_refused_at_the_door(gail_dataset: Path, synth_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    """One mechanism (aod_lerobot.ranges) for the `aod` flags, the draccus configs of `aod train`, the env
    and policy configs and the reproduction profiles; nothing is written before the refusal."""
    from aod_lerobot.envs.configuration_avdb import AVDBEnvConfig
    from aod_lerobot.errors import ConfigFieldError
    from aod_lerobot.ranges import Range

    out = tmp_path / "out"
    scan = str(synth_root / "Home_002_1")
    ev = ["eval", "--policy", "random", "--scenes", scan, "--out", str(out)]
    cases = [
        ([*ev, "--cmg", "--u-th", "2"], "--u-th", "[0, 1]"),
        ([*ev, "--cmg", "--u-th", "nan"], "--u-th"),
        ([*ev, "--max-steps", "0"], "--max-steps", ">= 1"),
        ([*ev, "--cmg", "--odometry-noise", "-0.1"], "--odometry-noise"),
        ([*ev, "--cmg", "--view-tol", "-1"], "--view-tol"),
        ([*ev, "--cmg", "--gfe-tau", "0"], "--gfe-tau", "> 0"),
        ([*ev, "--cmg", "--n-step", "-1"], "--n-step"),
        ([*ev, "--seed", "-1"], "--seed"),
        ([*ev, "--tasks-per-scene", "0"], "--tasks-per-scene"),
        ([*ev, "--max-steps", "1.5"], "--max-steps", "an integer"),
        (["scenes", "make", "--out", str(out), "--rotations", "0"], "--rotations", ">= 4"),
        (["scenes", "make", "--out", str(out), "--homes", "0"], "--homes"),
        (["scenes", "make", "--out", str(out), "--scans", "-2"], "--scans"),
        (["scenes", "make", "--out", str(out), "--resolution", "0x90"], "--resolution"),
        (["expert", "generate", "--scenes", scan, "--strategy", "optimal", "--out", str(out), "--goal-distance", "0"], "--goal-distance"),
        (["expert", "generate", "--scenes", scan, "--strategy", "optimal", "--out", str(out), "--max-tasks", "0"], "--max-tasks"),
        (["dataset", "export", "--trajectories", "t", "--repo-id", "x/y", "--root", str(out), "--cmg-sequence-length", "0"], "--cmg-sequence-length"),
        (["show", "episode", "--tasks", "t", "--index", "-1", "--out", str(out)], "--index"),
        (["reproduce", "--out", str(out), "--seeds", "-1"], "--seeds"),
        (["demo", "--out", str(out), "--train-steps", "0"], "--train-steps"),
    ]
    for args, *needles in cases:
        _refused(args, capsys, *needles)
    # The draccus configs of `aod train`, the env config and the policy config, by their dotted flag.
    base = _gail(gail_dataset, synth_root, tmp_path / "cache", 1)
    for flag, value in (("--a2c.gamma", "1.5"), ("--collector.max_steps", "0"), ("--gail.discriminator_lr", "0"), ("--gail.bc_weight", "-1"),
                        ("--env.observation_width", "0"), ("--policy.lstm_hidden_size", "0"), ("--log_freq", "0")):  # fmt: skip
        _error([*base, "--policy.type=gail_aod", f"{flag}={value}", f"--output_dir={out}"], capsys, flag)
    _error(["train", "dagger", "--policy.type=aod_bc", "--dagger.beta_start=2", f"--env.scene_dirs=[\"{scan}\"]", f"--output_dir={out}"], capsys,
           "--dagger.beta_start", "[0, 1]")  # fmt: skip
    _error(["train", "dqn", "--dqn.eps_end=1.5", f'--env.scene_dirs=["{scan}"]', f"--output_dir={out}"], capsys, "--dqn.eps_end")
    with pytest.raises(ConfigFieldError, match="--env.episode_length"):  # as lerobot-eval builds it: not a ValueError, which draccus would hide
        AVDBEnvConfig(episode_length=0)
    # A reproduction profile, field by field.
    tiny = json.loads((Path(__file__).resolve().parents[1] / "configs" / "reproduce" / "tiny.json").read_text())
    for field, value, needle in (("bc_steps", 0, "'bc_steps'"), ("u_th", [0.5, 2.0], "'u_th'[1]"), ("resolution", [80, 0], "'resolution'[1]"),
                                 ("dataset_episodes", -3, "'dataset_episodes'"), ("gail_frames", 1.5, "'gail_frames'")):  # fmt: skip
        bad = tmp_path / f"bad_{field}.json"
        bad.write_text(json.dumps({**tiny, field: value}))
        _error(["reproduce", "--out", str(out), "--profile", str(bad)], capsys, str(bad), needle)
    assert not out.exists()
    # The mechanism itself: bounds open and closed, integers, None where optional, infinity only where it means something.
    assert Range(0, 1).contains(0.0) and Range(0, 1).contains(1) and not Range(0, 1, hi_open=True).contains(1.0)
    assert not Range(1, integer=True).contains(2.5) and not Range(1, integer=True).contains(True) and not Range(0).contains(None)
    assert not Range(0).contains(float("inf")) and Range(0, infinite=True).contains(float("inf"))
