"""The reward of a deep-RL baseline's run: its config and, for the classification reward, its
instance classifier (the one given, or one trained first into the run's folder), for either backend."""

from __future__ import annotations

import logging
from dataclasses import replace
from pathlib import Path

from aod_lerobot.envs.rewards import RewardConfig
from aod_lerobot.rl.envs import EnvReward


def run_reward(cfg: object, kind: str) -> EnvReward:
    """`kind` (box | classification) with `cfg.reward`'s coefficients; trains the classifier when the
    classification reward has none (`--reward.classifier_path`)."""
    reward: RewardConfig = replace(cfg.reward, kind=kind)
    classifier = None
    if kind == "classification":
        from aod_lerobot.envs.classifier import InstanceClassifier

        path = reward.classifier_path
        if path is None:
            from aod_lerobot.rl.classifier import ClassifierTrainConfig, train_classifier

            path = Path(cfg.output_dir) / "classifier"
            if not (path / "config.json").is_file():
                logging.info("no --reward.classifier_path: training the instance classifier first (%s)", path)
                # Scored on the split's test scans when the run uses a split (never generating them otherwise).
                tests = [] if cfg.env.scene_dirs else ["ke_test", "ue_test"]
                train_classifier(ClassifierTrainConfig(env=cfg.env, output_dir=path, seed=cfg.seed, test_splits=tests))
            reward = replace(reward, classifier_path=str(path))
            cfg.reward = reward
        classifier = InstanceClassifier.from_pretrained(path)
    return EnvReward(reward, classifier)
