"""Test SR against the number of train homes: the scaling figure over kept studies (issue 26).

Each study of a scaling series (`configs/reproduce/many_homes_{4,16,64}.json`) trains on the first
`train_homes` homes of one split and evaluates on that split's test scans, which do not depend on
`train_homes`: every point is measured on the same task sequences, so the points compare. Nothing is
trained here; the figure reads the studies' kept records (`docs/reproduction/<study>/steps/`), and draws
every seed each study has, whatever machine made it.
"""

from __future__ import annotations

import json
import statistics
import time
from pathlib import Path

from aod_lerobot.atomic import write_text
from aod_lerobot.errors import AODInputError
from aod_lerobot.reproduce.run import kept_seeds, load_plan_file
from aod_lerobot.reproduce.steps import slug
from aod_lerobot.reproduce.study import PARTS, Study, build_study_plan, row_budget

PART_NAMES = {"train": "train scans", "ke": "KE", "ue": "UE"}
# Issue 26's goal for BC in homes it never trained on, drawn beside the points.
GOAL = {"ke": 0.90, "ue": 0.85}


def load_series(names: list[str | Path]) -> list[Study]:
    """The studies of one scaling series, fewest train homes first; refused unless each names `train_homes`
    and all share one split and resolution (their test scans and inputs then match). Two studies may train on
    the same number of homes (e.g. a GAIL-AOD study whose BC is one line's point) where no line (a row's
    `series`, else its name) would get two points there."""
    studies = []
    for name in names:
        s = load_plan_file(name)
        if not isinstance(s, Study) or s.train_homes is None:
            raise AODInputError(f"{getattr(s, 'source', name)}: field 'train_homes' is needed for a scaling series (a study on a split's first N homes)")
        studies.append(s)
    first = studies[0]
    for s in studies[1:]:
        for field in ("split", "resolution"):
            if getattr(s, field) != getattr(first, field):
                raise AODInputError(f"{s.source}: field '{field}' is {getattr(s, field)!r}, {first.source} has {getattr(first, field)!r}: "
                                    "a scaling series shares its test scans and inputs")  # fmt: skip
    drawn: dict[tuple[str, int], str] = {}  # (line, homes) -> the study file drawing it
    for s in studies:
        for row in s.rows:
            point = (row.series or row.row, s.train_homes)
            if point in drawn:
                raise AODInputError(f"{s.source}: row {row.row!r} draws line {point[0]!r} at {point[1]} train homes, as {drawn[point]} "
                                    "does: a line has one point per number of homes (set the row's 'series')")  # fmt: skip
            drawn[point] = s.source
    return sorted(studies, key=lambda s: s.train_homes)


def scaling_points(studies: list[Study], kept_root: Path) -> list[dict]:
    """One point per (study, row): SR per part for each seed kept with every part evaluated, their mean
    and standard deviation, and what bounds the training (steps or frames, episodes)."""
    points = []
    for s in studies:
        keep = kept_root / s.profile
        seeds = kept_seeds(keep)
        plan = build_study_plan(keep / "work", s, seeds, keep=keep)  # only read: no step runs, nothing is written there
        plan.load()  # a record of other settings than the study file's is left out, as in the study's own report
        for row in s.rows:
            per_seed = {}
            for seed in seeds:
                srs = {p: plan.results.get(f"seed{seed}/eval/{slug(row.row)}/{p}") for p in PARTS}
                if all(srs.values()):
                    per_seed[seed] = {p: r["sr"] for p, r in srs.items()}
            if not per_seed:
                continue
            mean = {p: statistics.mean(v[p] for v in per_seed.values()) for p in PARTS}
            std = {p: statistics.stdev(v[p] for v in per_seed.values()) if len(per_seed) > 1 else None for p in PARTS}
            points.append({"study": s.profile, "train_homes": s.train_homes, "row": row.row, "series": row.series or row.row,
                           "budget": row_budget(s, row), "episodes": s.dataset_episodes,
                           "seeds": {str(k): v for k, v in per_seed.items()}, "mean": mean, "std": std,
                           "gap": statistics.mean(v["train"] - v["ue"] for v in per_seed.values())})  # fmt: skip
    return points


def drawn_series(points: list[dict]) -> list[str]:
    """The figure's lines, in first-seen order: each series with points at two or more numbers of homes
    (a lone point says nothing about scaling); every series if none has."""
    series = list(dict.fromkeys(p["series"] for p in points))
    spread = [s for s in series if len({p["train_homes"] for p in points if p["series"] == s}) > 1]
    return spread or series


def _cell(point: dict, part: str) -> str:
    sd = point["std"][part]
    return f"{point['mean'][part]:.3f}" + (f" ± {sd:.3f}" if sd is not None else "")


def write_scaling_report(keep: Path, names: list[str | Path], *, kept_root: Path, command: str) -> Path:
    """`keep/SCALING.md` (the table and the figure), `keep/scaling.json` (every seed's SR) and
    `keep/figures/scaling.png` for the series `names`; returns the report's path."""
    from aod_lerobot.reproduce.report import commit, relative, save_plot

    studies = load_series(names)
    points = scaling_points(studies, kept_root)
    if not points:
        raise AODInputError(f"{kept_root}: no kept evaluation of {', '.join(s.profile for s in studies)}: run `aod reproduce --profile` on them first")
    figures = keep / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    lines = drawn_series(points)

    def draw(plt):  # noqa: ANN001, ANN202
        fig, axes = plt.subplots(1, len(lines), figsize=(4.6 * len(lines), 3.8), squeeze=False, sharey=True)
        for ax, line in zip(axes[0], lines, strict=True):
            mine = [p for p in points if p["series"] == line]
            x = [p["train_homes"] for p in mine]
            for part, style, colour in (("train", "--", "C0"), ("ke", "-", "C1"), ("ue", "-", "C2")):
                y = [p["mean"][part] for p in mine]
                err = [p["std"][part] or 0.0 for p in mine]
                ax.errorbar(x, y, yerr=err, fmt=style + "o", color=colour, ms=4, capsize=3, label=PART_NAMES[part])
                if part in GOAL:
                    ax.axhline(GOAL[part], color=colour, ls=":", lw=1, label=f"goal {PART_NAMES[part]} {GOAL[part]:.2f}")
            for p in mine:
                ax.annotate(f"{len(p['seeds'])} seed{'s' if len(p['seeds']) > 1 else ''}", (p["train_homes"], p["mean"]["ue"]),
                            textcoords="offset points", xytext=(4, -12), fontsize=7)  # fmt: skip
            ax.set_xscale("log", base=2)
            ax.set_xticks([s.train_homes for s in studies], [str(s.train_homes) for s in studies])
            ax.set_xlabel("train homes")
            ax.set_title(line, fontsize=9)
            ax.set_ylim(0.4, 1.0)
            ax.grid(alpha=0.3)
        axes[0][0].set_ylabel("SR (every task of the test scans)")
        axes[0][0].legend(fontsize=7, loc="lower right")
        return fig, axes

    table = ["| train homes | row | figure line | seeds | train-scan SR | KE SR | UE SR | gap (train − UE) | training | episodes |",
             "|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for p in points:
        line = p["series"] if p["series"] in lines else "-"
        table.append(f"| {p['train_homes']} | {p['row']} | {line} | {len(p['seeds'])} | {_cell(p, 'train')} | {_cell(p, 'ke')} | {_cell(p, 'ue')} | "
                     f"{p['gap']:.3f} | {p['budget']} | {f'{p["episodes"]:,}' if p['episodes'] else 'all'} |")  # fmt: skip
    listed = ", ".join(f"`{s.profile}` ({s.train_homes} homes)" for s in studies)
    missing = [f"`{s.profile}`" for s in studies if s.profile not in {p["study"] for p in points}]
    text = [f"# Test SR against the number of train homes: split `{studies[0].split}`\n",
            f"- command (the last that wrote this report): `{command}`",
            f"- written: {time.strftime('%Y-%m-%d %H:%M')}; code: commit {commit()}",
            f"- studies: {listed}; their records under `{relative(kept_root, keep)}/<study>/steps/`; "
            "every point on the same test scans and task sequences (task seed = training seed); cells are mean ± std over the seeds kept",
            *([f"- no seed kept yet: {', '.join(missing)}"] if missing else []),
            "- figure: one panel per line (a row's `series`, else its name) that two or more studies have; a row of one study alone "
            "is in the table only (`-`)",
            f"- dotted: issue 26's goal for BC in unseen homes (KE ≥ {GOAL['ke']:.2f}, UE ≥ {GOAL['ue']:.2f})\n",
            "\n".join(table), "", save_plot(figures / "scaling.png", draw)]  # fmt: skip
    write_text(keep / "scaling.json", json.dumps({"split": studies[0].split, "points": points}, indent=1) + "\n")
    path = keep / "SCALING.md"
    return write_text(path, "\n".join(text) + "\n")
