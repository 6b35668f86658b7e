"""Weight averaging over one training's saved checkpoints (stochastic weight averaging: Izmailov et al.,
2018, "Averaging Weights Leads to Wider Optima and Better Generalization"; torch's `swa_utils` does it
inside a loop, this does it on the folders lerobot-train already writes).

lerobot-train saves a `pretrained_model/` every `--save_freq` steps. At a constant learning rate (`aod_bc`
has no scheduler) the weights keep moving around a region of low training loss without settling; their
mean over the second half of a training sits nearer that region's centre, and decides better in homes
the policy never saw (BENCHMARKS.md, "Weight averaging"). The result is a saved policy like any other:
`from_pretrained`, `aod eval`, `lerobot-eval`, the Hub.

Only checkpoints of one training average meaningfully: two seeds' networks are not aligned unit by unit.
Same config, same processors (the dataset's statistics) and same tensors are checked; a network with
BatchNorm statistics is refused (they would need recomputing on data, `torch.optim.swa_utils.update_bn`).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch
from safetensors import safe_open
from safetensors.torch import load_file, save_file

from aod_lerobot.errors import AODInputError

WEIGHTS = "model.safetensors"
CONFIG = "config.json"
SOURCES = "averaged_from.json"  # written beside the weights: which checkpoints, so the average can be traced
_BATCHNORM = ("running_mean", "running_var", "num_batches_tracked")


def run_checkpoints(run: str | Path, from_step: int = 0) -> list[Path]:
    """A lerobot-train output folder's `checkpoints/NNNNNN/pretrained_model` from step `from_step` on, in step order."""
    run = Path(run)
    found = sorted((int(d.name), d / "pretrained_model") for d in (run / "checkpoints").glob("[0-9]*") if d.name.isdigit())
    found = [(s, p) for s, p in found if p.is_dir()]
    if not found:
        raise AODInputError(f"{run}: no checkpoints/NNNNNN/pretrained_model (a lerobot-train output folder; --save_freq sets how often it saves)")
    picked = [p for s, p in found if s >= from_step]
    if not picked:
        raise AODInputError(f"{run}: no checkpoint at step {from_step} or later (saved: {', '.join(str(s) for s, _ in found)})")
    return picked


def average_checkpoints(checkpoints: list[str | Path], out: str | Path, *, overwrite: bool = False) -> Path:
    """Write to `out` a saved policy whose every float tensor is the mean of `checkpoints`' (each a
    `pretrained_model` folder of the same training); config, processors and integer tensors are the last
    checkpoint's, checked equal in every other. Written beside `out` and renamed into place."""
    paths = [Path(c) for c in checkpoints]
    if len(paths) < 2:
        raise AODInputError(f"weight averaging needs at least two checkpoints, got {len(paths)}")
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out}: exists (pass overwrite=True / --overwrite to replace it)")
    last = paths[-1]
    reference = _config(last)
    for p in paths[:-1]:
        _same_config(p, _config(p), last, reference)
        _same_processors(p, last)
    total: dict[str, torch.Tensor] = {}
    first: dict[str, torch.Tensor] = {}
    for p in paths:
        state = load_file(str(p / WEIGHTS))
        bn = sorted(k for k in state if k.rsplit(".", 1)[-1] in _BATCHNORM)
        if bn:
            raise AODInputError(f"{p / WEIGHTS}: tensor {bn[0]!r} is a BatchNorm statistic; averaging such a network needs them recomputed "
                                "on data (torch.optim.swa_utils.update_bn), which this does not do")  # fmt: skip
        if not first:
            first = state
            total = {k: v.double() for k, v in state.items() if v.is_floating_point()}
            continue
        if set(state) != set(first):
            extra, missing = sorted(set(state) - set(first)), sorted(set(first) - set(state))
            raise AODInputError(f"{p / WEIGHTS}: other tensors than {paths[0] / WEIGHTS} (extra {extra[:3]}, missing {missing[:3]}): "
                                "not a checkpoint of the same network")  # fmt: skip
        for k, v in state.items():
            if v.shape != first[k].shape or v.dtype != first[k].dtype:
                raise AODInputError(f"{p / WEIGHTS}: tensor {k!r} is {tuple(v.shape)} {v.dtype}, {tuple(first[k].shape)} {first[k].dtype} in "
                                    f"{paths[0] / WEIGHTS}")  # fmt: skip
            if v.is_floating_point():
                total[k] += v.double()
            elif not torch.equal(v, first[k]):
                raise AODInputError(f"{p / WEIGHTS}: integer tensor {k!r} differs from {paths[0] / WEIGHTS}'s; it cannot be averaged")
    averaged = {k: (total[k] / len(paths)).to(v.dtype) if v.is_floating_point() else v for k, v in first.items()}
    with safe_open(str(last / WEIGHTS), framework="pt") as f:
        metadata = f.metadata()
    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    shutil.copytree(last, tmp)
    save_file(averaged, str(tmp / WEIGHTS), metadata=metadata)
    (tmp / SOURCES).write_text(json.dumps({"checkpoints": [str(p) for p in paths], "how": "uniform mean of every float tensor"}, indent=1) + "\n")
    if out.exists():
        old = out.with_name(out.name + ".old")
        if old.exists():
            shutil.rmtree(old)
        out.rename(old)
        tmp.rename(out)
        shutil.rmtree(old)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp.rename(out)
    return out


def _config(folder: Path) -> dict:
    path = folder / CONFIG
    if not (folder / WEIGHTS).is_file() or not path.is_file():
        raise AODInputError(f"{folder}: not a saved lerobot policy (needs {CONFIG} and {WEIGHTS}; pass .../pretrained_model)")
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise AODInputError(f"{path}: not valid JSON ({exc})") from exc


def _same_config(path: Path, config: dict, ref_path: Path, ref: dict) -> None:
    differ = sorted(k for k in set(config) | set(ref) if config.get(k) != ref.get(k) and k != "pretrained_path")
    if differ:
        k = differ[0]
        raise AODInputError(f"{path / CONFIG}: field {k!r} is {config.get(k)!r}, {ref.get(k)!r} in {ref_path / CONFIG}: "
                            "average checkpoints of one training only")  # fmt: skip


def _same_processors(path: Path, ref_path: Path) -> None:
    """The processors hold the dataset's statistics: checkpoints of one training share them byte for byte."""
    ours = sorted(f.name for f in path.glob("policy_*processor*"))
    theirs = sorted(f.name for f in ref_path.glob("policy_*processor*"))
    if ours != theirs:
        raise AODInputError(f"{path}: processor files {ours} differ from {ref_path}'s {theirs}: average checkpoints of one training only")
    for name in ours:
        if (path / name).read_bytes() != (ref_path / name).read_bytes():
            raise AODInputError(f"{path / name}: differs from {ref_path / name} (other normalisation statistics): average checkpoints of one "
                                "training only")  # fmt: skip
