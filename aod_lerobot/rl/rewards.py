"""The reward of a deep-RL baseline's run: its config and, for the classification reward, its
instance classifier (the one given, or one trained first into the run's folder), for either backend."""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

from aod_lerobot.rl.envs import EnvReward


def run_classifier(cfg: object) -> str:
    """The run's instance classifier: `--reward.classifier_path`, or one trained first into the run's
    folder (and recorded there, so that the reward and the encoder read the same one)."""
    path = cfg.reward.classifier_path
    if path is None:
        from aod_lerobot.rl.classifier import ClassifierTrainConfig, train_classifier

        path = Path(cfg.output_dir) / "classifier"
        if not (path / "config.json").is_file():
            logging.info("no --reward.classifier_path: training the instance classifier first (%s)", path)
            # Scored on the split's test scans when the run uses a split (never generating them otherwise).
            tests = [] if cfg.env.scene_dirs else ["ke_test", "ue_test"]
            train_classifier(ClassifierTrainConfig(env=cfg.env, output_dir=path, seed=cfg.seed, test_splits=tests))
        cfg.reward = replace(cfg.reward, classifier_path=str(path))
    return str(path)


def run_reward(cfg: object, kind: str, gamma: float) -> EnvReward:
    """`kind` (box | classification) with `cfg.reward`'s coefficients, its dense term discounted by the
    learner's `gamma` unless `--reward.discount` says otherwise (potential-based shaping: see
    `envs.rewards`), and, for the classification reward, the run's instance classifier (`run_classifier`)."""
    if cfg.reward.discount is None:
        cfg.reward = replace(cfg.reward, discount=gamma)  # recorded in the run's config: what it trained on
    classifier = None
    if kind == "classification":
        from aod_lerobot.envs.classifier import InstanceClassifier

        classifier = InstanceClassifier.from_pretrained(run_classifier(cfg))
    return EnvReward(replace(cfg.reward, kind=kind), classifier)
