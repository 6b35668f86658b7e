"""Reproduction profiles (`configs/reproduce/<name>.json`): which split, how much data, how long each
training runs (in steps or frames) and how many tasks each evaluation has. A profile is checked whole,
field by field, before any work starts."""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Protocol

from aod_lerobot.errors import AODInputError
from aod_lerobot.ranges import COUNT, NON_NEGATIVE_INT, UNIT, check_values, optional, ranged, required

PROFILES_DIR = Path(__file__).resolve().parents[2] / "configs" / "reproduce"
DEFAULT_N = 3  # the sub-CMG radius the main rows (Ours, GAIL-AOD) use, as in the paper
# Tasks per scan of the long-term harness that measure ADT (one decision's time) for a row evaluated batched.
ADT_TASKS = 5


class PlanSettings(Protocol):
    """What the pipeline's steps read of a profile or a study (`reproduce.study`)."""

    split: str
    resolution: tuple[int, int]
    dataset_episodes: int | None
    tasks_per_scene: int | str
    val_tasks_per_scene: int
    adt_tasks_per_scene: int


@dataclass(frozen=True)
class Profile:
    profile: str
    description: str
    split: str  # a split of configs/splits (or a path)
    resolution: tuple[int, int] = required(COUNT, each=True)  # what the policies see
    dataset_episodes: int | None = required(optional(COUNT))  # expert episodes per dataset, stratified by scan; None: every trajectory of the train scans
    strategies: tuple[str, ...]  # expert strategies of Table V; "optimal" trains the main rows
    bc_steps: int = required(COUNT)  # lerobot-train steps of BC and BC-G
    batch_size: int = required(COUNT)
    gail_warm_steps: int = required(COUNT)  # behaviour-cloning steps of each GAIL-AOD warm start (in-memory windows)
    gail_frames: int = required(COUNT)  # env frames of the main GAIL-AOD adversarial phases
    variant_frames: int = required(COUNT)  # env frames of the Table V / VI and Fig. 10 variants' adversarial phases
    gail_lstm: int = required(COUNT)
    dagger_iterations: int = required(COUNT)  # DAgger iterations (4,096 frames each) of BC + DAgger and GAIL-AOD's DAgger warm start
    dagger_updates: int = required(COUNT)  # cross-entropy steps on the aggregate per DAgger iteration
    classifier_steps: int = required(COUNT)  # the -C rewards' and the deep-RL encoders' instance classifier
    drl_frames: int = required(COUNT)  # env frames of every deep-RL baseline
    val_tasks_per_scene: int = required(COUNT)
    tasks_per_scene: int | str = required(COUNT)  # or "all"
    all_tasks_rows: tuple[str, ...]  # rows also evaluated on every task of the test scans
    n_steps: tuple[int, ...] = required(NON_NEGATIVE_INT, each=True)  # Fig. 10: one GAIL-AOD training per sub-CMG radius
    u_th: tuple[float, ...] = required(UNIT, each=True)  # Table VII
    seeds: int = required(COUNT)
    variant_seeds: int = required(COUNT)  # seeds that also train the variants of Tables V, VI, VII and Fig. 10
    # ADT's sample for a row evaluated batched; a plan whose evaluations are a few tasks (tiny) takes fewer.
    adt_tasks_per_scene: int = ranged(ADT_TASKS, COUNT)
    source: str = ""

    def settings(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self) if f.name not in ("description", "source")}


def adt_settings(p: PlanSettings, memory: bool) -> dict:
    """An evaluation step's settings for its ADT sample: none for a row with memory (it runs whole in the
    harness and takes no sample), none at the default, so that the records kept before the sample was a
    setting stay current."""
    n = p.adt_tasks_per_scene
    return {} if memory or n == ADT_TASKS else {"adt_tasks": n}


def plan_file(name_or_path: str | Path) -> Path:
    """`configs/reproduce/NAME.json` for a bare name, else the path as given."""
    path = Path(name_or_path)
    return PROFILES_DIR / f"{name_or_path}.json" if not path.suffix else path


def is_study(path: Path) -> bool:
    """Whether a plan file is a study (`reproduce.study`: it lists rows) rather than a profile."""
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return isinstance(data, dict) and "rows" in data


def load_profile(name_or_path: str | Path) -> Profile:
    """A profile by name (`tiny`, `quick`, `full`) or by path; any unknown, missing or mistyped field is
    an error naming the file and the field."""
    path = plan_file(name_or_path)
    if not path.is_file():
        files = sorted(PROFILES_DIR.glob("*.json"))
        studies = [f.stem for f in files if is_study(f)]
        known = ", ".join(f.stem for f in files if f.stem not in studies)
        raise AODInputError(f"reproduction profile {str(name_or_path)!r}: no file {path} (profiles: {known}; studies: {', '.join(studies)})")
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise AODInputError(f"{path}: not valid JSON ({exc})") from exc
    if not isinstance(data, dict):
        raise AODInputError(f"{path}: a profile is a JSON object")
    names = {f.name for f in fields(Profile)} - {"source"}
    unknown = sorted(set(data) - names)
    missing = sorted(names - set(data) - {"adt_tasks_per_scene"})  # a field with a default
    if unknown or missing:
        raise AODInputError(f"{path}: " + "; ".join(x for x in (unknown and f"unknown field(s) {unknown}", missing and f"missing field(s) {missing}") if x))
    _check(path, data)
    return Profile(**{**data, "resolution": tuple(data["resolution"]), "strategies": tuple(data["strategies"]), "n_steps": tuple(data["n_steps"]),
                      "u_th": tuple(float(u) for u in data["u_th"]), "all_tasks_rows": tuple(data["all_tasks_rows"]), "source": str(path)})  # fmt: skip


def _check(path: Path, data: dict) -> None:
    def bad(field: str, what: str) -> AODInputError:
        return AODInputError(f"{path}: field {field!r} {what}, got {data[field]!r}")

    for key in ("profile", "description", "split"):
        if not isinstance(data[key], str) or not data[key]:
            raise bad(key, "must be a non-empty string")
    if not (isinstance(data["resolution"], list) and len(data["resolution"]) == 2):
        raise bad("resolution", "must be [width, height]")
    # Every number by the ranges of Profile's fields (aod_lerobot.ranges, as the CLI and the draccus configs).
    check_values(Profile, {k: v for k, v in data.items() if v != "all" or k != "tasks_per_scene"}, lambda name: f"field {name!r}", f"{path}: ")
    from aod_lerobot.expert.strategies import STRATEGIES

    strategies = data["strategies"]
    if not (isinstance(strategies, list) and strategies and all(s in STRATEGIES for s in strategies)):
        raise bad("strategies", f"must be a list of {', '.join(STRATEGIES)}")
    if "optimal" not in strategies:
        raise bad("strategies", "must include 'optimal' (the main rows train on it)")
    n_steps = data["n_steps"]
    if DEFAULT_N not in n_steps:
        raise bad("n_steps", f"must include {DEFAULT_N} (the default radius the main rows use)")
    u_th = data["u_th"]
    from aod_lerobot.reproduce.rows import ALL_ROWS, DEFAULT_U_TH

    if DEFAULT_U_TH not in u_th:
        raise bad("u_th", f"must include {DEFAULT_U_TH} (the threshold the main rows use)")
    rows = data["all_tasks_rows"]
    if not (isinstance(rows, list) and all(r in ALL_ROWS for r in rows)):
        raise bad("all_tasks_rows", f"must be a list of rows among {', '.join(ALL_ROWS)}")
    if data["variant_seeds"] > data["seeds"]:
        raise bad("variant_seeds", f"must be at most 'seeds' ({data['seeds']})")
    from aod_lerobot.avdb.synth.generate import load_split

    try:
        load_split(data["split"])
    except (FileNotFoundError, json.JSONDecodeError) as exc:
        raise bad("split", f"must name a split of configs/splits or a split file ({exc})") from exc
