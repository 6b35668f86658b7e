from __future__ import annotations

import json
import shutil
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

from aod_lerobot.avdb import ACTIONS
from aod_lerobot.avdb.state import STATE_DIM
from aod_lerobot.envs.rewards import BoxReward, ClassificationReward, RewardConfig, TensorReward
from aod_lerobot.errors import AODInputError

FORWARD, DONE = ACTIONS.index("forward"), ACTIONS.index("done")


class Scripted(gym.Env):
    """Steps through given (box, info) pairs: a hand-made transition sequence."""

    observation_space = gym.spaces.Dict({"agent_pos": gym.spaces.Box(-np.inf, np.inf, (STATE_DIM,))})
    action_space = gym.spaces.Discrete(7)

    def __init__(self, steps: list[tuple[tuple, dict]]) -> None:
        self.steps = steps

    def _obs(self, box: tuple) -> dict:
        s = np.zeros(STATE_DIM, np.float32)
        s[:4] = box
        return {"agent_pos": s}

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[dict, dict]:
        self.k = 0
        return self._obs(self.steps[0][0]), {}

    def step(self, action: int) -> tuple[dict, float, bool, bool, dict]:
        self.k += 1
        box, info = self.steps[self.k]
        full = {"is_success": False, "failure": "", **info}
        return self._obs(box), 0.0, bool(full["failure"] or action == DONE), False, full


def test_box_reward_signs() -> None:
    small, large, off = (0.45, 0.45, 0.55, 0.55), (0.4, 0.4, 0.6, 0.6), (0.0, 0.45, 0.1, 0.55)
    cfg = RewardConfig(discount=1.0)  # the plain difference: an unchanged box earns exactly nothing
    env = BoxReward(Scripted([(small, {}), (large, {}), (off, {}), (off, {"failure": "collision"})]), cfg)
    env.reset()
    assert env.step(FORWARD)[1] > 0  # the box grows
    assert env.step(FORWARD)[1] < 0  # it shrinks and leaves the centre
    assert env.step(FORWARD)[1] == pytest.approx(-cfg.collision_penalty)  # no box change, a collision
    for info, expected in (({"is_success": True}, cfg.success_bonus), ({"failure": "done_too_far"}, -cfg.wrong_done_penalty)):
        env = BoxReward(Scripted([(large, {}), (large, info)]), cfg)
        env.reset()
        assert env.step(DONE)[1] == pytest.approx(expected)
    env = BoxReward(Scripted([(large, {}), ((0, 0, 0, 0), {"failure": "target_lost"})]), cfg)
    env.reset()
    assert env.step(FORWARD)[1] < -cfg.lost_penalty + 1e-9


@pytest.mark.parametrize("kind", ["box", "classification"])
def test_dense_reward_is_potential_based_shaping(kind: str) -> None:
    """With the learner's discount, the dense terms of a trajectory sum (discounted) to
    gamma^T Phi(o_T) - Phi(o_0): hovering by the target for ever earns nothing. The plain difference
    pays (1 - gamma) Phi for every step spent there instead, which outgrows the success bonus."""
    boxes = [(0.45, 0.45, 0.55, 0.55), (0.4, 0.4, 0.6, 0.6), (0.3, 0.3, 0.7, 0.7), (0.25, 0.3, 0.65, 0.7)] + [(0.3, 0.3, 0.7, 0.7)] * 40
    gamma = 0.95

    def rollout(discount: float) -> tuple[float, object]:
        cfg = RewardConfig(kind=kind, discount=discount)
        script = Scripted([(b, {}) for b in boxes])
        env = BoxReward(script, cfg) if kind == "box" else ClassificationReward(script, cfg, None)
        if kind == "classification":  # the measure: the box's width, standing in for the classifier's confidence
            env.measure = lambda obs: float(obs["agent_pos"][2] - obs["agent_pos"][0])
        env.reset()
        ret = sum(gamma**t * env.step(FORWARD)[1] for t in range(len(boxes) - 1))
        return ret, env

    shaped, env = rollout(gamma)
    phi = lambda b: env.potential(env.measure({"agent_pos": np.array([*b, *[0.0] * (STATE_DIM - 4)], np.float32)}))  # noqa: E731
    T = len(boxes) - 1
    assert shaped == pytest.approx(gamma**T * phi(boxes[-1]) - phi(boxes[0]), abs=1e-5)
    plain, _ = rollout(1.0)
    # the difference's bonus for each step at the final box: (1 - gamma) Phi per step, discounted
    hover = sum(gamma**t * (1 - gamma) * phi(boxes[-1]) for t in range(3, T))
    assert plain - shaped > 0.8 * hover > 0


def test_a_run_discounts_the_dense_reward_by_its_learners_gamma() -> None:
    from aod_lerobot.rl.configs import DQNTrainConfig, ReinforceTrainConfig
    from aod_lerobot.rl.rewards import run_reward

    cfg = DQNTrainConfig()
    cfg.dqn.gamma = 0.9
    assert run_reward(cfg, "box", cfg.dqn.gamma).cfg.discount == 0.9 and cfg.reward.discount == 0.9
    cfg = ReinforceTrainConfig()  # REINFORCE keeps the plain difference by default (configs.ReinforceTrainConfig)
    cfg.reward.kind = "box"
    assert cfg.reward.discount == 1.0 and run_reward(cfg, "box", cfg.reinforce.gamma).cfg.discount == 1.0
    cfg.reward.discount = None  # --reward.discount=null: the learner's gamma
    assert run_reward(cfg, "box", cfg.reinforce.gamma).cfg.discount == cfg.reinforce.gamma
    with pytest.raises(AODInputError, match="discount is unset"):  # no run to set it: refused when built, before any step
        BoxReward(Scripted([((0.4, 0.4, 0.6, 0.6), {})] * 2), RewardConfig())
    with pytest.raises(AODInputError, match="discount is unset"):
        TensorReward(RewardConfig())


@pytest.mark.parametrize("algorithm", ["gail", "dqn", "reinforce", "dagger", "classifier"])
def test_a_flag_into_a_section_keeps_that_sections_other_defaults(algorithm: str) -> None:
    """draccus builds a section that any flag names from its class's defaults, dropping what a default_factory set:
    with `AVDBEnvConfig(split="train")` and `RewardConfig(kind="classification", discount=1.0)` as factories,
    `aod train dqn --env.backend=gym` trained on ue_test and `aod train reinforce --reward.classifier_path=C` on the
    box reward, potential-based. Every section of every `aod train` config, each given one of its own fields at
    its default value, must parse to the section it is without the flag."""
    import dataclasses

    import draccus

    import aod_lerobot.envs  # noqa: F401 - registers the avdb env type
    import aod_lerobot.policies  # noqa: F401
    from aod_lerobot.rl.classifier import ClassifierTrainConfig
    from aod_lerobot.rl.configs import DAggerTrainConfig, DQNTrainConfig, GAILTrainConfig, ReinforceTrainConfig
    from aod_lerobot.rl.train import DEFAULT_POLICY

    cls = {"gail": GAILTrainConfig, "dqn": DQNTrainConfig, "reinforce": ReinforceTrainConfig, "dagger": DAggerTrainConfig,
           "classifier": ClassifierTrainConfig}[algorithm]  # fmt: skip
    base = [f"--policy.type={DEFAULT_POLICY[algorithm]}"] if algorithm in DEFAULT_POLICY else []
    bare = draccus.parse(cls, args=base)
    checked = []
    for f in dataclasses.fields(cls):
        section = getattr(bare, f.name)
        if f.default_factory is dataclasses.MISSING or not dataclasses.is_dataclass(section):
            continue
        leaf = next((g for g in dataclasses.fields(section) if type(getattr(section, g.name)) in (str, int, float, bool)), None)
        if leaf is None:
            continue
        value = getattr(section, leaf.name)
        flagged = draccus.parse(cls, args=[*base, f"--{f.name}.{leaf.name}={str(value).lower() if isinstance(value, bool) else value}"])
        assert getattr(flagged, f.name) == section, f"--{f.name}.{leaf.name} reset the other fields of {f.name}"
        checked.append(f.name)
    assert "env" in checked and (algorithm not in ("dqn", "reinforce") or "reward" in checked)
    assert bare.env.split == "train"
    if algorithm == "reinforce":
        assert (bare.reward.kind, bare.reward.discount) == ("classification", 1.0)


@pytest.mark.parametrize("algorithm", ["gail", "dqn", "reinforce", "dagger", "classifier"])
def test_every_aod_train_prints_its_help(algorithm: str, capsys: pytest.CaptureFixture[str]) -> None:
    """`aod train <algo> --help` prints every field with its comment as help, its policy's too (the same text as
    `lerobot-train --policy.type=aod_bc --help`); argparse formats that text with `%`, so a comment with a bare `%`
    in it ("58 % of the tasks", "29 % of the main job's frames") made --help a traceback."""
    from aod_lerobot.rl.train import DEFAULT_POLICY, main

    policy = [f"--policy.type={DEFAULT_POLICY[algorithm]}"] if algorithm in DEFAULT_POLICY else []
    with pytest.raises(SystemExit) as exit_info:
        main(algorithm, [*policy, "--help"])
    assert exit_info.value.code in (0, None)
    out = capsys.readouterr().out
    assert "--env.split" in out and (not policy or "--policy.device" in out)


def test_classification_reward_follows_the_classifier(detour_scan: Path) -> None:
    from aod_lerobot.envs import AODEnv

    class Confident:
        """Confidence 0.9 in image 0 (S facing +x), 0.3 in image 12 (B facing +x)."""

        def confidence_table(self, scene: object) -> np.ndarray:
            t = np.zeros((len(scene), 34), np.float32)
            t[0, 12], t[12, 12] = 0.9, 0.3
            return t

    cfg = RewardConfig(kind="classification", discount=0.95)
    env = ClassificationReward(AODEnv(detour_scan), cfg, Confident())
    env.reset(options={"start": "000910000010101.jpg", "target": "hunts_sauce"})
    _, r, *_ = env.step(ACTIONS.index("left"))  # S -> B: the confidence falls from 0.9 to 0.3
    assert r == pytest.approx((0.95 * 0.3 - 0.9) * cfg.confidence_weight)


def test_classifier_beats_chance(synth_root: Path, tmp_path: Path) -> None:
    from aod_lerobot.envs.classifier import InstanceClassifier
    from aod_lerobot.envs.configuration_avdb import AVDBEnvConfig
    from aod_lerobot.rl.classifier import ClassifierTrainConfig, train_classifier

    out = tmp_path / "classifier"
    cfg = ClassifierTrainConfig(env=AVDBEnvConfig(scene_dirs=[str(synth_root / "Home_001_1")]), output_dir=out, steps=250, batch_size=64, test_splits=[])
    train_classifier(cfg)
    scores = json.loads((out / "metrics.json").read_text())["accuracy"]
    assert scores["held_out"] > max(0.6, 3 * scores["chance"])
    assert "held_out" in (out / "README.md").read_text()
    model = InstanceClassifier.from_pretrained(out)
    from aod_lerobot.avdb import load_scene

    scene = load_scene(synth_root / "Home_001_1")
    table = model.confidence_table(scene)
    i = next(k for k, bs in enumerate(scene.boxes) if bs)
    assert table.shape == (len(scene), 34) and 0 < table[i, scene.boxes[i][0].instance_id] <= 1
    assert table[[k for k, bs in enumerate(scene.boxes) if not bs][0]].sum() == 0


def test_double_q_target_differs_from_the_plain_target() -> None:
    from tensordict import TensorDict
    from torch import nn
    from torchrl.data import Categorical
    from torchrl.modules import QValueActor
    from torchrl.objectives import DQNLoss

    torch.manual_seed(0)
    qnet = QValueActor(nn.Linear(4, 3), in_keys=["obs"], spec=Categorical(3))
    batch = TensorDict(
        {"obs": torch.randn(8, 4), "action": torch.randint(0, 3, (8,)),
         "next": {"obs": torch.randn(8, 4), "reward": torch.ones(8, 1), "done": torch.zeros(8, 1, dtype=torch.bool),
                  "terminated": torch.zeros(8, 1, dtype=torch.bool)}},
        batch_size=[8],
    )  # fmt: skip
    plain, double = DQNLoss(qnet, delay_value=True), DQNLoss(qnet, delay_value=True, double_dqn=True)
    for loss in (plain, double):
        loss.make_value_estimator(gamma=0.9)

    def td_errors(target: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """Both losses' TD errors on the batch with `target` as their (shared) target network."""
        with torch.no_grad():
            for loss in (plain, double):
                for k, v in loss.target_value_network_params.items(True, True):
                    v.copy_(target[k])
        a, b = batch.clone(), batch.clone()
        plain(a)
        double(b)
        return a["td_error"], b["td_error"]

    # A target network that disagrees with the online one: the plain target takes the target network's
    # max, double Q the target network's value of the online network's argmax.
    assert not torch.allclose(*td_errors({k: torch.randn_like(v) for k, v in plain.target_value_network_params.items(True, True)}))
    # With a target equal to the online network, both targets agree.
    torch.testing.assert_close(*td_errors(dict(plain.value_network_params.items(True, True))))


def test_dueling_head_splits_value_and_advantage() -> None:
    from aod_lerobot.policies.aod_dqn.modeling_aod_dqn import QHead

    head = QHead(8, 16, 7, dueling=True)
    x = torch.randn(5, 8)
    q = head(x)
    a = head.advantage(x)
    torch.testing.assert_close(q, head.value(x) + a - a.mean(-1, keepdim=True))
    torch.testing.assert_close(q.mean(-1, keepdim=True), head.value(x))  # the advantage has mean zero
    assert QHead(8, 16, 7, dueling=False).value is None


def test_prioritized_sampler_is_proportional() -> None:
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from aod_lerobot.rl.replay import ProportionalPrioritizedSampler

    torch.manual_seed(0)
    sampler = ProportionalPrioritizedSampler(100, alpha=1.0, beta=1.0)
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100), sampler=sampler, batch_size=4000, priority_key="td_error")
    from tensordict import TensorDict

    rb.extend(TensorDict({"x": torch.arange(4.0)}, batch_size=[4]))
    td = rb.sample()
    assert {"index", "priority_weight"} <= set(td.keys())
    td.set("td_error", torch.tensor([1.0, 1.0, 2.0, 4.0])[td["index"]])
    rb.update_priority(td["index"], td["td_error"])
    td = rb.sample()
    freq = torch.bincount(td["index"], minlength=4).float() / len(td["index"])
    torch.testing.assert_close(freq, torch.tensor([1, 1, 2, 4]) / 8.0, atol=0.03, rtol=0)
    weights = td["priority_weight"][td["index"] == 3]
    torch.testing.assert_close(weights, torch.full_like(weights, 0.25))  # (p_i / p_min)^-beta


def _run(args: list[str]) -> None:
    from aod_lerobot.cli import main

    assert main(args) == 0


def test_dqn_and_reinforce_end_to_end(synth_root: Path, tmp_path: Path) -> None:
    common = [
        f'--env.scene_dirs=["{synth_root / "Home_001_1"}"]', "--env.observation_width=64", "--env.observation_height=36", "--steps=3",
        "--collector.num_envs=2", "--collector.parallel=false", "--collector.frames_per_batch=32", "--env_eval_freq=3", "--eval_tasks_per_scene=2",
        "--policy.push_to_hub=false", "--policy.device=cpu", "--policy.image_feature_dim=32", "--policy.hidden_dim=32",
    ]  # fmt: skip
    _run(["train", "classifier", f'--env.scene_dirs=["{synth_root / "Home_001_1"}"]', f"--output_dir={tmp_path / 'cls'}", "--steps=20",
          "--test_splits=[]"])  # fmt: skip
    runs = {
        "d3qn_c": ["train", "dqn", "--policy.type=aod_dqn", "--policy.variant=d3qn_c", "--dqn.init_random_frames=32", "--dqn.batch_size=16",
                   f"--reward.classifier_path={tmp_path / 'cls'}", *common],
        # The baseline's own encoder on pixels (the gym path), and the frozen classifier trunk (the batched env) below.
        "dqn": ["train", "dqn", "--policy.type=aod_dqn", "--policy.variant=dqn", "--dqn.init_random_frames=32", "--dqn.batch_size=16", "--policy.encoder=cnn",
                "--policy.freeze_backbone=false", *common],
        "reinforce": ["train", "reinforce", "--policy.type=aod_reinforce", f"--reward.classifier_path={tmp_path / 'cls'}", "--reinforce.entropy_coeff=0",
                      *common],
        "reinforce_entropy": ["train", "reinforce", "--policy.type=aod_reinforce", f"--reward.classifier_path={tmp_path / 'cls'}",
                              "--reinforce.entropy_coeff=100", *common],
    }  # fmt: skip
    for name, args in runs.items():
        out = tmp_path / name
        _run([*args, f"--output_dir={out}"])
        ckpt = out / "checkpoints" / "last" / "pretrained_model"
        rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
        assert [r["step"] for r in rows if r["kind"] == "train"] == [1, 2, 3] and [r["step"] for r in rows if r["kind"] == "val"] == [0, 3]
        assert (out / "val_sr.png").is_file()
        _run(["eval", "--policy", str(ckpt), "--scenes", str(synth_root / "Home_002_1"), "--tasks-per-scene", "2", "--out", str(out / "eval")])
        assert json.loads((out / "eval" / "results.json").read_text())["tasks"] == 2
    cfg = json.loads((tmp_path / "d3qn_c" / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())
    assert cfg["type"] == "aod_dqn" and cfg["variant"] == "d3qn_c"
    # The entropy bonus (100 against none): the same first batch (same seed, same weights: the log's entropy from the batch's logits
    # equals the bonus's own forward), then a policy pushed towards uniform.
    ent = {name: [json.loads(x)["entropy"] for x in (tmp_path / name / "metrics.jsonl").read_text().splitlines() if '"train"' in x]
           for name in ("reinforce", "reinforce_entropy")}  # fmt: skip
    assert ent["reinforce"][0] == pytest.approx(ent["reinforce_entropy"][0], rel=1e-5)
    assert ent["reinforce_entropy"][-1] > ent["reinforce"][-1] and ent["reinforce_entropy"][-1] > ent["reinforce_entropy"][0]
    dqn_rows = [json.loads(x) for x in (tmp_path / "dqn" / "metrics.jsonl").read_text().splitlines() if '"train"' in x]
    assert dqn_rows[-1]["q_loss"] is not None and dqn_rows[-1]["epsilon"] < 1.0
    # The classifier trunk's weights are in each saved folder: the copies evaluate with the classifier gone.
    shutil.rmtree(tmp_path / "cls")
    for name in ("d3qn_c", "reinforce"):
        moved = tmp_path / "moved" / name
        shutil.copytree(tmp_path / name / "checkpoints" / "last" / "pretrained_model", moved)
        _run(["eval", "--policy", str(moved), "--scenes", str(synth_root / "Home_002_1"), "--tasks-per-scene", "2", "--out", str(tmp_path / f"{name}_eval")])
        assert json.loads((tmp_path / f"{name}_eval" / "results.json").read_text())["tasks"] == 2


def test_a_c_variant_trains_its_classifier_first(synth_root: Path, tmp_path: Path) -> None:
    from aod_lerobot.rl.configs import DQNTrainConfig
    from aod_lerobot.rl.rewards import run_reward

    cfg = DQNTrainConfig()
    cfg.env.scene_dirs = [str(synth_root / "Home_001_1")]
    cfg.output_dir = tmp_path / "run"
    cfg.seed = 0
    import aod_lerobot.rl.classifier as cls_mod

    real = cls_mod.ClassifierTrainConfig
    cls_mod.ClassifierTrainConfig = lambda **kw: real(**{**kw, "steps": 5})  # keep the test short
    try:
        reward = run_reward(cfg, "classification", cfg.dqn.gamma)
    finally:
        cls_mod.ClassifierTrainConfig = real
    assert (tmp_path / "run" / "classifier" / "config.json").is_file() and cfg.reward.classifier_path == str(tmp_path / "run" / "classifier")
    assert callable(reward.wrapper()) and reward.classifier is not None


@pytest.mark.slow
def test_dqn_learns_to_beat_random_on_a_small_scan(synth_root: Path, tmp_path: Path) -> None:
    """A real, small run on the batched env: D3QN on the box reward, 200k frames, then the long-term
    harness on the same scan's tasks against Random's SR on the very same task sequence. Batches of 64 give
    four times the updates of the default 256 at the same sampled transitions per frame: 0.55-0.70 SR against
    Random's 0.02-0.05 here (two task seeds, two training seeds), where 256 needed 500k frames. On the plain
    difference (`--reward.discount=1`): this checks the loop, and at 200k frames the plain difference's bonus
    for standing by the target is what it learns first; the default, potential-based form is better at the
    reproduction's 2M frames (BENCHMARKS.md) and reaches 0.25 here."""
    from aod_lerobot.eval import make_agent, run_long_term
    from aod_lerobot.eval.agents import LeRobotAgent

    scan = synth_root / "Home_001_1"
    out = tmp_path / "d3qn"
    _run(["train", "dqn", "--policy.variant=d3qn", "--policy.encoder=cnn", "--policy.freeze_backbone=true", "--policy.image_feature_dim=16",
          "--policy.push_to_hub=false", f'--env.scene_dirs=["{scan}"]', "--env.observation_width=64", "--env.observation_height=36",
          "--collector.num_envs=64", "--collector.total_frames=200000", "--dqn.init_random_frames=4000", "--dqn.annealing_frames=60000",
          "--dqn.target_update_frames=5000", "--dqn.batch_size=64", "--reward.discount=1.0", "--env_eval_freq=0", f"--output_dir={out}"])  # fmt: skip
    trained = LeRobotAgent(out / "checkpoints" / "last" / "pretrained_model")
    dqn, _ = run_long_term(trained, [scan], tasks_per_scene=60, seed=3, resolution=trained.resolution, progress=False)
    rnd, _ = run_long_term(make_agent("random", seed=3), [scan], tasks_per_scene=60, seed=3, resolution=trained.resolution, progress=False)
    assert dqn["sr"] >= rnd["sr"] + 0.25, (dqn["sr"], rnd["sr"])
