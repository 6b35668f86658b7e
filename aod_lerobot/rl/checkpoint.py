"""Checkpoints in lerobot's layout, written atomically:

    OUTPUT/checkpoints/<step>/pretrained_model/   policy (save_pretrained), processors, train_config.json
    OUTPUT/checkpoints/<step>/training_state/     optimisers, step, RNG states (lerobot's own writers)
    OUTPUT/checkpoints/last -> <step>

A checkpoint is built in a hidden temporary folder and renamed into place, then `last` is switched
to it with one rename, so an interrupted save never leaves a half checkpoint behind `last`.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Callable
from pathlib import Path

from lerobot.common.train_utils import get_step_checkpoint_dir, load_training_state, save_training_state
from lerobot.configs.train import TrainPipelineConfig
from lerobot.policies.pretrained import PreTrainedPolicy
from lerobot.utils.constants import LAST_CHECKPOINT_LINK, PRETRAINED_MODEL_DIR, TRAINING_STATE_DIR
from torch.optim import Optimizer

from aod_lerobot.errors import AODInputError


def save_checkpoint(
    cfg: TrainPipelineConfig, step: int, policy: PreTrainedPolicy, optimizers: dict[str, Optimizer], preprocessor: object = None,
    postprocessor: object = None, extra_state: dict[str, Callable[[Path], None]] | None = None,
) -> Path:  # fmt: skip
    """`extra_state`: file name -> a writer of what else the loop needs to resume exactly (written into
    `training_state/` before the checkpoint is renamed into place)."""
    final = get_step_checkpoint_dir(Path(cfg.output_dir), cfg.steps, step)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        model_dir = tmp / PRETRAINED_MODEL_DIR
        policy.save_pretrained(model_dir)
        cfg.save_pretrained(model_dir)
        for proc in (preprocessor, postprocessor):
            if proc is not None:
                proc.save_pretrained(model_dir)
        save_training_state(tmp, step, optimizer=optimizers)
        for name, write in (extra_state or {}).items():
            write(tmp / TRAINING_STATE_DIR / name)
        if final.exists():  # the same step written again (a resumed run): replace it whole
            shutil.rmtree(final)
        tmp.rename(final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    link = final.parent / LAST_CHECKPOINT_LINK
    tmp_link = final.parent / f".{LAST_CHECKPOINT_LINK}.tmp"
    tmp_link.unlink(missing_ok=True)
    tmp_link.symlink_to(final.name)
    os.replace(tmp_link, link)
    return final


def load_checkpoint(checkpoint_dir: Path, optimizers: dict[str, Optimizer]) -> int:
    """Restore optimisers and RNG states of `checkpoint_dir` (its policy is loaded by `--policy.path`
    / resume); returns the step it was written at. A damaged file is an error naming it."""
    state = Path(checkpoint_dir) / TRAINING_STATE_DIR
    for f in sorted(state.rglob("*")) if state.is_dir() else []:
        check_state_file(f)
    try:
        step, _, _ = load_training_state(Path(checkpoint_dir), optimizers, None)
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        raise AODInputError(f"{state}: the training state cannot be restored ({type(exc).__name__}: {exc})") from exc
    return step


def check_state_file(path: Path) -> None:
    """A checkpoint file that is torn or not what its name says is an `AODInputError` naming it."""
    import json

    from safetensors import safe_open

    try:
        if path.suffix == ".safetensors":
            with safe_open(str(path), framework="pt") as fh:
                for key in fh.keys():
                    fh.get_slice(key)
        elif path.suffix == ".json":
            json.loads(path.read_text())
    except Exception as exc:  # noqa: BLE001 - safetensors raises its own error type for a torn file
        raise AODInputError(f"{path}: a damaged checkpoint file ({type(exc).__name__}: {exc}); resume from an earlier checkpoint") from exc


def last_checkpoint(output_dir: Path) -> Path:
    return Path(output_dir) / "checkpoints" / LAST_CHECKPOINT_LINK
