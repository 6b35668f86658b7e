"""`aod train <algo> [--flag=value ...]`: parse the lerobot-style config of one algorithm, run its loop.

(No `from __future__ import annotations` here: lerobot's `parser.wrap` reads the config class from
the wrapped function's annotation at run time.)
"""

import logging
import sys
from pathlib import Path

from lerobot.configs import parser

from aod_lerobot.rl.classifier import ClassifierTrainConfig
from aod_lerobot.rl.configs import DAggerTrainConfig, DQNTrainConfig, GAILTrainConfig, ReinforceTrainConfig


@parser.wrap()
def gail(cfg: GAILTrainConfig) -> Path:
    from aod_lerobot.rl.gail import train_gail

    return train_gail(cfg)


@parser.wrap()
def dqn(cfg: DQNTrainConfig) -> Path:
    from aod_lerobot.rl.dqn import train_dqn

    return train_dqn(cfg)


@parser.wrap()
def reinforce(cfg: ReinforceTrainConfig) -> Path:
    from aod_lerobot.rl.reinforce import train_reinforce

    return train_reinforce(cfg)


@parser.wrap()
def dagger(cfg: DAggerTrainConfig) -> Path:
    from aod_lerobot.rl.dagger import train_dagger

    return train_dagger(cfg)


@parser.wrap()
def classifier(cfg: ClassifierTrainConfig) -> Path:
    from aod_lerobot.rl.classifier import train_classifier

    return train_classifier(cfg)


ALGORITHMS = {"gail": gail, "dqn": dqn, "reinforce": reinforce, "dagger": dagger, "classifier": classifier}


def main(algorithm: str, argv: list[str]) -> Path:
    """Run `aod train <algorithm>` with `argv` as its flags; returns the last checkpoint folder."""
    import aod_lerobot.envs  # noqa: F401 - registers the avdb env type
    import aod_lerobot.policies  # noqa: F401 - registers the policy types

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    logging.getLogger("lerobot.utils.import_utils").setLevel(logging.ERROR)
    saved = sys.argv
    sys.argv = [f"aod train {algorithm}", *argv]
    try:
        return ALGORITHMS[algorithm]()
    finally:
        sys.argv = saved
