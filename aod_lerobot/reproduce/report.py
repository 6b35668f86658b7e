"""`OUT/REPORT.md` and its plots: each of the paper's tables with our numbers (mean ± std over seeds),
the paper's beside them and the difference, the orderings the paper reports tested on our numbers,
and the project's own goal for "Ours"."""

from __future__ import annotations

import platform
import shutil
import statistics
import time
from pathlib import Path

from aod_lerobot.atomic import write_text
from aod_lerobot.reproduce import paper
from aod_lerobot.reproduce.plan import Plan
from aod_lerobot.reproduce.profile import DEFAULT_N, Profile
from aod_lerobot.reproduce.rows import (
    BEYOND_ROWS,
    DAGGER_BC,
    DAGGER_GAIL,
    DEFAULT_U_TH,
    DRL,
    DRL_REWARD,
    LIFELONG_BC,
    LIFELONG_OURS,
    TABLE_III_ROWS,
    WARM,
    carried_label,
    n_label,
    strategy_label,
    u_label,
)

GOAL_SR = {"ke": 0.95, "ue": 0.90}
GOAL_APL_RATIO = 1.1


class Results:
    """Read access to the plan's evaluation results over seeds."""

    def __init__(self, plan: Plan, seeds: list[int]) -> None:
        self.r, self.seeds = plan.results, seeds

    def runs(self, label: str, part: str) -> list[dict]:
        return [self.r[k] for s in self.seeds if (k := f"seed{s}/eval/{label}/{part}") in self.r]

    def values(self, label: str, part: str, key: str, scale: float = 1.0) -> list[float]:
        return [x[key] * scale for x in self.runs(label, part) if x[key] == x[key]]

    def mean(self, label: str, part: str, key: str) -> float:
        v = self.values(label, part, key)
        return statistics.mean(v) if v else float("nan")

    def cell(self, label: str, part: str, key: str, nd: int = 3, scale: float = 1.0) -> str:
        return mean_std(self.values(label, part, key, scale), nd)

    def avg(self, label: str, key: str, suffix: str = "") -> float:
        return (self.mean(label, f"ke{suffix}", key) + self.mean(label, f"ue{suffix}", key)) / 2

    def avg_per_seed(self, label: str, key: str, suffix: str = "") -> list[float]:
        """The KE / UE average of each seed that has both."""
        out = []
        for s in self.seeds:
            ke, ue = (self.r.get(f"seed{s}/eval/{label}/{part}{suffix}") for part in ("ke", "ue"))
            if ke and ue and ke[key] == ke[key] and ue[key] == ue[key]:
                out.append((ke[key] + ue[key]) / 2)
        return out

    def above(self, a: str, b: str, key: str = "sr", margin: float = 0.0, suffix: str = "") -> tuple[bool, bool, str]:
        """(a's mean beats b's by `margin`, and does so outside the spread: a's mean - std above b's mean + std), and the numbers."""
        xa, xb = self.avg_per_seed(a, key, suffix), self.avg_per_seed(b, key, suffix)
        if not xa or not xb:
            return False, False, "-"
        ma, mb = statistics.mean(xa), statistics.mean(xb)
        sa = statistics.stdev(xa) if len(xa) > 1 else 0.0
        sb = statistics.stdev(xb) if len(xb) > 1 else 0.0
        holds = ma - mb > margin
        outside = holds and len(xa) > 1 and len(xb) > 1 and (ma - sa) - (mb + sb) > margin
        return holds, outside, f"{a} {mean_std(xa)} vs {b} {mean_std(xb)}"


def mean_std(xs: list[float], nd: int = 3, sign: bool = False) -> str:
    xs = [x for x in xs if x == x]
    if not xs:
        return "-"
    mean = fmt(statistics.mean(xs), nd, sign)
    return mean if len(xs) == 1 else f"{mean} ± {statistics.stdev(xs):.{nd}f}"


def fmt(x: float, nd: int = 3, sign: bool = False) -> str:
    """`x` to `nd` places (signed with `sign`); "-" for a missing value (NaN)."""
    return "-" if x != x else (f"{x:+.{nd}f}" if sign else f"{x:.{nd}f}")


def _table(header: list[str], rows: list[list[str]]) -> str:
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header), *("| " + " | ".join(r) + " |" for r in rows)]) + "\n"


def machine() -> str:
    import os

    import torch

    gpu = torch.cuda.get_device_name(0) if torch.cuda.is_available() else "no GPU"
    cpu = platform.processor() or platform.machine()
    return f"{platform.node()}: {cpu}{cpu_model()}, {os.cpu_count()} CPU cores, {gpu}; Python {platform.python_version()}, torch {torch.__version__}"


def cpu_model() -> str:
    """The CPU's model and widest vector unit (" (AMD EPYC, AVX2)"), "" where unknown: trainings on CPUs of
    other kernels do not make the same weights, so a record says which it ran on."""
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return ""
    model = next((line.split(":", 1)[1].strip() for line in info.splitlines() if line.startswith("model name")), "")
    flags = next((line.split(":", 1)[1].split() for line in info.splitlines() if line.startswith("flags")), [])
    vector = "AVX-512" if "avx512f" in flags else "AVX2" if "avx2" in flags else ""
    parts = [p for p in (model, vector) if p]
    return f" ({', '.join(parts)})" if parts else ""


def commit() -> str:
    import subprocess

    try:
        sha = subprocess.run(["git", "rev-parse", "--short=12", "HEAD"], capture_output=True, text=True, cwd=Path(__file__).parent, check=True).stdout
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True, cwd=Path(__file__).parent).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return sha.strip() + (" (with uncommitted changes)" if dirty.strip() else "")


def relative(path: str | Path, out: Path) -> str:
    """`path` relative to the report's folder, else to the repository, else its name: never a machine's absolute path."""
    path = Path(path)
    for base in (out.resolve(), Path(__file__).resolve().parents[2]):
        try:
            return str(path.resolve().relative_to(base))
        except ValueError:
            continue
    return path.name


def write_report(
    out: Path, p: Profile, plan: Plan, seeds: list[int], *, command: str, wall_s: float, work: Path | None = None, ran: Plan | None = None,
) -> Path:  # fmt: skip
    """`out/REPORT.md` and `out/figures/` from `plan`'s results over `seeds` (records read or made);
    `work`: the folder of the steps' files (default `out`), `ran`: the plan this run ran, if not `plan`."""
    work, ran = work or out, ran or plan
    res = Results(plan, seeds)
    figures = out / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    total = sum(plan.seconds.values())
    parts = [
        f"# Reproduction report: profile `{p.profile}`\n",
        f"{p.description}\n",
        f"- command (the last that wrote this report): `{command}`",
        f"- report written: {time.strftime('%Y-%m-%d %H:%M')}; code: commit {commit()}; machine: {machine()}",
        f"- seeds: {len(seeds)} ({', '.join(map(str, seeds))}; every training repeated per seed; cells are mean ± std over seeds, one number for one seed)",
        *provenance(plan, seeds),
        f"- steps: {len(plan.steps)}; this run ran {len(ran.ran)} of its {len(ran.steps)} ({len(ran.rebuilt)} finished before, "
        f"rebuilt for their files{diverged_note(ran)}){left_note(ran)}; compute of all steps {total / 60:.1f} min, this run {wall_s / 60:.1f} min",
        f"- profile file: `{relative(p.source, out)}`; tasks per test scan: {p.tasks_per_scene} (and every task for {', '.join(p.all_tasks_rows)}); "
        "ADT is milliseconds on this CPU (the paper's: seconds on an RTX 3090); rows without memory are evaluated on the batched env, their ADT "
        "in the long-term harness on a sample of each scan's tasks",
        "- the paper's numbers are real AVDB; ours are the synthetic split named below: compare orderings and gaps, not absolute values\n",
        _summary(res, p),
        _split_section(plan, p, work, out),
        _table_iii(res),
        _all_tasks(res, p),
        _table_iv(plan, res, seeds),
        _table_v(plan, res, p),
        _table_vi(res),
        _table_vii(res, p),
        _fig7(plan, seeds, figures),
        _fig8(res, figures),
        _fig10(res, p, figures),
        _orderings(plan, res, p),
        _goal(res),
        _failures(res, plan, seeds),
        _episodes(res, work, figures),
        _times(plan),
    ]
    return write_text(out / "REPORT.md", "\n".join(parts))


def left_note(ran: Plan) -> str:
    """What a report says of the steps a run restricted by `--only` left without a record (`Plan.left`)."""
    return f"; {len(ran.left)} left for a later run (outside its --only patterns)" if ran.left else ""


def diverged_note(ran: Plan) -> str:
    """What a report says of the rebuilt steps that did not reproduce their records (`Plan.diverged`)."""
    if not ran.diverged:
        return ""
    return (f"; {', '.join(ran.diverged)} did not reproduce {'its' if len(ran.diverged) == 1 else 'their'} kept products, so every kept step "
            "downstream ran again")  # fmt: skip


def provenance(plan: Plan, seeds: list[int]) -> list[str]:
    """Which code and machine made each seed's results (and the steps every seed shares), from the records."""
    lines = []
    for who, prefix in [("shared steps", None), *((f"seed {s}", f"seed{s}/") for s in seeds)]:
        names = [n for n in plan.steps if (n.startswith(prefix) if prefix else not n.startswith("seed"))]
        recs = [plan.records[n] for n in names if n in plan.records]
        commits = sorted({r.get("commit", "not recorded") for r in recs})
        machines = sorted({r.get("machine", "not recorded").split(":")[0] for r in recs})
        dates = sorted(r["finished"][:10] for r in recs if "finished" in r)
        when = f"{dates[0]} to {dates[-1]}" if dates and dates[0] != dates[-1] else (dates[0] if dates else "-")
        lines.append(f"- {who}: {len(recs)} of {len(names)} steps; commit {', '.join(commits) or '-'}; machine {', '.join(machines) or '-'}; {when}")
    return lines


def _summary(res: Results, p: Profile) -> str:
    """The first screen: Table III's SR / SPL / APL for every method beside the paper's, and the claims."""
    rows = []
    for m in (*TABLE_III_ROWS, *BEYOND_ROWS, "Expert"):
        ref = paper.TABLE_III.get(m)
        cells = [m]
        for i, part in enumerate(("ke", "ue")):
            cells += [f"{res.cell(m, part, 'sr')} ({fmt(ref[3 * i]) if ref else '-'})", res.cell(m, part, "spl"),
                      f"{res.cell(m, part, 'apl', 2)} ({fmt(ref[3 * i + 1], 2) if ref else '-'})"]  # fmt: skip
        rows.append(cells)
    claims = [_check(*c) for c in _claims(res)]
    return ("## Summary\n\n"
            + _table(["method", "KE SR (paper)", "KE SPL", "KE APL (paper)", "UE SR (paper)", "UE SPL", "UE APL (paper)"], rows)
            + f"\n{p.tasks_per_scene} tasks per test scan, the same task sequences for every row. Which of the paper's claims hold on our numbers "
            "(judged on every task of the test scans where both rows have it, else on the table above; \"outside the spread\": the gap "
            "exceeds the sum of the two rows' seed standard deviations; with one seed no claim is outside a spread):\n\n"
            + _table(["claim", "here", "numbers (avg SR over KE and UE, mean ± std over seeds)"], claims))  # fmt: skip


def _claims(res: Results) -> list[tuple[str, bool, str]]:
    out = []
    for a, b, text in (
        ("GAIL-AOD", "BC", "GAIL-AOD > BC"),
        ("Ours", "GAIL-AOD", "Ours (+ CMG) > GAIL-AOD"),
        ("BC-G", "BC", "BC-G > BC"),
        ("D3QN", "DQN", "D3QN ≥ DQN"),
        ("DQN", "DQN-C", "box reward > classification reward (DQN vs DQN-C)"),
        ("BC", "D3QN", "BC > every deep-RL row (vs D3QN)"),
        (DAGGER_BC, "BC", "BC + DAgger > BC (beyond the paper)"),
        (LIFELONG_BC, "BC", "BC + lifelong memory > BC (beyond the paper)"),
        (LIFELONG_OURS, "Ours", "GAIL-AOD + lifelong memory > Ours (beyond the paper)"),
    ):
        # Judged on every task where both rows have it on each of their seeds (the profile's all_tasks_rows): one
        # standard error of a difference is then ~0.01 instead of ~0.07 at 100 tasks.
        every = all(len(res.avg_per_seed(m, "sr", "_all")) == len(res.avg_per_seed(m, "sr")) > 0 for m in (a, b))
        holds, outside, numbers = res.above(a, b, suffix="_all" if every else "")
        numbers = ("every task: " if every else "") + numbers
        out.append((text, holds, numbers + ("; outside the spread" if outside else "; inside the spread" if holds else "")))
    return out


def _split_section(plan: Plan, p: Profile, work: Path, out: Path) -> str:
    """Table I, and the scans' maps: the scans step draws them in the work folder; they are copied next to
    the report (small PNGs), so that the kept report shows them on a machine without the work folder."""
    maps = sorted((work / "pictures").glob("*_map.png"))
    if maps:
        (out / "pictures").mkdir(parents=True, exist_ok=True)
        for m in maps:
            shutil.copyfile(m, out / "pictures" / m.name)
    kept = sorted((out / "pictures").glob("*_map.png"))
    where = f"`pictures/` ({len(kept)} maps)" if kept else f"drawn by the scans step in the work folder (`{relative(work / 'pictures', out)}`), not kept here"
    stats = plan.results["scenes"]["statistics"]
    rows = []
    for part, label in (("train", "train"), ("ke_test", "KE test"), ("ue_test", "UE test")):
        s = stats[part]
        per = [r["images"] for r in s["scans"]]
        rows.append([label, ", ".join(r["scan"] for r in s["scans"]), f"{min(per)}-{max(per)}", str(s["tasks"]), fmt(s["optimal_apl"], 2),
                     " ".join(f"{k}: {v}" for k, v in s["optimal_length_bins"].items())])  # fmt: skip
    a = paper.AVDB
    return (f"## Split `{p.split}` (Table I)\n\n" + _table(["part", "scans", "images per scan", "tasks", "optimal APL", "optimal path lengths"], rows)
            + f"\nAVDB (the paper's): {a['homes']} homes, {a['images']}, {a['boxes']}; {a['train_scans']} train scans, {a['ke_scans']} KE and "
            f"{a['ue_scans']} UE test scans; {a['expert_trajectories']:,} expert trajectories; methods' APL {a['methods_apl']}. "
            f"Maps of every scan: {where}.\n")  # fmt: skip


def _row(res: Results, label: str, ref: tuple[float, ...] | None) -> list[str]:
    cells = [label]
    for i, part in enumerate(("ke", "ue")):
        pr = ref[3 * i : 3 * i + 3] if ref else (float("nan"),) * 3
        cells += [f"{res.cell(label, part, 'sr')} ({fmt(pr[0])})", f"{res.cell(label, part, 'apl', 2)} ({fmt(pr[1], 2)})",
                  f"{res.cell(label, part, 'adt', 2, 1000)} ({fmt(pr[2])})"]  # fmt: skip
    paper_avg = (ref[0] + ref[3]) / 2 if ref else float("nan")
    cells += [fmt(res.avg(label, "sr")), fmt(res.avg(label, "sr") - paper_avg, sign=True)]
    return cells


_HEAD = ["method", "KE SR (paper)", "KE APL (paper)", "KE ADT ms (paper s)", "UE SR (paper)", "UE APL (paper)", "UE ADT ms (paper s)", "avg SR", "Δ avg SR"]


def _table_iii(res: Results) -> str:
    rows = [_row(res, m, paper.TABLE_III.get(m)) for m in (*TABLE_III_ROWS, *BEYOND_ROWS)] + [_row(res, "Expert", None)]
    encoders = ", ".join(f"{m}: {DRL_REWARD[m]} reward" for m in DRL)
    return ("## Table III: every method\n\n" + _table(_HEAD, rows)
            + f"\nExpert: the exact optimal planner under the same rules, for reference. Rows beyond the paper: {WARM} (the generator before its "
            "adversarial phase: the seed's BC itself, `--policy.init_from_bc`, GFE and LSTM columns at zero), "
            f"{DAGGER_BC} (DAgger with the exact expert from BC), {DAGGER_GAIL} (the adversarial phase from a DAgger-trained warm "
            f"start), each \"+ CMG\" with Algorithm 1; {LIFELONG_BC}, {LIFELONG_OURS}: the lifelong memory (`--cmg-mode lifelong`: failures "
            "vetoed on a later visit, plans on the robot's own map). BC, BC-G: their own CNN trained on images by stock lerobot-train; GAIL-AOD "
            "and DAgger rows: the BC encoder, frozen; the deep-RL rows: the frozen trunk of the instance classifier (trained on instance labels, never on the "
            f"expert's actions) with their reward ({encoders}).\n")  # fmt: skip


def _all_tasks(res: Results, p: Profile) -> str:
    if not p.all_tasks_rows:
        return ""
    rows = []
    for m in p.all_tasks_rows:
        rows.append([m, *(res.cell(m, f"{part}_all", k, nd) for part in ("ke", "ue") for k, nd in (("sr", 3), ("spl", 3), ("apl", 2))),
                     mean_std(res.avg_per_seed(m, "sr", "_all")), str(int(res.mean(m, "ke_all", "tasks")) if res.runs(m, "ke_all") else "-")])  # fmt: skip
    return ("## Table III on every task of the test scans\n\n"
            + _table(["method", "KE SR", "KE SPL", "KE APL", "UE SR", "UE SPL", "UE APL", "avg SR", "KE tasks"], rows)
            + "\nEvery task of each test scan once, in a seeded order (the long-term regime); one standard error of a difference in SR is "
            "about 0.01 here, against about 0.07 at 100 tasks.\n")  # fmt: skip


TRAINED = {"REINFORCE": "drl/REINFORCE", "DQN": "drl/DQN", "DQN-C": "drl/DQN-C", "D3QN": "drl/D3QN", "D3QN-C": "drl/D3QN-C", "GAIL-AOD": "gail/optimal",
           DAGGER_BC: "dagger/bc", DAGGER_GAIL: "gail/dagger"}  # fmt: skip


def min_frames(curve: list, share: float = 0.8) -> float:
    """Table IV's Min-Epochs from a validation curve [(step, frames, seconds, sr), ...]: the frames at which the
    run first reaches `share` of its final SR (nan without a curve)."""
    if not curve:
        return float("nan")
    final = curve[-1][3]
    return float(next(f for _, f, _, sr in curve if sr >= share * final))


def _table_iv(plan: Plan, res: Results, seeds: list[int]) -> str:
    rows = []
    for m in ("REINFORCE", "DQN", "D3QN", "BC", "BC-G", "GAIL-AOD"):
        c = plan.results.get(f"seed0/cost/{m}")
        if not c:
            continue
        key = TRAINED.get(m)
        runs = [plan.results[f"seed{s}/{key}"] for s in seeds if key and f"seed{s}/{key}" in plan.results]
        mins = mean_std([min_frames(r["val_sr"]) / 1e3 for r in runs], 0) if runs else "-"
        wall = mean_std([r["seconds"] / 60 for r in runs], 1) if runs else "-"
        rows.append([m, f"{c['flops'] / 1e6:.1f} M", f"{c['params'] / 1e6:.2f} M", f"{c['peak_rss_mb']:.0f}", f"{1000 * c['decision_s']:.2f}",
                     fmt(1000 * res.avg(m, "adt"), 2), mins, wall])  # fmt: skip
    rows.append(["Ours", "= GAIL-AOD's (the CMG runs no network)", "", "", "", fmt(1000 * res.avg("Ours", "adt"), 2), "", ""])
    return ("## Table IV: cost of a decision (CPU, seed 0) and of training\n\n"
            + _table(["method", "FLOPs / decision", "parameters", "peak memory (MB)", "select_action (ms)", "ADT in the harness (ms)",
                      "Min-Epochs: frames (thousands) to 0.8 of the final validation SR", "training wall time (min)"], rows)
            + "\nThe paper's Table IV figures are not in the text this project has, so no paper column. BC and BC-G train by lerobot-train steps, "
            "not env frames (no Min-Epochs).\n")  # fmt: skip


def _table_v(plan: Plan, res: Results, p: Profile) -> str:
    rows = []
    names = {"heuristic": "Heuristic", "astar": "NetworkX + A*", "paper": "Ours (paper's repair, eq. 1)", "optimal": "exact optimal (ours)"}
    for s in ("heuristic", "astar", "paper", "optimal"):
        if s not in p.strategies:
            continue
        label = strategy_label(s)
        e = plan.results[f"expert/{s}"]
        ref = paper.TABLE_V.get(s)
        pr = ref or (float("nan"),) * 4
        rows.append([names[s], fmt(e["apl"], 2), f"{100 * e['in_view_share']:.1f}%", f"{res.cell(label, 'ke', 'sr')} ({fmt(pr[0])})",
                     f"{res.cell(label, 'ke', 'apl', 2)} ({fmt(pr[1], 2)})", f"{res.cell(label, 'ue', 'sr')} ({fmt(pr[2])})",
                     f"{res.cell(label, 'ue', 'apl', 2)} ({fmt(pr[3], 2)})"])  # fmt: skip
    return ("## Table V: GAIL-AOD + CMG trained on each expert strategy's data\n\n"
            + _table(["expert strategy", "expert APL", "expert states with target in view", "KE SR (paper)", "KE APL (paper)", "UE SR (paper)",
                      "UE APL (paper)"], rows)
            + "\nEach strategy's generator starts from scratch on the BC's encoder with the profile's warm-start steps on its own data, except "
            "the optimal one (Ours), which starts as the BC trained on that same optimal data (`reproduce.rows.gail_start`): the optimal row's "
            "start is stronger, so compare the other strategies with each other.\n")  # fmt: skip


TABLE_VI_ROWS = {(False, False): "GAIL-AOD without GFE", (True, False): "GAIL-AOD", (False, True): "GAIL-AOD without GFE + Algorithm 1", (True, True): "Ours"}


def _table_vi(res: Results) -> str:
    rows = []
    for (state, action), label in TABLE_VI_ROWS.items():
        r = _row(res, label, paper.TABLE_VI[(state, action)])
        rows.append(["✓" if state else "", "✓" if action else "", *r[1:]])
    return "## Table VI: the CMG as state input (GFE) and as action decision (Algorithm 1)\n\n" + _table(["state input", "action decision", *_HEAD[1:]], rows)


def _table_vii(res: Results, p: Profile) -> str:
    rows = []
    for u in p.u_th:
        ref = paper.TABLE_VII.get(u, (float("nan"),) * 3)
        carried = carried_label(u)
        rows.append([str(u), f"{fmt(res.avg(u_label(u), 'sr'))} ({fmt(ref[0])})", f"{fmt(res.avg(u_label(u), 'apl'), 2)} ({fmt(ref[1], 2)})",
                     f"{fmt(1000 * res.avg(u_label(u), 'adt'), 2)} ({fmt(ref[2])})", res.cell(carried, "ke", "sr"), res.cell(carried, "ke", "apl", 2),
                     res.cell(carried, "ke", "memory_share"), res.cell(u_label(u), "ke", "sr"), res.cell(u_label(u), "ke", "memory_share")])  # fmt: skip
    return ("## Table VII: the IoU threshold u_th of eq. (7)\n\n"
            + _table(["u_th", "avg SR (paper)", "avg APL (paper)", "avg ADT ms (paper s)", "KE SR, memory from scan 1", "KE APL, memory from scan 1",
                      "KE memory share, from scan 1", "KE SR, fresh memory", "KE memory share, fresh"], rows)
            + "\n\"memory from scan 1\" is our reading of the known-environment protocol (`aod eval --memory-from`): each KE scan starts from the CMG "
            "the same policy built over a task sequence in scan 1 of its home, where the objects stood elsewhere. \"fresh\": the CMG starts empty "
            "in each test scan (Table III's protocol).\n")  # fmt: skip


def save_plot(path: Path, draw) -> str:  # noqa: ANN001
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = draw(plt)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return f"![{path.stem}](figures/{path.name})\n"


def _fig7(plan: Plan, seeds: list[int], figures: Path) -> str:
    def draw(plt):  # noqa: ANN001, ANN202
        fig, axes = plt.subplots(1, 2, figsize=(12, 4), sharey=True)
        for ax, (xi, xlabel, scale) in zip(axes, ((1, "env frames (millions)", 1e6), (2, "training wall time (minutes)", 60.0)), strict=True):
            for label, key in TRAINED.items():
                curves = [plan.results[f"seed{s}/{key}"]["val_sr"] for s in seeds if f"seed{s}/{key}" in plan.results]
                curves = [c for c in curves if c]
                if not curves:
                    continue
                n = min(len(c) for c in curves)
                xs = [statistics.mean(c[i][xi] for c in curves) / scale for i in range(n)]
                mu = [statistics.mean(c[i][3] for c in curves) for i in range(n)]
                sd = [statistics.pstdev([c[i][3] for c in curves]) for i in range(n)]
                ax.plot(xs, mu, "-o", ms=2.5, label=label)
                ax.fill_between(xs, [a - b for a, b in zip(mu, sd, strict=True)], [a + b for a, b in zip(mu, sd, strict=True)], alpha=0.12)
            ax.set_xlabel(xlabel)
            ax.set_ylim(0, 1)
        axes[0].set_ylabel("validation SR (train scans)")
        axes[1].legend(fontsize=7)
        return fig, axes

    return ("## Fig. 7: validation SR along training (mean and deviation over seeds), against frames and against wall time\n\n"
            + save_plot(figures / "fig7_validation_sr.png", draw)
            + "\nGAIL-AOD and the DAgger rows start from behaviour-cloning warm starts; the deep-RL baselines from scratch. Validation runs the "
            "long-term harness on seeded tasks of the train scans, never the test scans.\n")  # fmt: skip


def _fig8(res: Results, figures: Path) -> str:
    methods = ["Expert", "REINFORCE", "DQN", "DQN-C", "D3QN", "D3QN-C", "BC", "GAIL-AOD", "Ours"]

    def draw(plt):  # noqa: ANN001, ANN202
        fig, axes = plt.subplots(1, 2, figsize=(11, 3.8), sharey=True)
        for ax, part in zip(axes, ("ke", "ue"), strict=True):
            runs = res.runs("Expert", part)
            bins = list(runs[0]["path_length_bins"]) if runs else []
            width = 0.8 / len(methods)
            for k, m in enumerate(methods):
                rs = res.runs(m, part)
                if not rs:
                    continue
                share = [statistics.mean(r["path_length_bins"][b] / max(1, r["successes"]) for r in rs) for b in bins]
                ax.bar([i + k * width for i in range(len(bins))], share, width, label=m)
            ax.set_xticks([i + 0.4 for i in range(len(bins))], bins)
            ax.set_title(part.upper())
            ax.set_xlabel("path length of successful tasks")
        axes[0].set_ylabel("share of successful tasks")
        axes[1].legend(fontsize=6)
        return fig, axes

    return "## Fig. 8: path lengths of successful tasks\n\n" + save_plot(figures / "fig8_path_lengths.png", draw)


def _fig10(res: Results, p: Profile, figures: Path) -> str:
    ns = sorted(p.n_steps)

    def draw(plt):  # noqa: ANN001, ANN202
        fig, ax = plt.subplots(figsize=(5.5, 3.5))
        for part in ("ke", "ue"):
            ax.plot(ns, [res.mean(n_label(n), part, "sr") for n in ns], "-o", label=f"SR {part.upper()}")
        ax.set_xlabel("n-step (sub-CMG radius)")
        ax.set_ylabel("SR")
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7)
        return fig, ax

    rows = [[str(n), res.cell(n_label(n), "ke", "sr"), res.cell(n_label(n), "ke", "apl", 2), res.cell(n_label(n), "ue", "sr"),
             res.cell(n_label(n), "ue", "apl", 2)] for n in ns]  # fmt: skip
    return ("## Fig. 10: GAIL-AOD + CMG trained and evaluated at each n-step\n\n" + save_plot(figures / "fig10_n_step.png", draw) + "\n"
            + _table(["n", "KE SR", "KE APL", "UE SR", "UE APL"], rows)
            + "\nThe paper reports n = 3 best (its Fig. 10 values are not in our text).\n")  # fmt: skip


def _check(text: str, holds: bool, numbers: str) -> list[str]:
    return [text, "holds" if holds else "does not hold", numbers]


def _failures(res: Results, plan: Plan, seeds: list[int]) -> str:
    """Why each learned row's test tasks failed (all seeds), and why its training rollouts did at the end."""
    rows = []
    kinds = ("target_lost", "done_too_far", "done_without_target", "collision", "max_steps")
    for m in (*TABLE_III_ROWS[2:], *BEYOND_ROWS):
        runs = [r for part in ("ke", "ue") for r in res.runs(m, part)]
        if not runs:
            continue
        tot = {k: sum(r["failures"].get(k, 0) for r in runs) for k in kinds}
        tasks = sum(r["tasks"] for r in runs)
        key = TRAINED.get(m)
        roll = [plan.results[f"seed{s}/{key}"].get("failures", {}) for s in seeds if key and f"seed{s}/{key}" in plan.results]
        rolled = {k: sum(r.get(k, 0) for r in roll) for k in kinds}
        rows.append([m, str(tasks), *(str(tot[k]) for k in kinds), ", ".join(f"{k} {v}" for k, v in rolled.items() if v) or "-"])
    return "## Why tasks failed\n\n" + _table(["method", "test tasks (KE + UE, all seeds)", *kinds, "training rollouts' failures (last tenth)"], rows)


def _versus(res: Results, text: str, a: str, b: str, key: str = "sr", lower: bool = False) -> list[str]:
    """The claim that row `a` beats row `b` on `key` (lower is better with `lower`), with the spread."""
    holds, outside, numbers = res.above(b, a, key) if lower else res.above(a, b, key)
    return _check(text, holds, numbers + ("; outside the spread" if outside else "; inside the spread" if holds else ""))


def _orderings(plan: Plan, res: Results, p: Profile) -> str:
    rows = [_check(*c) for c in _claims(res)]
    strategies = [s for s in p.strategies if s != "optimal"]
    if strategies and res.runs(strategy_label(strategies[0]), "ke"):
        for s in strategies:
            rows.append(_versus(res, f"expert strategies: optimal > {s} (Table V)", "Ours", strategy_label(s)))
        apl = {s: plan.results[f"expert/{s}"]["apl"] for s in p.strategies}
        rows.append(_check("expert strategies: heuristic has the longest expert paths", max(apl, key=apl.get) == "heuristic",
                           ", ".join(f"{k} {fmt(v, 2)}" for k, v in apl.items())))  # fmt: skip
    if res.runs("GAIL-AOD without GFE", "ke"):
        rows.append(_versus(res, "CMG as state input raises SR (Table VI, row 2 vs 1)", "GAIL-AOD", "GAIL-AOD without GFE"))
    rows.append(_versus(res, "CMG as action decision cuts APL (Table VI, row 4 vs 2)", "Ours", "GAIL-AOD", "apl", lower=True))
    rows.append(_versus(res, "CMG as action decision cuts ADT (row 4 vs 2)", "Ours", "GAIL-AOD", "adt", lower=True))
    us = {u: res.avg(u_label(u), "sr") for u in p.u_th}
    if all(v == v for v in us.values()):
        top = max(us.values())
        rows.append(_check(f"u_th = {DEFAULT_U_TH} best (Table VII; variant seeds)", us.get(DEFAULT_U_TH, -1) >= top and list(us.values()).count(top) == 1,
                           ", ".join(f"{u}: {fmt(v)}" for u, v in us.items()) + _u_reason(res, p)))  # fmt: skip
    ns = {n: res.avg(n_label(n), "sr") for n in p.n_steps}
    if all(v == v for v in ns.values()):
        rows.append(_check(f"n = {DEFAULT_N} best (Fig. 10; variant seeds)", ns.get(DEFAULT_N, -1) >= max(ns.values())
                           and list(ns.values()).count(max(ns.values())) == 1, ", ".join(f"n={n}: {fmt(v)}" for n, v in sorted(ns.items()))))  # fmt: skip
    return "## The paper's orderings, on our numbers\n\n" + _table(["claim", "here", "numbers (avg SR unless said, mean ± std over seeds)"], rows)


def _u_reason(res: Results, p: Profile) -> str:
    """Why u_th may not matter: the share of decisions Algorithm 1's memory took at each u_th."""
    shares = [res.mean(u_label(u), "ke", "memory_share") for u in p.u_th]
    if len({round(s, 4) for s in shares[:-1] if s == s}) <= 1:
        return f"; KE memory share is the same at every u_th below 1.0 ({fmt(shares[0])}): the threshold changes no decision there"
    return ""


def _goal(res: Results) -> str:
    lines = ["## The project's goal for Ours: SR ≥ 0.95 KE and ≥ 0.90 UE, APL within 1.1× of the exact expert's\n"]
    for part in ("ke", "ue"):
        sr = res.mean("Ours", part, "sr")
        apl, opt = res.mean("Ours", part, "apl"), res.mean("Ours", part, "optimal_apl")
        met = sr >= GOAL_SR[part] and apl <= GOAL_APL_RATIO * opt
        runs = res.runs("Ours", part)
        fails: dict[str, int] = {}
        for r in runs:
            for k, v in r["failures"].items():
                fails[k] = fails.get(k, 0) + v
        div = runs[0]["divergence"] if runs else {}
        lines.append(f"- **{part.upper()}**: SR {fmt(sr)} (goal {GOAL_SR[part]}: {'met' if sr >= GOAL_SR[part] else f'short by {GOAL_SR[part] - sr:.3f}'}), "
                     f"APL {fmt(apl, 2)} vs the exact expert's {fmt(opt, 2)} on the same tasks (×{fmt(apl / opt if opt else float('nan'), 2)}); "
                     f"{'goal met' if met else 'goal not met'}. Failures (all seeds): {fails or 'none'}; "
                     f"memory share {res.cell('Ours', part, 'memory_share')}; "
                     f"first step off an optimal path on failed tasks (seed 0): median step {fmt(div.get('median_step', float('nan')), 1)}, "
                     f"by branch {div.get('branch', {})}, most often {', '.join(f'{what} ({n})' for what, n in div.get('top', [])) or '-'}.")  # fmt: skip
    return "\n".join(lines) + "\n"


STAGES = {"scenes": "scans and their statistics", "expert": "expert planning (4 strategies)", "dataset": "LeRobot datasets of images",
          "features": "LeRobot datasets of the BC encoder's features", "bc": "BC (lerobot-train)", "bcg": "BC-G (lerobot-train)",
          "gail_warm": "GAIL-AOD warm starts (aod train gail: as the BC, or behaviour cloning for Table V)",
          "gail": "GAIL-AOD adversarial phases (aod train gail)",
          "classifier": "the -C rewards' classifier (aod train classifier)", "drl": "deep-RL baselines (aod train dqn / reinforce)",
          "dagger": "BC + DAgger with the exact expert (aod train dagger)",
          "eval": "evaluations (batched env without memory, else the long-term harness)", "cost": "Table IV measurements"}  # fmt: skip


def stage_of(step: str) -> str:
    """`seed0/gail_warm/paper` -> `gail_warm`; `expert/astar` -> `expert`."""
    parts = step.split("/")
    return parts[1] if parts[0].startswith("seed") and len(parts) > 1 else parts[0]


def _times(plan: Plan) -> str:
    """Compute time per stage (as each step recorded it when it ran, reused steps included)."""
    by: dict[str, list[float]] = {}
    for name, seconds in plan.seconds.items():
        by.setdefault(stage_of(name), []).append(seconds)
    total = sum(plan.seconds.values()) or 1.0
    rows = [[STAGES.get(k, k), str(len(v)), f"{sum(v) / 60:.1f}", f"{100 * sum(v) / total:.0f}%"] for k, v in by.items()]
    return "## Where the time went\n\n" + _table(["stage", "steps", "minutes", "share"], rows)


def _episodes(res: Results, work: Path, figures: Path) -> str:
    """Fig. 9 / Fig. 14: the same hard KE task (the longest for the exact expert) drawn for each method,
    from the per-task files of the first seed this machine has them for. They stay in the work folder
    (not kept); the drawings are, with `figures/fig9.json` naming the task, so a report written on a
    machine without those files shows the kept drawings."""
    import json

    from aod_lerobot.eval.viewer import show_episode

    methods = ("REINFORCE", "DQN", "D3QN-C", "BC", "BC-G", "GAIL-AOD", "Ours")
    kept = figures / "fig9.json"
    seeds = [s for s in res.seeds if (r := res.r.get(f"seed{s}/eval/Ours/ke")) and (work / r["tasks_file"]).is_file()]
    if seeds:
        seed = seeds[0]
        records = [json.loads(x) for x in (work / res.r[f"seed{seed}/eval/Ours/ke"]["tasks_file"]).read_text().splitlines()]
        index = max(range(len(records)), key=lambda i: records[i]["optimal_length"])
        fig = {"seed": seed, "index": index, **{k: records[index][k] for k in ("scene", "target", "start", "optimal_length")}, "methods": []}
        for m in methods:
            run = res.r.get(f"seed{seed}/eval/{m}/ke")
            if run and (work / run["tasks_file"]).is_file():
                show_episode(work / run["tasks_file"], index, figures / f"episode_{m.replace(' ', '_')}.png", work / "scenes")
                fig["methods"].append(m)
        kept.write_text(json.dumps(fig, indent=1))
    elif kept.is_file():
        fig = json.loads(kept.read_text())
    else:
        return ""
    lines = [f"## Fig. 9: one hard KE task for every method (seed {fig['seed']}): {fig['scene']}, target {fig['target']}, start {fig['start']}, "
             f"exact expert {fig['optimal_length']} steps\n",
             "Drawn by `aod show episode --tasks RUN/tasks.jsonl --index N --out FILE.png`: frames with the target's box, the path on the map, "
             "each decision coloured by the branch that took it.\n"]  # fmt: skip
    for m in fig["methods"]:
        lines.append(f"**{m}**\n\n![{m}](figures/episode_{m.replace(' ', '_')}.png)\n")
    return "\n".join(lines)
