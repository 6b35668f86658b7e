"""The long-term evaluation protocol and the paper's metrics, eqs. (8)-(10).

Per test scan, a fixed seeded sequence of tasks runs in order in that scan, so that memory (the CMG,
issue 5) can accumulate across tasks; agents are told when a new scan starts. Decision time is
measured around the agent's decision only, never around the environment step.

    SR  = successful tasks / all tasks                                    (8)
    APL = sum of path lengths of successful tasks / successful tasks      (9)
    ADT = decision time summed over successful tasks / their path length  (10)

A path length is the number of actions taken, `done` included. Beyond the paper, SPL (success
weighted by path length, as embodied-navigation benchmarks report it) is the mean over tasks of
success x optimal length / max(path length, optimal length), the optimal length being the exact
expert's (`optimal` strategy) under the same rules, so that methods that succeed only on short
tasks cannot look efficient.
"""

from __future__ import annotations

import json
import time
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from aod_lerobot.atomic import write_json
from aod_lerobot.avdb.names import scan_seed
from aod_lerobot.avdb.scene import ACTIONS
from aod_lerobot.cmg.algorithm import BRANCHES
from aod_lerobot.envs.aod_env import AODEnv
from aod_lerobot.eval.agents import Agent
from aod_lerobot.expert.strategies import ExpertPlanner

PL_BINS = [(1, 5), (6, 10), (11, 15), (16, 20), (21, 30), (31, 10**9)]


@dataclass
class TaskResult:
    scene: str
    index: int  # position in the scan's task sequence
    start: str
    target: str
    success: bool
    failure: str
    path_length: int
    decision_time: float
    path: list[str] = field(default_factory=list)
    branches: list[str] = field(default_factory=list)  # per decision: map / plan / memory / veto / policy (cmg.BRANCHES)
    optimal_length: int = 0  # the exact expert's path length for this task, done included
    nodes: list[int] = field(default_factory=list)  # per decision: the CMG node the robot was placed at (-1: no CMG)
    actions: list[str] = field(default_factory=list)  # per decision: the action taken


def spl(r: TaskResult) -> float:
    if not r.success or r.optimal_length <= 0:
        return 0.0
    return r.optimal_length / max(r.path_length, r.optimal_length)


def metrics(results: list[TaskResult]) -> dict:
    ok = [r for r in results if r.success]
    pl = sum(r.path_length for r in ok)
    return {
        "sr": len(ok) / len(results) if results else float("nan"),
        "spl": float(np.mean([spl(r) for r in results])) if results else float("nan"),
        "apl": pl / len(ok) if ok else float("nan"),
        "adt": sum(r.decision_time for r in ok) / pl if pl else float("nan"),
        "tasks": len(results),
        "successes": len(ok),
        "failures": dict(Counter(r.failure for r in results if not r.success)),
        "path_length_bins": {f"{a}-{b}" if b < 10**9 else f"{a}+": sum(a <= r.path_length <= b for r in ok) for a, b in PL_BINS},
        "memory_share": _memory_share(results),
        "branch_share": _branch_share(results),
        "memory_hit_rate_by_task_index": _hit_rate_by_index(results),
        "tasks_with_veto": sum("veto" in r.branches for r in results),
        **_quarters(results),
    }


def _memory_share(results: list[TaskResult]) -> float:
    """Steps decided by the memory (a CMG plan or a remembered action) / all steps."""
    steps = [b for r in results for b in r.branches]
    return sum(b != "policy" for b in steps) / len(steps) if steps else 0.0


def _branch_share(results: list[TaskResult]) -> dict[str, float]:
    """Share of all decisions taken by each branch of the memory (policy alone: all "policy")."""
    steps = Counter(b for r in results for b in r.branches)
    total = sum(steps.values())
    return {b: steps.get(b, 0) / total if total else 0.0 for b in BRANCHES}


def _quarters(results: list[TaskResult]) -> dict[str, float]:
    """SR over the first and the last quarter of each scan's task sequence, pooled over scans: whether
    the robot got better at its home as it worked there."""
    length = Counter(r.scene for r in results)
    first = [r.success for r in results if r.index < length[r.scene] / 4]
    last = [r.success for r in results if r.index >= 3 * length[r.scene] / 4]
    return {"sr_first_quarter": float(np.mean(first)) if first else float("nan"), "sr_last_quarter": float(np.mean(last)) if last else float("nan")}


def learning_curve(results: list[TaskResult], window: int | None = None) -> dict[str, dict[str, list[float]]]:
    """Per scan, SR and APL (of the successes) in consecutive windows of its task sequence (the
    long-term learning curve); `window` defaults to a twentieth of the sequence (at least 5 tasks)."""
    curves = {}
    for scene in dict.fromkeys(r.scene for r in results):
        seq = sorted((r for r in results if r.scene == scene), key=lambda r: r.index)
        w = window or max(5, len(seq) // 20)
        chunks = [seq[i : i + w] for i in range(0, len(seq), w)]
        curves[scene] = {
            "task_index": [c[0].index + len(c) / 2 for c in chunks],
            "sr": [float(np.mean([r.success for r in c])) for c in chunks],
            "apl": [float(np.mean([r.path_length for r in c if r.success])) if any(r.success for r in c) else float("nan") for c in chunks],
        }
    return curves


def _hit_rate_by_index(results: list[TaskResult]) -> list[float]:
    """Per task index within a scan, the share of decisions the memory made (over all scans)."""
    by: dict[int, list[str]] = {}
    for r in results:
        by.setdefault(r.index, []).extend(r.branches)
    return [round(sum(b != "policy" for b in by[i]) / len(by[i]), 4) if by[i] else 0.0 for i in sorted(by)]


ALL_TASKS = "all"


def sequence_order(n_tasks: int, scan: str, n: int | str, seed: int) -> np.ndarray:
    """Indexes into a scan's task list of its seeded sequence of `n` tasks (with repeats only if needed);
    `n = "all"`: every task once, in a seeded order."""
    rng = np.random.default_rng([seed, scan_seed(scan)])
    if n == ALL_TASKS:
        return rng.permutation(n_tasks)
    return rng.choice(n_tasks, size=int(n), replace=int(n) > n_tasks)


def in_task_order(outcomes: str, scan: str, seed: int) -> str:
    """A sequence of every task's outcomes (one character per task, in the order task seed `seed` ran them:
    `sequence_order(..., "all", seed)`) put back in the order of the scan's task list, so that runs of
    different task seeds compare task by task."""
    order = sequence_order(len(outcomes), scan, ALL_TASKS, seed)
    back = [""] * len(order)
    for pos, task in enumerate(order.tolist()):
        back[task] = outcomes[pos]
    return "".join(back)


def task_sequence(env: AODEnv, n: int | str, seed: int) -> list:
    """The seeded sequence of `n` tasks of the env's current scan (`sequence_order`)."""
    tasks = env.task_list
    return [tasks[i] for i in sequence_order(len(tasks), env.scene.name, n, seed)]


def sampling_seeded(scan_paths: Iterable[Path | str], seed: int) -> Iterator[Path | str]:
    """The scans of an evaluation, each with torch's RNG seeded for it from the task seed: a policy that samples its
    action (`action_selection=sample`) draws from that RNG, so an evaluation repeats. The draws come from a fork of
    the RNG, so the caller's stream (a training that validates between its updates) is as it was afterwards."""
    import torch

    with torch.random.fork_rng(devices=[]):
        for scan in scan_paths:
            torch.manual_seed(scan_seed(f"{Path(scan).name}|sampling|{seed}"))
            yield scan


def run_long_term(
    agent: Agent, scan_paths: list[Path], *, tasks_per_scene: int | str = 50, seed: int = 0, resolution: tuple[int, int] = (160, 90),
    max_steps: int = 100, goal_distance: float = 1.0, progress: bool = True, envs: dict[str, AODEnv] | None = None,
    image_features: dict[str, np.ndarray] | None = None,
) -> tuple[dict, list[TaskResult]]:  # fmt: skip
    """Each scan's task sequence, in order (see the module docstring). `envs`: a cache of the scans' envs
    kept by the caller across calls (validation during training evaluates the same scans again and
    again); `image_features`: per scan, a frozen encoder's per-image features, handed to a policy that
    reads them in place of running its encoder on the pixels."""
    results: list[TaskResult] = []
    per_scan = {}
    bar = tqdm(total=None if tasks_per_scene == ALL_TASKS else tasks_per_scene * len(scan_paths), desc=f"eval {agent.name}", unit="task",
               disable=not progress)  # fmt: skip
    for scan in sampling_seeded(scan_paths, seed):
        key = f"{Path(scan).resolve()}|{resolution}|{max_steps}|{goal_distance}"
        env = envs.get(key) if envs is not None else None
        if env is None:
            feats = None if image_features is None else {Path(scan).name: image_features[Path(scan).name]}
            env = AODEnv([scan], resolution=resolution, max_steps=max_steps, goal_distance=goal_distance, image_features=feats)
            if envs is not None:
                envs[key] = env
        env.reset(seed=seed)  # loads the scan; the tasks below are set explicitly
        agent.reset_scan(env)
        planner = ExpertPlanner(env.scene_tasks)
        scan_results = []
        for k, task in enumerate(task_sequence(env, tasks_per_scene, seed)):
            obs, info = env.reset(options={"scene": task.scene, "start": task.start, "target": task.target})
            agent.reset_task(env)
            path = [info["image"]]
            branches, nodes, actions = [], [], []
            dt = 0.0
            while True:
                t0 = time.perf_counter()
                a = agent.act(obs, env)
                dt += time.perf_counter() - t0
                branches.append(getattr(agent, "last_branch", "policy"))
                nodes.append(getattr(agent, "node", -1))
                actions.append(ACTIONS[int(a)])
                obs, _, term, trunc, info = env.step(a)
                path.append(info["image"])
                if term or trunc:
                    break
            if hasattr(agent, "end_task"):
                agent.end_task(env, info, obs)  # memory is written here, after the task (with the observation it ended on)
            optimal = len(planner.optimal(env.scene.index[task.start], env.target_id))  # states = moves + done
            r = TaskResult(task.scene, k, task.start, task.target, bool(info["is_success"]), info["failure"], info["steps"], dt, path, branches, optimal, nodes,
                           actions)  # fmt: skip
            scan_results.append(r)
            bar.update(1)
            bar.set_postfix(sr=f"{np.mean([x.success for x in results + scan_results]):.2f}")
        per_scan[env.scene.name] = metrics(scan_results)
        results += scan_results
    bar.close()
    # "scans" says where `aod show episode` finds the scans of this run again.
    summary = {"policy": agent.name, **metrics(results), "per_scan": per_scan, "tasks_per_scene": tasks_per_scene, "seed": seed,
               "scans": {Path(p).name: str(p) for p in scan_paths}}  # fmt: skip
    return summary, results


def _fmt(x: float, nd: int = 3) -> str:
    return "-" if x != x else f"{x:.{nd}f}"


def markdown_table(summary: dict) -> str:
    rows = ["| scan | tasks | SR | SPL | APL | ADT (s) |", "|---|---|---|---|---|---|"]
    for name, m in summary["per_scan"].items():
        rows.append(f"| {name} | {m['tasks']} | {_fmt(m['sr'])} | {_fmt(m['spl'])} | {_fmt(m['apl'])} | {_fmt(m.get('adt', float('nan')), 6)} |")
    adt = summary.get("adt", float("nan"))  # a batched evaluation measures no single decision's time
    rows.append(f"| **all** | {summary['tasks']} | {_fmt(summary['sr'])} | {_fmt(summary['spl'])} | {_fmt(summary['apl'])} | {_fmt(adt, 6)} |")
    share = summary["branch_share"]
    rows.append(f"\nmemory share (steps decided by the CMG): {summary['memory_share']:.3f} "
                f"(map plan {share['map']:.3f}, plan {share['plan']:.3f}, remembered action {share['memory']:.3f}, veto {share['veto']:.3f}, "
                f"policy {share['policy']:.3f})")  # fmt: skip
    rows.append(f"SR over the first / last quarter of each task sequence: {_fmt(summary['sr_first_quarter'])} / {_fmt(summary['sr_last_quarter'])}")
    return "\n".join(rows) + "\n"


def write_results(out: str | Path, summary: dict, results: list[TaskResult]) -> Path:
    """results.json, results.md, tasks.jsonl, the path-length plot (the paper's Fig. 8) and the
    long-term learning curve (SR and APL along each scan's task sequence)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "results.json", summary, indent=2)
    (out / "results.md").write_text(f"# {summary['policy']}\n\n" + markdown_table(summary) + f"\nfailures: {summary['failures']}\n")
    with (out / "tasks.jsonl").open("w") as fh:
        for r in results:
            fh.write(json.dumps(asdict(r)) + "\n")
    bins = summary["path_length_bins"]
    total = max(1, summary["successes"])
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.bar(list(bins), [v / total for v in bins.values()], color="tab:blue")
    ax.set_xlabel("path length of successful tasks (steps)")
    ax.set_ylabel("share of successful tasks")
    ax.set_title(f"{summary['policy']}: SR {_fmt(summary['sr'])}, APL {_fmt(summary['apl'])}")
    fig.savefig(out / "path_lengths.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    curves = learning_curve(results)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.5))
    for scene, c in curves.items():
        axes[0].plot(c["task_index"], c["sr"], "-", lw=1.5, label=scene)
        axes[1].plot(c["task_index"], c["apl"], "-", lw=1.5, label=scene)
    axes[0].set_ylabel("SR (per window of tasks)")
    axes[0].set_ylim(0, 1.02)
    axes[1].set_ylabel("APL of the successes")
    for ax in axes:
        ax.set_xlabel("task index within a scan")
    axes[0].legend(fontsize=7)
    fig.suptitle(f"{summary['policy']}: SR {_fmt(summary['sr_first_quarter'])} over the first quarter, {_fmt(summary['sr_last_quarter'])} over the last")
    fig.savefig(out / "learning_curve.png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    hits = summary["memory_hit_rate_by_task_index"]
    if any(hits):
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(range(1, len(hits) + 1), hits, "o", ms=2, alpha=0.5, label="per task index")
        w = max(1, len(hits) // 20)  # a rolling mean shows the trend through the per-task noise
        smooth = np.convolve(hits, np.ones(w) / w, mode="valid")
        ax.plot(np.arange(len(smooth)) + (w + 1) / 2, smooth, "-", lw=2, label=f"rolling mean ({w})")
        ax.legend(fontsize=7)
        ax.set_xlabel("task index within a scan")
        ax.set_ylabel("decisions made by memory")
        ax.set_ylim(0, 1)
        ax.set_title(f"{summary['policy']}: memory share {summary['memory_share']:.3f}")
        fig.savefig(out / "memory_hit_rate.png", dpi=110, bbox_inches="tight")
        plt.close(fig)
    return out / "results.json"
