"""Studies: the learner comparisons of BENCHMARKS.md as plans of the reproduction's engine.

A study (`configs/reproduce/<study>.json`, run by `aod reproduce --profile <study>`) is a list of rows on
one split's optimal expert data, each trained per seed and evaluated on every task of the test scans
(and a sample of the train scans', for the train-to-test gap). A row is one of
- `bc`: stock lerobot-train of `aod_bc` on the image dataset (`steps`, `batch_size`, its `flags`), on the
  paper's inputs unless its flags add others (`--policy.use_distance=true`: a study's rows keep their
  meaning whatever the library's defaults); `{classifier}` in its flags is the folder of the study's instance
  classifier (trained once, `classifier_steps`), e.g. for a BC on that classifier's frozen trunk;
- `gail`: GAIL-AOD started as the `bc` row `start` names (`--policy.init_from_bc`, on a dataset of that
  BC encoder's features; the generator reads that BC's inputs), then `frames` env frames of `aod train
  gail`; `--policy.*` flags build the generator, the others steer the adversarial phase;
- `dagger`: `steps` iterations of `aod train dagger` from the `bc` row `start` names;
- `drl`: a deep-RL baseline of Table III from scratch, `frames` env frames of `aod train dqn` or `aod train
  reinforce` (its flags name `--policy.type=aod_dqn` or `aod_reinforce`, and e.g. `--policy.variant=d3qn`,
  `--reward.discount=1`), on the study's instance classifier (trained once, `classifier_steps`: the frozen
  encoder and the "-C" rewards' confidence) exactly as the reproduction's rows;
- `average`: no training: the weights of the `bc` row `start` names, averaged over its checkpoints from step
  `from_step` to its last (`policies.averaging`: stochastic weight averaging of the checkpoints lerobot-train
  saved every 1,000 steps), a saved policy evaluated like the others;
- `eval`: no training: the row `start` names evaluated again, e.g. behind the CMG (`memory`, `mode`, `u_th`;
  `map_plans: false` keeps the lifelong memory's vetoes without its map plans, `task_loops: true` adds the in-task
  loop vetoes in either mode (`cmg.algorithm`); `carried: true` starts each KE
  scan from the memory the policy built over every task of its home's scan 1, and evaluates KE alone);
  `view_veto: SHARE` vetoes the policy's moves the camera model says leave at most that share of the
  target's box in view (`LeRobotAgent.view_veto`), with or without the memory; `view_occlusion: true` counts
  what the depth image shows standing in the way too.
With `measure_states`, each bc and average row's policy is also measured decision by decision against the
exact expert (`steps.policy_measures`), and the report adds those tables and where the test failures lost the
target (issue 26's analysis).
Rows behind memory get a second table: Δ SR against the policy alone task sequence by task sequence, SR
over the first and last quarter of each sequence, the memory's share of decisions, the worst scan and the
outcomes a veto changed (issue 27's figures).
Every step, its record and the kept folder work as the reproduction's (`reproduce.plan`): rows and seeds
are added to a kept study by running it again, and a row whose settings changed reruns alone.
"""

from __future__ import annotations

import json
import statistics
import textwrap
from dataclasses import dataclass, field, fields
from functools import partial
from pathlib import Path

from aod_lerobot.atomic import write_text
from aod_lerobot.cmg.memory import CMG_MODES
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.gail_aod.configuration_gail_aod import start_as_bc_flags
from aod_lerobot.ranges import COUNT, UNIT, optional, ranged, required
from aod_lerobot.reproduce.pipeline import plan_data
from aod_lerobot.reproduce.plan import Plan
from aod_lerobot.reproduce.profile import ADT_TASKS, DEFAULT_N, adt_settings
from aod_lerobot.reproduce.rows import DEFAULT_U_TH, PAPER_INPUTS
from aod_lerobot.reproduce.steps import (
    CHECKPOINT,
    MEASURE_PARTS,
    RESUME_EVERY,
    WEIGHTS,
    aod_train,
    average_weights,
    drl_flags,
    drl_key,
    evaluate,
    feature_dataset,
    image_dataset,
    image_dataset_root,
    lerobot_train,
    policy_measures,
    slug,
    train_classifier,
)

TRAINERS = ("bc", "gail", "dagger", "average", "drl", "eval")
# A drl row's `aod train` command, by its --policy.type.
DRL_ALGOS = {"aod_dqn": "dqn", "aod_reinforce": "reinforce"}
# A bc row with this flag trains on the image dataset exported with the exact expert's optimal actions.
SET_LOSS = "--policy.optimal_set_loss=true"
# A bc row with this flag (any weight) trains on the image dataset exported with each move's outcome.
OUTCOME_LOSS = "--policy.move_outcome_loss="
# In a row's flags, the folder of the study's instance classifier (`aod train classifier` on the train scans,
# `classifier_steps` steps): e.g. `--policy.encoder=classifier --policy.pretrained_backbone_weights={classifier}
# --policy.freeze_backbone=true`, a BC on the classifier's frozen trunk. The row then waits for that step.
CLASSIFIER = "{classifier}"
PARTS = ("train", "ke", "ue")


@dataclass(frozen=True)
class StudyRow:
    row: str
    train: str  # one of TRAINERS
    start: str | None = None  # the row a gail / dagger / eval row starts from
    steps: int | None = None  # bc: lerobot-train steps; dagger: iterations
    frames: int | None = None  # gail: env frames of the adversarial phase; drl: env frames of the whole training
    from_step: int | None = None  # average: the first checkpoint averaged (a multiple of the checkpoints' spacing)
    batch_size: int = 64
    flags: tuple[str, ...] = ()
    memory: bool = False
    mode: str = "paper"
    u_th: float = DEFAULT_U_TH
    map_plans: bool = True  # lifelong memory: plan on the robot's own map (False: its vetoes alone)
    task_loops: bool = False  # behind the memory: also veto a move the task already made from this node and view
    carried: bool = False  # KE scans start from the memory of their home's scan 1
    view_veto: float | None = None  # eval: the camera model's veto of moves that lose the target (`avdb.camera`)
    view_occlusion: bool = False  # with view_veto: the depth image's occluders count (`avdb.camera.occluded_share`)
    # eval: fields of the saved policy's config set for this evaluation (e.g. {"move_outcome_veto": 0.5})
    policy_config: dict = field(default_factory=dict)
    # The line of a scaling figure (`aod reproduce --scaling`) this row is a point of; rows of several studies
    # that share it are one recipe at several numbers of homes, whatever each study calls it. Default: its name.
    series: str | None = None

    @property
    def parts(self) -> tuple[str, ...]:
        return ("ke",) if self.carried else PARTS

    @property
    def move_outcomes(self) -> bool:
        """Whether its flags train the move-outcome head (its data then carry `observation.move_outcomes`)."""
        return any(f.startswith(OUTCOME_LOSS) and float(f.removeprefix(OUTCOME_LOSS)) > 0 for f in self.flags)

    @property
    def names_classifier(self) -> bool:
        """Whether it reads the study's instance classifier: its flags name it (`{classifier}`), or a drl row."""
        return self.train == "drl" or any(CLASSIFIER in f for f in self.flags)

    @property
    def drl_algo(self) -> str | None:
        """A drl row's `aod train` command, from the last --policy.type of its flags."""
        types = [f.split("=", 1)[1] for f in self.flags if f.startswith("--policy.type=")]
        return DRL_ALGOS.get(types[-1]) if types else None


@dataclass(frozen=True)
class Study:
    """The same settings a `Profile` gives the pipeline's step functions (split, resolution, sample, tasks),
    plus the rows."""

    profile: str  # the study's name: `aod reproduce --profile NAME`
    description: str
    split: str
    resolution: tuple[int, int] = required(COUNT, each=True)
    dataset_episodes: int | None = required(optional(COUNT))
    seeds: int = required(COUNT)
    tasks_per_scene: int | str = required(COUNT)  # per test scan, or "all"
    train_tasks_per_scene: int = required(COUNT)  # per train scan: the train-to-test gap
    val_tasks_per_scene: int = required(COUNT)  # aod train's validation along training
    gail_lstm: int = required(COUNT)
    reference: str = ""  # the row every other is compared with (Δ)
    train_homes: int | None = ranged(None, optional(COUNT))  # train on the split's first N train scans (a scaling point)
    classifier_steps: int | None = ranged(None, optional(COUNT))  # the instance classifier that `{classifier}` in a row's flags names
    adt_tasks_per_scene: int = ranged(ADT_TASKS, COUNT)  # ADT's harness sample for a row evaluated batched
    # States per scan at which each bc and average row's decisions are measured against the exact expert
    # (`steps.policy_measures`); None: not measured.
    measure_states: int | None = ranged(None, optional(COUNT))
    rows: tuple[StudyRow, ...] = ()
    source: str = ""

    def row(self, name: str) -> StudyRow:
        return next(r for r in self.rows if r.row == name)


def load_study(path: Path) -> Study:
    """A study file, checked whole: any unknown, missing or mistyped field is an error naming the file,
    the row and the field."""
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise AODInputError(f"{path}: not valid JSON ({exc})") from exc
    names = {f.name for f in fields(Study)} - {"source"}
    optional_fields = {"reference", "train_homes", "classifier_steps", "adt_tasks_per_scene", "measure_states"}
    unknown, missing = sorted(set(data) - names), sorted(names - set(data) - optional_fields)
    if unknown or missing:
        raise AODInputError(f"{path}: " + "; ".join(x for x in (unknown and f"unknown field(s) {unknown}", missing and f"missing field(s) {missing}") if x))
    from aod_lerobot.avdb.synth.generate import load_split
    from aod_lerobot.ranges import check_values

    try:
        split = load_split(data["split"])
    except (FileNotFoundError, json.JSONDecodeError) as exc:
        raise AODInputError(f"{path}: field 'split' must name a split of configs/splits or a split file, got {data['split']!r}") from exc
    homes = data.get("train_homes")
    if isinstance(homes, int) and not isinstance(homes, bool) and homes > len(split["train"]):
        raise AODInputError(f"{path}: field 'train_homes' must be at most the {len(split['train'])} train scans of split {data['split']!r}, got {homes}")
    check_values(Study, {k: v for k, v in data.items() if not (k == "tasks_per_scene" and v == "all")}, lambda n: f"field {n!r}", f"{path}: ")
    if not isinstance(data["rows"], list) or not data["rows"]:
        raise AODInputError(f"{path}: field 'rows' must be a non-empty list of rows")
    rows: list[StudyRow] = []
    row_fields = {f.name for f in fields(StudyRow)}
    for i, raw in enumerate(data["rows"]):
        where = f"{path}: rows[{i}]"
        if not isinstance(raw, dict) or not isinstance(raw.get("row"), str) or not raw["row"]:
            raise AODInputError(f"{where}: a row is an object with a non-empty 'row' name")
        where = f"{path}: row {raw['row']!r}"
        if bad := sorted(set(raw) - row_fields):
            raise AODInputError(f"{where}: unknown field(s) {bad}")
        row = StudyRow(**{**raw, "flags": tuple(raw.get("flags", ()))})
        _check_row(where, row, {r.row: r for r in rows})
        rows.append(row)
    if data.get("classifier_steps") is None and (named := [r for r in rows if r.names_classifier]):
        why = "is a drl row (its encoder and reward read the instance classifier)" if named[0].train == "drl" else f"names {CLASSIFIER} in its flags"
        raise AODInputError(f"{path}: row {named[0].row!r} {why}: the study needs field 'classifier_steps'")
    if data.get("reference") and data["reference"] not in {r.row for r in rows}:
        raise AODInputError(f"{path}: field 'reference' must name a row, got {data['reference']!r}")
    return Study(**{**data, "resolution": tuple(data["resolution"]), "rows": tuple(rows), "source": str(path)})


def _check_row(where: str, row: StudyRow, before: dict[str, StudyRow]) -> None:
    if slug(row.row) in {slug(r) for r in before}:  # step and file names are the slug
        raise AODInputError(f"{where}: planned twice (or the same as another row but for punctuation)")
    if row.train not in TRAINERS:
        raise AODInputError(f"{where}: field 'train' must be one of {', '.join(TRAINERS)}, got {row.train!r}")
    if row.train == "drl":
        if row.start is not None:
            raise AODInputError(f"{where}: field 'start' is not for a drl row: it learns from scratch")
        if row.drl_algo is None:
            raise AODInputError(f"{where}: field 'flags' of a drl row must name --policy.type={' or '.join(DRL_ALGOS)}, got {list(row.flags)!r}")
    elif row.train != "bc":
        # DAgger from a GAIL-AOD would need its feature dataset's flags: the reproduction's `gail/dagger` row does that one.
        kinds = {"gail": ("bc", "average"), "dagger": ("bc", "average"), "average": ("bc",), "eval": ("bc", "gail", "dagger", "average", "drl")}[row.train]
        if row.start not in before or before[row.start].train not in kinds:
            raise AODInputError(f"{where}: field 'start' must name a {' or '.join(kinds)} row above it, got {row.start!r}")
    if row.train == "average":
        last = before[row.start].steps
        f = row.from_step
        if not (isinstance(f, int) and not isinstance(f, bool) and f >= 1 and f % RESUME_EVERY == 0 and f < last):
            raise AODInputError(f"{where}: field 'from_step' must be a multiple of {RESUME_EVERY} (the spacing of the saved checkpoints) below "
                                f"the {last} steps of row {row.start!r}, got {f!r}")  # fmt: skip
    elif row.from_step is not None:
        raise AODInputError(f"{where}: field 'from_step' is for an average row (train: average)")
    need = {"bc": "steps", "gail": "frames", "dagger": "steps", "drl": "frames"}.get(row.train)
    if need and not (isinstance(getattr(row, need), int) and getattr(row, need) >= 1):
        raise AODInputError(f"{where}: field {need!r} must be an integer >= 1, got {getattr(row, need)!r}")
    if not all(isinstance(f, str) and f.startswith("--") for f in row.flags):
        raise AODInputError(f"{where}: field 'flags' must be a list of --flag=value strings, got {list(row.flags)!r}")
    for f in row.flags:
        if f.startswith(OUTCOME_LOSS):
            try:
                float(f.removeprefix(OUTCOME_LOSS))
            except ValueError:
                raise AODInputError(f"{where}: field 'flags' has {f!r}: the weight must be a number") from None
    if row.move_outcomes and (row.train != "bc" or SET_LOSS in row.flags):
        raise AODInputError(f"{where}: {OUTCOME_LOSS}W in field 'flags' is for a bc row without {SET_LOSS} (one labelled dataset per row)")
    if any(CLASSIFIER in f for f in row.flags) and row.train != "bc":
        # Only a bc row's flags have {classifier} replaced (a drl row is given it whole): elsewhere the literal would reach the trainer as a path.
        raise AODInputError(f"{where}: {CLASSIFIER} in field 'flags' is for a bc row (train: bc), got train {row.train!r}")
    if row.mode not in CMG_MODES:
        raise AODInputError(f"{where}: field 'mode' must be one of {', '.join(CMG_MODES)}, got {row.mode!r}")
    if not UNIT.contains(row.u_th):
        raise AODInputError(f"{where}: field 'u_th' must be {UNIT.describe()}, got {row.u_th!r}")
    for name, default in (("memory", False), ("map_plans", True), ("carried", False), ("task_loops", False)):
        if not isinstance(getattr(row, name), bool):
            raise AODInputError(f"{where}: field {name!r} must be true or false, got {getattr(row, name)!r}")
        if getattr(row, name) != default and not (row.train == "eval" and (name == "memory" or row.memory)):
            raise AODInputError(f"{where}: field {name!r} is for an eval row behind the memory (train: eval, memory: true)")
    if not isinstance(row.policy_config, dict) or not all(isinstance(k, str) and isinstance(v, (bool, int, float, str)) for k, v in row.policy_config.items()):
        raise AODInputError(f"{where}: field 'policy_config' must map config field names to numbers, booleans or strings, got {row.policy_config!r}")
    if row.view_veto is not None and (
        row.train != "eval" or isinstance(row.view_veto, bool) or not isinstance(row.view_veto, (int, float)) or not UNIT.contains(row.view_veto)
    ):
        raise AODInputError(f"{where}: field 'view_veto' is an eval row's (train: eval) share of the box, {UNIT.describe()}, got {row.view_veto!r}")
    if not isinstance(row.view_occlusion, bool) or (row.view_occlusion and row.view_veto is None):
        raise AODInputError(f"{where}: field 'view_occlusion' is true or false, and true only beside 'view_veto', got {row.view_occlusion!r}")
    if row.policy_config and row.train != "eval":
        raise AODInputError(f"{where}: field 'policy_config' is for an eval row (train: eval): it changes a saved policy at evaluation")
    if row.series is not None and not (isinstance(row.series, str) and row.series.strip()):
        raise AODInputError(f"{where}: field 'series' must be a non-empty name (the scaling figure's line), got {row.series!r}")
    if not row.map_plans and row.mode != "lifelong":
        raise AODInputError(f"{where}: field 'map_plans' is the lifelong memory's (mode: lifelong)")


def build_study_plan(out: Path, s: Study, seeds: list[int], *, keep: Path | None = None, stamp: dict | None = None) -> Plan:
    """Scans, the optimal expert data and its image dataset once; per seed each row's training and its
    evaluation on the train scans (a sample) and on every task of the test scans."""
    plan = Plan(out, keep, stamp or {})
    plan_data(plan, out, s, ("optimal",))
    images, image_sets = image_dataset_root(out), image_dataset_root(out, optimal=True)
    image_outcomes = image_dataset_root(out, move_outcomes=True)
    if any(SET_LOSS in row.flags for row in s.rows):
        plan.add("dataset/images_optimal_sets", {"resolution": s.resolution}, ["expert/optimal"], partial(image_dataset, out, s, True),
                 [image_sets / "meta" / "info.json"])  # fmt: skip
    if any(row.move_outcomes for row in s.rows):
        plan.add("dataset/images_move_outcomes", {"resolution": s.resolution}, ["expert/optimal"], partial(image_dataset, out, s, False, True),
                 [image_outcomes / "meta" / "info.json"])  # fmt: skip
    cache = f"--feature_cache_dir={out / 'feature_cache'}"
    if any(row.names_classifier for row in s.rows):
        plan.add(
            "classifier",
            {"steps": s.classifier_steps},
            ["scenes"],
            partial(train_classifier, out, s),
            [out / "classifier" / "metrics.json"],
            reproducible=False,
        )
    for seed in seeds:
        d = out / f"seed{seed}"
        for row in s.rows:
            name, run = f"seed{seed}/{slug(row.row)}", d / slug(row.row)
            settings = {"train": row.train, "start": row.start, "steps": row.steps, "frames": row.frames, "flags": list(row.flags), "seed": seed}
            if row.train == "bc":
                data, step = (
                    (image_sets, "dataset/images_optimal_sets") if SET_LOSS in row.flags
                    else (image_outcomes, "dataset/images_move_outcomes") if row.move_outcomes
                    else (images, "dataset/images")
                )  # fmt: skip
                flags = ["--policy.use_cmg_feature=false", *PAPER_INPUTS, *(f.replace(CLASSIFIER, str(out / "classifier")) for f in row.flags)]
                train = partial(lerobot_train, "aod_bc", data, run, row.steps, row.batch_size, seed, flags)
                deps = [step, "classifier"] if row.names_classifier else [step]
                plan.add(name, {**settings, "batch": row.batch_size}, deps, train, [run / WEIGHTS], reproducible=False)
            elif row.train == "average":
                dest = _checkpoint(s, d, row.row)
                plan.add(name, {**settings, "from_step": row.from_step, "every": RESUME_EVERY}, [f"seed{seed}/{slug(row.start)}"],
                         partial(average_weights, d / slug(row.start), row.from_step, dest), [dest / "model.safetensors"])  # fmt: skip
            elif row.train == "gail":
                bc = _checkpoint(s, d, row.start)
                feats, root = f"seed{seed}/features/{slug(row.start)}", d / "lerobot" / f"features_{slug(row.start)}"
                if feats not in plan.steps:
                    plan.add(feats, {"n_step": DEFAULT_N, "resolution": s.resolution}, [f"seed{seed}/{slug(row.start)}"],
                             partial(feature_dataset, out, s, "optimal", DEFAULT_N, bc, root), [root / "meta" / "info.json"])  # fmt: skip
                data = ["--dataset.repo_id=local/features", f"--dataset.root={root}", cache]
                policy = [f for f in row.flags if f.startswith("--policy.")]
                start = ["--policy.type=gail_aod", f"--policy.pretrained_backbone_weights={bc}", f"--policy.lstm_hidden_size={s.gail_lstm}",
                         "--policy.push_to_hub=false", *start_as_bc_flags(bc), *policy, *data]  # fmt: skip
                plan.add(f"{name}/start", {"policy": policy, "lstm": s.gail_lstm, "seed": seed, "val_tasks": s.val_tasks_per_scene}, [feats],
                         partial(aod_train, out, s, "gail", start, run / "start", 0, seed), [run / "start" / WEIGHTS])  # fmt: skip
                phase = [f"--policy.path={run / 'start' / CHECKPOINT}", *data, *(f for f in row.flags if not f.startswith("--policy."))]
                plan.add(name, {**settings, "val_tasks": s.val_tasks_per_scene}, [f"{name}/start"],
                         partial(aod_train, out, s, "gail", phase, run / "phase", None, seed, frames=row.frames), [run / "phase" / WEIGHTS],
                         reproducible=False)  # fmt: skip
            elif row.train == "drl":
                flags = [*row.flags, *drl_flags(out / "classifier", cache)]
                plan.add(name, {**settings, "val_tasks": s.val_tasks_per_scene, **drl_key(row.drl_algo)}, ["scenes", "classifier"],
                         partial(aod_train, out, s, row.drl_algo, flags, run, None, seed, frames=row.frames), [run / WEIGHTS],
                         reproducible=False)  # fmt: skip
            elif row.train == "dagger":
                flags = [f"--policy.path={_checkpoint(s, d, row.start)}", cache, *row.flags]
                plan.add(name, {**settings, "val_tasks": s.val_tasks_per_scene}, [f"seed{seed}/{slug(row.start)}"],
                         partial(aod_train, out, s, "dagger", flags, run, row.steps, seed), [run / WEIGHTS], reproducible=False)  # fmt: skip
            spec = _checkpoint(s, d, row.start if row.train == "eval" else row.row)
            trained = f"seed{seed}/{slug(row.start if row.train == 'eval' else row.row)}"
            how = {"memory": row.memory, "u_th": row.u_th, "carried": row.carried, "mode": row.mode, "map_plans": row.map_plans}
            if row.policy_config:  # only where set: the other rows' keys stay as they were
                how["policy_config"] = dict(row.policy_config)
            if row.task_loops:
                how["task_loops"] = True
            if row.view_veto is not None:
                how["view_veto"] = float(row.view_veto)
            if row.view_occlusion:
                how["view_occlusion"] = True
            if s.measure_states and measured(row):
                plan.add(f"seed{seed}/measures/{slug(row.row)}", {"states": s.measure_states, "seed": seed}, [trained],
                         partial(policy_measures, out, s, str(spec), seed, s.measure_states))  # fmt: skip
            for part in row.parts:
                tasks = s.train_tasks_per_scene if part == "train" else s.tasks_per_scene
                plan.add(f"seed{seed}/eval/{slug(row.row)}/{part}", {"tasks": tasks, **how, "seed": seed, **adt_settings(s, row.memory)},
                         [trained], partial(evaluate, out, s, str(spec), part, how, seed, d / "eval" / slug(row.row) / part, tasks))  # fmt: skip
    return plan


def measured(row: StudyRow) -> bool:
    """Whether the policy measures are taken on `row`: an `aod_bc` of its own (bc, average) that decides from
    one frame (a policy with `history` needs the task's past, which a state sampled alone does not have)."""
    return row.train in ("bc", "average") and not any(f.startswith("--policy.history=") and f != "--policy.history=0" for f in row.flags)


def _checkpoint(s: Study, d: Path, name: str) -> Path:
    """Where row `name`'s policy is saved (an eval row's: the row it evaluates)."""
    row = s.row(name)
    if row.train == "eval":
        return _checkpoint(s, d, row.start)
    if row.train == "average":
        return d / slug(name) / "pretrained_model"
    return d / slug(name) / ("phase" if row.train == "gail" else "") / CHECKPOINT


def study_table(s: Study, plan: Plan, seeds: list[int]) -> str:
    """One line per row: SR per part (mean ± std over the seeds that have it), the train-to-test gap, Δ of
    the KE/UE mean against the reference row per seed, and what bounds the training."""
    from aod_lerobot.reproduce.report import mean_std

    head = "| row | seeds | train-scan SR | KE SR | UE SR | gap (train − UE) | Δ mean of KE, UE vs the reference | train s | steps / frames |"
    lines = [head, "|---|---|---|---|---|---|---|---|---|"]
    for row in s.rows:
        have = [x for x in seeds if all(_sr(plan, row.row, p, x) is not None for p in row.parts)]
        if not have:
            lines.append(f"| {row.row} | 0 | - | - | - | - | - | - | - |")
            continue
        cells = [mean_std([_sr(plan, row.row, p, x) for x in have]) if p in row.parts else "-" for p in PARTS]
        gap = mean_std([_sr(plan, row.row, "train", x) - _sr(plan, row.row, "ue", x) for x in have]) if row.parts == PARTS else "-"
        ref = [x for x in have if s.reference and all(_sr(plan, s.reference, p, x) is not None for p in ("ke", "ue"))]
        delta = (mean_std([(_sr(plan, row.row, "ke", x) + _sr(plan, row.row, "ue", x) - _sr(plan, s.reference, "ke", x) - _sr(plan, s.reference, "ue", x)) / 2
                           for x in ref], sign=True)
                 if ref and row.row != s.reference and row.parts == PARTS else "-")  # fmt: skip
        trained = trained_row(s, row)
        secs = [plan.seconds.get(f"seed{x}/{slug(trained.row)}", float("nan")) for x in have]
        budget = row_budget(s, row)
        lines.append(f"| {row.row} | {len(have)} | {' | '.join(cells)} | {gap} | {delta} | {statistics.mean(secs):.0f} | {budget} |")
    return "\n".join(lines)


def sr_by_row_figure(s: Study, plan: Plan, seeds: list[int], path: Path) -> str:
    """Each row's SR per part: the mean over the seeds that have it (a marker, with ± std) and every seed's value (dots),
    on an axis zoomed to the values, so that a gap inside the spread reads as one; "" when no row has an evaluation."""
    from aod_lerobot.reproduce.report import save_plot

    rows = [(r.row, {p: got for p in r.parts if (got := [v for x in seeds if (v := _sr(plan, r.row, p, x)) is not None])}) for r in s.rows]
    rows = [(name, by_part) for name, by_part in rows if by_part]
    if not rows:
        return ""
    parts = [p for p in PARTS if any(p in by_part for _, by_part in rows)]
    values = [v for _, by_part in rows for vs in by_part.values() for v in vs]
    offset = 0.6 / len(parts)

    def draw(plt):  # noqa: ANN001, ANN202
        fig, ax = plt.subplots(figsize=(10, 1.0 + 0.42 * len(rows)))
        for j, part in enumerate(parts):
            ys = [i + (j - (len(parts) - 1) / 2) * offset for i, (_, by_part) in enumerate(rows) if part in by_part]
            seeds_sr = [by_part[part] for _, by_part in rows if part in by_part]
            std = [statistics.stdev(v) if len(v) > 1 else 0.0 for v in seeds_sr]
            line = ax.errorbar([statistics.mean(v) for v in seeds_sr], ys, xerr=std, fmt="o", ms=5, capsize=2,
                               label={"train": "train scans", "ke": "KE", "ue": "UE"}[part])  # fmt: skip
            for y, v in zip(ys, seeds_sr, strict=True):
                ax.plot(v, [y] * len(v), ".", ms=3, color=line[0].get_color(), alpha=0.5)
        # Wrapped, not cut: rows of one study often differ only at the end of their names.
        ax.set_yticks(range(len(rows)), [textwrap.fill(name, 48) for name, _ in rows], fontsize=7)
        ax.invert_yaxis()
        ax.set_xlim(max(0.0, min(values) - 0.03), min(1.0, max(values) + 0.03))
        ax.set_xlabel("SR: mean ± std over the seeds (markers), each seed (dots)")
        ax.grid(axis="x", alpha=0.3)
        ax.legend(fontsize=7, loc="best")
        return fig, ax

    return save_plot(path, draw)


def trained_row(s: Study, row: StudyRow) -> StudyRow:
    """The row whose training made `row`'s policy: its own, an eval row's start's, an average row's bc row."""
    if row.train in ("eval", "average"):
        return trained_row(s, s.row(row.start))
    return row


def row_budget(s: Study, row: StudyRow) -> str:
    """What bounds the training behind `row`: its steps or frames, and for an averaged policy which checkpoints."""
    trained = trained_row(s, row)
    budget = f"{trained.frames:,} frames" if trained.train in ("gail", "drl") else f"{trained.steps:,} steps"
    own = s.row(row.start) if row.train == "eval" else row
    return f"{budget}, averaged from {own.from_step:,}" if own.train == "average" else budget


def _eval(plan: Plan, row: str, part: str, seed: int) -> dict | None:
    return plan.results.get(f"seed{seed}/eval/{slug(row)}/{part}")


def _sr(plan: Plan, row: str, part: str, seed: int) -> float | None:
    r = _eval(plan, row, part, seed)
    return r["sr"] if r else None


def policy_alone(s: Study, row: StudyRow) -> str:
    """The row that is `row`'s policy without the memory: its `start`, or, where `row` also changes the saved
    policy (`policy_config`, e.g. the outcome veto), the eval row of the same policy and changes without memory."""
    if row.policy_config:
        for r in s.rows:
            if r.train == "eval" and not r.memory and r.start == row.start and r.policy_config == row.policy_config:
                return r.row
    return row.start


def memory_table(s: Study, plan: Plan, seeds: list[int]) -> str:
    """The rows behind the memory against the policy they wrap (`policy_alone`: same seed, same task
    sequences): Δ SR, SR over the first and the last quarter of each scan's sequence (pooled over the row's
    test scans), memory's share of decisions, the worst scan's Δ, and how many tasks in which a veto fired
    ended otherwise than the policy alone's (→ success / → failure). "" when no row is behind the memory."""
    from aod_lerobot.reproduce.report import mean_std

    rows = [r for r in s.rows if r.train == "eval" and r.memory]
    if not rows:
        return ""
    lines = ["| row | behind | seeds | KE SR | UE SR | Δ SR vs the policy alone (KE, UE) | SR first quarter | SR last quarter | memory share | "
             "worst scan Δ | veto changed (→ success / → failure) |", "|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for row in rows:
        alone_row = policy_alone(s, row)
        parts = [p for p in row.parts if p != "train"]
        have = [x for x in seeds if all(_eval(plan, row.row, p, x) and _eval(plan, alone_row, p, x) for p in parts)]
        if not have:
            lines.append(f"| {row.row} | {alone_row} | 0 |" + " - |" * 8)
            continue
        delta = {p: [_sr(plan, row.row, p, x) - _sr(plan, alone_row, p, x) for x in have] for p in parts}
        first, last, worst, up, down = [], [], [], 0, 0
        for x in have:
            f, la = [], []
            for p in parts:
                got, alone = _eval(plan, row.row, p, x).get("sequence"), _eval(plan, alone_row, p, x).get("sequence")
                for scan, seq in (got or {}).items():
                    n = len(seq["success"])
                    f += [int(c) for i, c in enumerate(seq["success"]) if i < n / 4]
                    la += [int(c) for i, c in enumerate(seq["success"]) if i >= 3 * n / 4]
                    if alone and scan in alone:
                        base = alone[scan]["success"]
                        worst.append((seq["success"].count("1") - base.count("1")) / n)
                        for g, b, v in zip(seq["success"], base, seq["veto"], strict=True):
                            up += v == "1" and g == "1" and b == "0"
                            down += v == "1" and g == "0" and b == "1"
            if f:
                first.append(statistics.mean(f))
                last.append(statistics.mean(la))
        share = [statistics.mean(_eval(plan, row.row, p, x)["memory_share"] for p in parts) for x in have]
        cells = [row.row, alone_row, str(len(have)), *(mean_std([_sr(plan, row.row, p, x) for x in have]) if p in parts else "-" for p in ("ke", "ue")),
                 ", ".join(mean_std(delta[p], sign=True) for p in parts), mean_std(first) if first else "-", mean_std(last) if last else "-",
                 mean_std(share), f"{min(worst):+.3f}" if worst else "-", f"{up} / {down}" if row.mode == "lifelong" else "-"]  # fmt: skip
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def gauges_table(s: Study, plan: Plan, seeds: list[int]) -> str:
    """The `aod train` rows' gauges at the end of training (`rl.logging.last_quarter_gauges`), mean ± std over the
    seeds whose records hold them; "" when none does (records older than the gauges, or no such row)."""
    from aod_lerobot.reproduce.report import mean_std
    from aod_lerobot.rl.logging import GAUGES, REPORTED_GAUGES

    heads = {k: label for k, label in GAUGES if k in REPORTED_GAUGES}
    # The rows whose records hold gauges (the `aod train` rows), as `curves_of` finds the rows with validation curves.
    got = {r.row: [g for x in seeds if (g := plan.results.get(f"seed{x}/{slug(r.row)}", {}).get("gauges"))] for r in s.rows}
    keys = [k for k in heads if any(k in g for gs in got.values() for g in gs)]
    if not keys:
        return ""
    lines = ["| row | seeds | " + " | ".join(heads[k] for k in keys) + " |", "|---|---|" + "---|" * len(keys)]
    for name, gs in got.items():
        if gs:
            cells = [mean_std(vals) if (vals := [g[k] for g in gs if k in g]) else "-" for k in keys]
            lines.append(f"| {name} | {len(gs)} | " + " | ".join(cells) + " |")
    return ("The training rows' gauges over the last quarter of their iterations (`rl.logging.last_quarter_gauges`; mean ± std over the "
            "seeds that have them):\n\n" + "\n".join(lines) + "\n")  # fmt: skip


def measures_tables(s: Study, plan: Plan, seeds: list[int]) -> str:
    """The policy measures' tables (per-decision accuracy against the exact expert, P(forward) by the box's
    offset) of the rows that have them, and where every row's test failures lost the target; "" when none."""
    from aod_lerobot.reproduce.report import mean_std

    out: list[str] = []
    got = {r.row: [m for x in seeds if (m := plan.results.get(f"seed{x}/measures/{slug(r.row)}"))] for r in s.rows if measured(r)}
    if any(got.values()):
        dec = MEASURE_PARTS["decisions"]
        lines = ["| row | seeds | " + " | ".join(f"{k}: {p}" for k in ("move", "done") for p in dec) + " |", "|---|---|" + "---|" * (2 * len(dec))]
        for name, ms in got.items():
            if ms:
                cells = [mean_std([m["decisions"][p][k]["accuracy"] for m in ms]) for k in ("move", "done") for p in dec]
                lines.append(f"| {name} | {len(ms)} | " + " | ".join(cells) + " |")
        out += [f"Per-decision accuracy against the exact expert (`eval.analysis.decision_accuracy`: {s.measure_states} task starts per scan, "
                "the policy's move among the optimal ones, and as many goal states, `done`):\n", "\n".join(lines), ""]  # fmt: skip
        bins = sorted({b for ms in got.values() for m in ms for part in m["box_sensitivity"].values() for b in part})
        lines = ["| row | homes | " + " | ".join(f"offset {b}" for b in bins) + " |", "|---|---|" + "---|" * len(bins)]
        for name, ms in got.items():
            for part in MEASURE_PARTS["box_sensitivity"] if ms else ():
                cells = []
                for b in bins:
                    cell = [m["box_sensitivity"][part][b] for m in ms if b in m["box_sensitivity"][part]]
                    n = sum(c["states"] for c in cell)
                    pooled = [sum(c[k] * c["states"] for c in cell) / n for k in ("policy", "expert")] if n else None
                    cells.append(f"{pooled[0]:.2f} / {pooled[1]:.2f}" if pooled else "-")
                lines.append(f"| {name} | {part} | " + " | ".join(cells) + " |")
        out += ["P(forward) by the box centre's offset from the image centre (`eval.analysis.action_probability_by_box`, the same states; seeds "
                "pooled): the policy's mean probability / the share of those states where the exact expert has forward among its optimal moves:\n",
                "\n".join(lines), ""]  # fmt: skip
    lines = ["| row | part | seeds | target_lost | lost by forward | the box in the outer fifth before the move |", "|---|---|---|---|---|---|"]
    for row in s.rows:
        for part in (p for p in row.parts if p != "train"):
            lost = _geometry(plan, row.row, part, seeds, "target_lost")
            n = sum(sum(x["by_action"].values()) for x in lost)
            if n:
                fwd, edge = sum(x["by_action"].get("forward", 0) for x in lost), sum(x["by_box_before"].get("edge", 0) for x in lost)
                lines.append(f"| {row.row} | {part.upper()} | {len(lost)} | {n} | {fwd} ({fwd / n:.0%}) | {edge} ({edge / n:.0%}) |")
    if len(lines) > 2:
        out += ["The test failures that lost the target (`eval.analysis.failure_geometry`; seeds pooled: those whose records have it):\n",
                "\n".join(lines), ""]  # fmt: skip
    return "\n".join(out)


def _geometry(plan: Plan, row: str, part: str, seeds: list[int], key: str | None) -> list:
    """`failure_geometry`'s `key` (None: the whole geometry) of each seed whose eval record of `row` on `part` holds it."""
    geos = [g for x in seeds if (g := (_eval(plan, row, part, x) or {}).get("geometry"))]
    return geos if key is None else [v for g in geos if (v := g.get(key))]


def _by_length(plan: Plan, row: str, part: str, seeds: list[int]) -> list[dict]:
    return _geometry(plan, row, part, seeds, "by_length")


# The goals issue 26 sets per part, which `reliability_table` turns into the per-decision reliability they need.
GOAL_SR = {"ke": 0.90, "ue": 0.85}


def reliability_table(s: Study, plan: Plan, seeds: list[int]) -> str:
    """Each row's per-decision reliability p per part (`eval.analysis.decision_reliability`: SR(L) = p^L fitted
    over every task's optimal length L, `done` counted), mean ± std over the seeds whose records hold the
    lengths; the SR that p predicts beside the measured one (how well the model holds); and the p that
    each part's goal SR needs on its own tasks' lengths. "" when no record holds the lengths."""
    from aod_lerobot.eval.analysis import decision_reliability, reliability_needed
    from aod_lerobot.reproduce.report import mean_std

    got = {(r.row, part): h for r in s.rows for part in r.parts if (h := _by_length(plan, r.row, part, seeds))}
    if not got:
        return ""
    parts = [p for p in PARTS if any(k[1] == p for k in got)]

    def predicted(h: dict) -> float:
        p, n = decision_reliability(h), sum(c[0] for c in h.values())
        return sum(c[0] * p ** int(k) for k, c in h.items()) / n

    def measured_sr(h: dict) -> float:
        return sum(c[1] for c in h.values()) / sum(c[0] for c in h.values())

    lines = ["| row | seeds | " + " | ".join(f"p {q.upper() if q != 'train' else 'train scans'}" for q in parts)
             + " | " + " | ".join(f"{q.upper()} SR: p's / measured" for q in parts if q != "train") + " |",
             "|---|---|" + "---|" * (len(parts) + sum(q != "train" for q in parts))]  # fmt: skip
    for r in s.rows:
        if not any((r.row, q) in got for q in parts):
            continue
        n = max(len(got.get((r.row, q), [])) for q in parts)
        cells = [mean_std([decision_reliability(h) for h in got.get((r.row, q), [])]) for q in parts]
        cells += [f"{mean_std([predicted(h) for h in hs])} / {mean_std([measured_sr(h) for h in hs])}" if (hs := got.get((r.row, q))) else "-"
                  for q in parts if q != "train"]  # fmt: skip
        lines.append(f"| {r.row} | {n} | " + " | ".join(cells) + " |")
    needs = []
    for q, goal in GOAL_SR.items():
        # The lengths are the task sequences' own (the same for every row of a seed); any row's will do.
        hs = next((h for (_, part), h in got.items() if part == q), None)
        if hs:
            needs.append(f"{q.upper()} SR {goal:.2f} needs p ≥ {mean_std([reliability_needed(h, goal) for h in hs])}")
    text = ("Per-decision reliability (`eval.analysis.decision_reliability`: the p of SR(L) = p^L, fitted over every task's optimal "
            "length L, `done` counted; seeds whose records hold the lengths). On these scans' lengths "
            + "; ".join(needs) + ":\n\n" + "\n".join(lines) + "\n")  # fmt: skip
    return text + hazard_table(s, plan, seeds)


def hazard_table(s: Study, plan: Plan, seeds: list[int]) -> str:
    """Fatal moves per 100 by the box centre's offset from the image's centre line before the move, and `done`s
    too far per 100, per row and part (seeds pooled; `failure_geometry`'s `move_hazard`, `done_hazard`): where
    the decisions that end tasks are, against every decision taken there. "" when no record holds them."""
    got = {}
    for r in s.rows:
        for q in r.parts:
            # Whole geometries: a policy that only ever stops has an empty move_hazard beside its done_hazard.
            geos = [g for g in _geometry(plan, r.row, q, seeds, None) if "done_hazard" in g]
            if geos:
                got[(r.row, q)] = geos
    if not got:
        return ""
    bins = sorted({b for geos in got.values() for g in geos for b in g["move_hazard"]})
    lines = ["| row | part | seeds | " + " | ".join(f"offset {b}" for b in bins) + " | done too far |", "|---|---|---|" + "---|" * (len(bins) + 1)]

    def rate(cells: list[list[int]]) -> str:
        n = sum(c[0] for c in cells)
        return f"{100 * sum(c[1] for c in cells) / n:.1f} ({n:,})" if n else "-"

    for (row, q), geos in got.items():
        cells = [rate([g["move_hazard"][b] for g in geos if b in g["move_hazard"]]) for b in bins] + [rate([g["done_hazard"] for g in geos])]
        lines.append(f"| {row} | {q.upper() if q != 'train' else 'train scans'} | {len(geos)} | " + " | ".join(cells) + " |")
    return ("\nWhere the fatal decisions are (`failure_geometry`'s hazards; seeds pooled): per 100 moves taken with the box centre at "
            "that offset from the image's centre line (0.5: the edge), the moves that lost the target or collided, and per 100 `done`s "
            "those too far; in brackets the decisions taken:\n\n" + "\n".join(lines) + "\n")  # fmt: skip


def sr_by_length_figure(s: Study, plan: Plan, seeds: list[int], path: Path) -> str:
    """SR against the task's optimal length per part (seeds pooled; lengths with at least 20 tasks), each row a
    line, its fitted p^L dashed: whether one per-decision reliability explains short and long tasks alike."""
    from aod_lerobot.eval.analysis import decision_reliability
    from aod_lerobot.reproduce.report import save_plot

    got = {(r.row, part): h for r in s.rows for part in r.parts if (h := _by_length(plan, r.row, part, seeds))}
    if not got:
        return ""
    parts = [p for p in PARTS if any(k[1] == p for k in got)]
    rows = [r.row for r in s.rows if any((r.row, q) in got for q in parts)]

    def draw(plt):  # noqa: ANN001, ANN202
        # The legend gets a panel of its own: inside the figure, so that the saved image keeps it.
        fig, axes = plt.subplots(1, len(parts) + 1, figsize=(4.0 * len(parts) + 3.2, 4.4), squeeze=False,
                                 gridspec_kw={"width_ratios": [4.0] * len(parts) + [3.2]})  # fmt: skip
        axes[0][-1].axis("off")
        colours = plt.get_cmap("tab20" if len(rows) > 10 else "tab10")
        for ax, q in zip(axes[0][:-1], parts, strict=True):
            for i, name in enumerate(rows):
                if not (hs := got.get((name, q))):
                    continue
                pooled: dict[int, list[int]] = {}
                for h in hs:
                    for k, (n, ok) in h.items():
                        c = pooled.setdefault(int(k), [0, 0])
                        c[0] += n
                        c[1] += ok
                xs = sorted(k for k, (n, _) in pooled.items() if n >= 20)
                colour = colours(i % colours.N)
                ax.plot(xs, [pooled[k][1] / pooled[k][0] for k in xs], "o-", ms=3, lw=1, color=colour, label=textwrap.fill(name, 44))
                p = statistics.mean(decision_reliability(h) for h in hs)
                ax.plot(xs, [p**k for k in xs], "--", lw=0.8, color=colour)
            ax.set_title({"train": "train scans", "ke": "KE", "ue": "UE"}[q])
            ax.set_ylim(0, 1.02)
            ax.xaxis.get_major_locator().set_params(integer=True)
            ax.set_xlabel("optimal length L (decisions, done counted)")
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel("SR (seeds pooled); dashed: p^L")
        handles, labels = max((ax.get_legend_handles_labels() for ax in axes[0][:-1]), key=lambda hl: len(hl[1]))
        axes[0][-1].legend(handles, labels, fontsize=6.5, loc="center left", frameon=False)
        return fig, axes

    return save_plot(path, draw)


def write_study_report(keep: Path, s: Study, plan: Plan, seeds: list[int], *, command: str, ran: Plan | None = None) -> Path:
    """`keep/REPORT.md`: the study's table, its provenance per seed and the validation curves of its `aod train` rows."""
    import time

    from aod_lerobot.reproduce.report import commit, diverged_note, left_note, machine, provenance, relative, save_plot

    ran = ran or plan
    figures = keep / "figures"
    figures.mkdir(parents=True, exist_ok=True)

    curves_of = {}
    for row in s.rows:
        keys = (f"seed{x}/{slug(row.row)}" for x in seeds)
        if curves := [plan.results[k]["val_sr"] for k in keys if plan.results.get(k, {}).get("val_sr")]:
            curves_of[row.row] = curves

    def draw(plt):  # noqa: ANN001, ANN202
        fig, ax = plt.subplots(figsize=(7, 4))
        for row, curves in curves_of.items():
            n = min(len(c) for c in curves)
            ax.plot([statistics.mean(c[i][1] for c in curves) / 1e3 for i in range(n)], [statistics.mean(c[i][3] for c in curves) for i in range(n)],
                    "-o", ms=2.5, label=row)  # fmt: skip
        ax.set_xlabel("env frames (thousands)")
        ax.set_ylabel("validation SR (train scans)")
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7)
        return fig, ax

    memo = memory_table(s, plan, seeds)
    text = [f"# Study `{s.profile}`\n", f"{s.description}\n", f"- command (the last that wrote this report): `{command}`",
            f"- report written: {time.strftime('%Y-%m-%d %H:%M')}; code: commit {commit()}; machine: {machine()}",
            f"- study file: `{relative(s.source, keep)}`; split `{s.split}`"
            f"{f' (its first {s.train_homes} train scans)' if s.train_homes else ''}; tasks per test scan: {s.tasks_per_scene}, per train scan: "
            f"{s.train_tasks_per_scene} (task seed = training seed: every row of a seed on the same sequences)",
            f"- seeds: {len(seeds)} ({', '.join(map(str, seeds))})", *provenance(plan, seeds),
            f"- steps: {len(plan.steps)}; this run ran {len(ran.ran)} of its {len(ran.steps)}{diverged_note(ran)}{left_note(ran)}\n",
            study_table(s, plan, seeds), "",
            *([by_row] if (by_row := sr_by_row_figure(s, plan, seeds, figures / "sr_by_row.png")) else []),
            *(["Behind the memory (against the policy each row wraps, on the same task sequences):\n", memo, ""] if memo else []),
            *([gauge_lines] if (gauge_lines := gauges_table(s, plan, seeds)) else []),
            *([measures] if (measures := measures_tables(s, plan, seeds)) else []),
            *([reliability, sr_by_length_figure(s, plan, seeds, figures / "sr_by_length.png")]
              if (reliability := reliability_table(s, plan, seeds)) else []),
            # A study of lerobot-train rows alone has no validation curve to draw.
            *(["Validation SR along training (the `aod train` rows; mean over seeds):\n", save_plot(figures / "validation_sr.png", draw)]
              if curves_of else [])]  # fmt: skip
    return write_text(keep / "REPORT.md", "\n".join(text) + "\n")
