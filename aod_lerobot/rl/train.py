"""`aod train <algo> [--flag=value ...]`: parse the lerobot-style config of one algorithm, run its loop.

(No `from __future__ import annotations` here: lerobot's `parser.wrap` reads the config class from
the wrapped function's annotation at run time.)
"""

import logging
import sys
from pathlib import Path

from lerobot.configs import parser

from aod_lerobot.errors import AODInputError
from aod_lerobot.ranges import checked_by_validate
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
# The policy each command trains when the flags name none (`aod train dqn --policy.variant=d3qn`).
DEFAULT_POLICY = {"gail": "gail_aod", "dqn": "aod_dqn", "reinforce": "aod_reinforce", "dagger": "aod_bc"}


def _check_config_file(path: Path) -> None:
    import json

    try:
        json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise AODInputError(f"--config_path={path}: not a readable training config ({exc})") from exc


def main(algorithm: str, argv: list[str]) -> Path:
    """Run `aod train <algorithm>` with `argv` as its flags; returns the last checkpoint folder."""
    import aod_lerobot.envs  # noqa: F401 - registers the avdb env type
    import aod_lerobot.policies  # noqa: F401 - registers the policy types

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    for a in argv:  # draccus reads --config_path before any check of ours: say plainly what is missing
        if a.startswith("--config_path="):
            path = Path(a.split("=", 1)[1])
            if not path.is_file():
                raise AODInputError(f"--config_path={path}: no such checkpoint config (resume from OUT/checkpoints/<step>/pretrained_model/train_config.json)")
            _check_config_file(path)
    saved = sys.argv
    named = any(a.startswith(("--policy.type", "--policy.path", "--config_path", "-h", "--help")) for a in argv)
    if algorithm in DEFAULT_POLICY and not named:
        argv = [f"--policy.type={DEFAULT_POLICY[algorithm]}", *argv]
    sys.argv = [f"aod train {algorithm}", *argv]
    try:
        with checked_by_validate():  # ranges: one line from the config's validate(), not lerobot's parser's exit 1
            return ALGORITHMS[algorithm]()
    finally:
        sys.argv = saved
