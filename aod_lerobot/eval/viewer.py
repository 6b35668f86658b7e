"""One evaluated task drawn for people, as the paper's Figs. 9 and 14: its first-person frames with the
target's box, its path on the top-down map, and which branch of Algorithm 1 decided each step (the
policy, a plan to a remembered end state, a remembered action), with the CMG node of each decision.

    aod show episode --tasks RUN/tasks.jsonl --index N --out FILE.png   # the map and a strip of frames
    aod show episode --tasks RUN/tasks.jsonl --index N --out FILE.gif   # one frame per step
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from aod_lerobot.atomic import atomic_path
from aod_lerobot.avdb.scene import MOVES, Scene, find_scans, load_scene
from aod_lerobot.avdb.viz import annotated_view, plot_map
from aod_lerobot.errors import AODInputError

BRANCH_COLOURS = {"policy": "tab:blue", "plan": "tab:green", "memory": "tab:orange", "map": "tab:purple", "veto": "tab:red"}
REQUIRED = ("scene", "start", "target", "success", "failure", "path", "branches")
STRIP = 8  # frames in the PNG's strip: the first, the last and evenly spaced ones between


def read_task(tasks_file: Path, index: int) -> dict:
    """The record on line `index` (0-based) of an evaluation's `tasks.jsonl`, checked."""
    if not Path(tasks_file).is_file():
        hint = f" (the file is {Path(tasks_file) / 'tasks.jsonl'})" if (Path(tasks_file) / "tasks.jsonl").is_file() else ""
        raise AODInputError(f"--tasks {tasks_file}: not a file; pass an aod eval run's tasks.jsonl{hint}")
    lines = Path(tasks_file).read_text().splitlines()
    if not 0 <= index < len(lines):
        raise AODInputError(f"{tasks_file}: has {len(lines)} tasks (lines), no index {index}")
    try:
        rec = json.loads(lines[index])
    except json.JSONDecodeError as exc:
        raise AODInputError(f"{tasks_file}, line {index + 1}: not a JSON record ({exc.msg})") from exc
    missing = [f for f in REQUIRED if f not in rec]
    if missing:
        raise AODInputError(f"{tasks_file}, line {index + 1}: lacks the field(s) {', '.join(missing)} of an aod eval task record")
    if len(rec["path"]) != len(rec["branches"]) + 1:
        raise AODInputError(f"{tasks_file}, line {index + 1}: field 'path' has {len(rec['path'])} states for {len(rec['branches'])} decisions")
    return rec


def scan_of(tasks_file: Path, name: str, scenes: Path | None) -> Path:
    """The scan a task ran on: under `scenes` when given, else where the run's results.json says."""
    if scenes is not None:
        found = {p.name: p for p in find_scans(scenes)}
        where = str(scenes)
    else:
        results = Path(tasks_file).parent / "results.json"
        found = {k: Path(v) for k, v in json.loads(results.read_text()).get("scans", {}).items()} if results.is_file() else {}
        where = f"{results} (pass --scenes DIR)"
    if name not in found:
        raise AODInputError(f"{tasks_file}: the task's scan {name!r} is not found in {where}")
    return found[name]


def step_actions(scene: Scene, rec: dict) -> list[str]:
    """The action of each decision: recorded by `aod eval`, else read off the path (older records)."""
    if rec.get("actions"):
        return list(rec["actions"])
    out = []
    path = rec["path"]
    for k, (u, v) in enumerate(zip(path[:-1], path[1:], strict=True)):
        moves = np.nonzero(scene.pointers[scene.index[u]] == scene.index[v])[0]
        last = k == len(path) - 2
        out.append(MOVES[moves[0]] if u != v and len(moves) else ("collision" if last and rec["failure"] == "collision" else "done"))
    return out


def draw_episode(rec: dict, scene: Scene, out: str | Path) -> Path:
    """`out` ending in .png: the map and a strip of frames; .gif: the map and the view, step by step."""
    out = Path(out)
    if out.suffix.lower() not in (".png", ".gif"):
        raise AODInputError(f"{out}: the episode viewer writes .png or .gif")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    actions = step_actions(scene, rec)
    target = scene.instance_map.get(rec["target"])
    n = len(rec["path"])
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".png":
        # The state after `done` (or a collision) is the one it was decided in: not shown twice.
        last = n - 1 if rec["path"][-1] != rec["path"][-2] else n - 2
        shown = sorted({round(x) for x in np.linspace(0, last, min(STRIP, last + 1))})
        fig = plt.figure(figsize=(15, 5))
        grid = fig.add_gridspec(2, 5, width_ratios=[2.2, 1, 1, 1, 1])
        _map_panel(fig.add_subplot(grid[:, 0]), scene, rec, n - 1)
        for slot, t in enumerate(shown[:STRIP]):
            _frame_panel(fig.add_subplot(grid[slot // 4, 1 + slot % 4]), scene, rec, actions, target, t)
        fig.suptitle(_title(rec), fontsize=10)
        fig.savefig(out, dpi=100, bbox_inches="tight")
        plt.close(fig)
        return out
    from PIL import Image

    frames = []
    for t in range(n):
        fig = plt.figure(figsize=(11, 5))
        grid = fig.add_gridspec(1, 2, width_ratios=[1.2, 1])
        _map_panel(fig.add_subplot(grid[0, 0]), scene, rec, t)
        _frame_panel(fig.add_subplot(grid[0, 1]), scene, rec, actions, target, t)
        fig.suptitle(_title(rec), fontsize=10)
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=80)
        plt.close(fig)
        frames.append(Image.open(io.BytesIO(buf.getvalue())).convert("P", palette=Image.Palette.ADAPTIVE))
    with atomic_path(out) as tmp:
        frames[0].save(tmp, format="GIF", save_all=True, append_images=frames[1:], duration=700, loop=0)
    return out


def _title(rec: dict) -> str:
    outcome = "success" if rec["success"] else f"failure: {rec['failure']}"
    optimal = f", exact expert {rec['optimal_length']}" if rec.get("optimal_length") else ""
    return f"{rec['scene']} task {rec.get('index', '?')}: find {rec['target']} — {outcome}, {len(rec['branches'])} steps{optimal}"


def _map_panel(ax: object, scene: Scene, rec: dict, upto: int) -> None:
    """The path up to state `upto`, each move coloured by the branch that decided it."""
    plot_map(scene, ax)
    path, branches, nodes = rec["path"], rec["branches"], rec.get("nodes") or []
    xy = np.array([scene.poses[scene.index[p], :2] for p in path])
    for k in range(min(upto, len(branches))):
        ax.plot(xy[k : k + 2, 0], xy[k : k + 2, 1], "-", color=BRANCH_COLOURS.get(branches[k], "k"), lw=2.5, zorder=5)
    for k in range(min(upto + 1, len(branches))):
        ax.scatter(*xy[k], s=30, color=BRANCH_COLOURS.get(branches[k], "k"), edgecolors="k", linewidths=0.5, zorder=6)
        if k < len(nodes) and nodes[k] >= 0:
            ax.annotate(str(nodes[k]), xy[k], fontsize=6, xytext=(3, -8), textcoords="offset points", zorder=7)
    x, y, beta = scene.poses[scene.index[path[upto]]]
    ax.annotate("", (x + 0.25 * np.cos(beta), y + 0.25 * np.sin(beta)), (x, y), arrowprops={"arrowstyle": "->", "color": "k", "lw": 1.5}, zorder=8)
    ax.scatter(*xy[0], marker="s", s=60, color="k", zorder=7, label="start")
    for branch, colour in BRANCH_COLOURS.items():
        ax.plot([], [], "-", color=colour, lw=2.5, label=f"decided by {branch}")
    ax.legend(loc="upper right", fontsize=6)
    ax.set_title("path on the map (numbers: CMG node of each decision)", fontsize=8)


def _frame_panel(ax: object, scene: Scene, rec: dict, actions: list[str], target: int | None, t: int) -> None:
    """State `t` as the robot saw it, with the target's box, and the decision taken there."""
    ax.imshow(annotated_view(scene, rec["path"][t], target if target is not None else -1))
    ax.set_xticks([])
    ax.set_yticks([])
    if t < len(actions):
        branch = rec["branches"][t]
        ax.set_title(f"t={t}: {actions[t]} ({branch})", fontsize=8, color=BRANCH_COLOURS.get(branch, "k"))
    else:
        ax.set_title(f"t={t}: end", fontsize=8)


def show_episode(tasks_file: Path, index: int, out: Path, scenes: Path | None = None) -> Path:
    rec = read_task(tasks_file, index)
    scene = load_scene(scan_of(tasks_file, rec["scene"], scenes))
    unknown = [p for p in rec["path"] if p not in scene.index]
    if unknown:
        raise AODInputError(f"{tasks_file}, line {index + 1}: field 'path' has {unknown[0]!r}, not an image of {scene.root}")
    return draw_episode(rec, scene, out)
