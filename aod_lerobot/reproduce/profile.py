"""Reproduction profiles (`configs/reproduce/<name>.json`): which split, how much data, how long each
training runs and how many tasks each evaluation has."""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path

from aod_lerobot.errors import AODInputError

PROFILES_DIR = Path(__file__).resolve().parents[2] / "configs" / "reproduce"
DEFAULT_N = 3  # the sub-CMG radius the main rows (Ours, GAIL-AOD) use, as in the paper


@dataclass(frozen=True)
class Profile:
    profile: str
    description: str
    split: str  # a split of configs/splits (or a path)
    resolution: tuple[int, int]  # what the policies see
    dataset_episodes: int | None  # expert episodes per dataset; None: every trajectory of the train scans
    strategies: tuple[str, ...]  # expert strategies of Table V; "optimal" trains the main rows
    bc_steps: int
    batch_size: int
    gail_warm_steps: int
    gail_steps: int
    gail_lstm: int
    classifier_steps: int  # the -C rewards' instance classifier
    drl_steps: int  # iterations of 128 env frames, every deep-RL baseline the same
    val_tasks_per_scene: int
    tasks_per_scene: int | str
    n_steps: tuple[int, ...]  # Fig. 10: one GAIL-AOD training per sub-CMG radius
    u_th: tuple[float, ...]  # Table VII
    seeds: int
    source: str = ""

    def settings(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("description", "source")}


def load_profile(name_or_path: str | Path) -> Profile:
    """A profile by name (`tiny`, `quick`, `full`) or by path; any unknown, missing or mistyped field is
    an error naming the file and the field."""
    path = Path(name_or_path)
    if not path.suffix:
        path = PROFILES_DIR / f"{name_or_path}.json"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in PROFILES_DIR.glob("*.json")))
        raise AODInputError(f"reproduction profile {str(name_or_path)!r}: no file {path} (profiles: {known})")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise AODInputError(f"{path}: not valid JSON ({exc})") from exc
    names = {f.name for f in fields(Profile)} - {"source"}
    unknown = sorted(set(data) - names)
    missing = sorted(names - set(data))
    if unknown or missing:
        raise AODInputError(f"{path}: " + "; ".join(x for x in (unknown and f"unknown field(s) {unknown}", missing and f"missing field(s) {missing}") if x))
    for key in ("bc_steps", "batch_size", "gail_warm_steps", "gail_steps", "gail_lstm", "classifier_steps", "drl_steps", "val_tasks_per_scene", "seeds"):
        if not isinstance(data[key], int) or data[key] < 1:
            raise AODInputError(f"{path}: field {key!r} must be a positive integer, got {data[key]!r}")
    tasks = data["tasks_per_scene"]
    if not (tasks == "all" or (isinstance(tasks, int) and tasks >= 1)):
        raise AODInputError(f"{path}: field 'tasks_per_scene' must be a positive integer or 'all', got {tasks!r}")
    if "optimal" not in data["strategies"]:
        raise AODInputError(f"{path}: field 'strategies' must include 'optimal' (the main rows train on it)")
    if DEFAULT_N not in data["n_steps"]:
        raise AODInputError(f"{path}: field 'n_steps' must include {DEFAULT_N} (the default radius the main rows use)")
    return Profile(**{**data, "resolution": tuple(data["resolution"]), "strategies": tuple(data["strategies"]), "n_steps": tuple(data["n_steps"]),
                      "u_th": tuple(float(u) for u in data["u_th"]), "source": str(path)})  # fmt: skip
