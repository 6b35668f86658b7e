"""Can the lifelong memory carry what it learned at one place to another (issue 27)? Two rules that key the
memory on the target's box instead of the node, each tried on top of the whole lifelong memory:

- `box vetoes`: an action that failed for the target at *any* node with the box looking as it does now
  (IoU > u_th) is vetoed here too, for the failures the box explains (`done` too far: the box's size says
  the distance; the move that lost the target: its position and size say where the target stands
  relative to the camera); a success remembered with such a box and the same action speaks against it.
- `box reuse`: at a node the memory holds nothing for, the action that successful tasks took with such a
  box elsewhere (IoU > u_th, the same action in at least 3/4 of those steps) is put first among the
  policy's scores.

The lifelong memory leaves about half of its last-quarter failures on the first decision at a start never
stood on for that target (BENCHMARKS.md, "The lifelong memory"): these rules are what a memory could say
there. Both are ablations kept in this script (patched onto `cmg.algorithm.MemoryDecisions`), not part of
the library: they do not help (BENCHMARKS.md).

    .venv/bin/python benchmarks/bench_memory_across_places.py --policy BC/0=runs/main1/bc/checkpoints/last/pretrained_model \\
        [--rules "box vetoes" "box reuse"] [--u-th 0.5 0.7] [--parts ke ue] [--out docs/lifelong/across_places.json]

Each cell runs every task of the main job's test scans (task seed 0: the sequences of `docs/lifelong/cells/`,
whose `lifelong` cells are the reference).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from common import demo_scans, keep_json, mean_std

from aod_lerobot.avdb.scene import ACTIONS, DONE
from aod_lerobot.cmg import algorithm
from aod_lerobot.cmg.graph import ContextualizedMemoryGraph
from aod_lerobot.eval import run_long_term
from aod_lerobot.eval.agents import make_eval_agent

RULES = ("box vetoes", "box reuse")
# What the box explains wherever the robot stands; a collision or a loop belongs to the place.
GEOMETRIC = ("done_too_far", "target_lost")


def ious(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    ix = np.clip(np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0]), 0.0, None)
    iy = np.clip(np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1]), 0.0, None)
    inter = ix * iy
    union = (box[2] - box[0]) * (box[3] - box[1]) + (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def _rows(pairs: list[tuple[tuple[float, ...], int]]) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray([p[0] for p in pairs], dtype=np.float64).reshape(-1, 4), np.asarray([p[1] for p in pairs], dtype=np.int64)


def successes(cmg: ContextualizedMemoryGraph, target: int) -> tuple[np.ndarray, np.ndarray]:
    return _rows([(m.box, m.action) for per in cmg.memory.values() if (m := per.get(target)) is not None])


def box_vetoes(cmg: ContextualizedMemoryGraph, target: int, box: tuple[float, ...] | None, u_th: float) -> set[int]:
    if box is None:
        return set()
    fails = _rows([(f.box, a) for per in cmg.failures.values() for a, f in per.get(target, {}).items() if f.box is not None and f.kind in GEOMETRIC])
    b = np.asarray(box, dtype=np.float64)
    failed = {int(a) for a in fails[1][ious(b, fails[0]) > u_th]}
    wins = successes(cmg, target)
    return failed - {int(a) for a in wins[1][ious(b, wins[0]) > u_th]}


def install(rule: str, u_th: float, counts: dict[str, int]) -> None:
    """Patch `rule` onto every memory of this process."""
    if rule == "box vetoes":
        place_vetoed = ContextualizedMemoryGraph.vetoed

        def vetoed(self: ContextualizedMemoryGraph, node: int, target: int, box: tuple | None, threshold: float) -> set[int]:
            here = place_vetoed(self, node, target, box, threshold)
            more = box_vetoes(self, target, box, u_th) - here
            counts["fired"] += bool(more)
            return here | more

        ContextualizedMemoryGraph.vetoed = vetoed
        return
    decide = algorithm.MemoryDecisions.decide

    def reusing(self: algorithm.MemoryDecisions, feasible_mask: np.ndarray, policy: algorithm.PolicyDecision) -> tuple[int, str]:
        cmg, target, box = self.memory.cmg, self.memory.target, self.memory.box
        if box is None or self.plan or cmg.remembered(self.memory.node, target) is not None:
            return decide(self, feasible_mask, policy)
        boxes, actions = successes(cmg, target)
        agree = actions[ious(np.asarray(box, dtype=np.float64), boxes) > u_th]
        if not len(agree):
            return decide(self, feasible_mask, policy)
        votes = np.bincount(agree, minlength=len(ACTIONS))
        a = int(np.argmax(votes))
        if votes[a] < 0.75 * len(agree) or not (a == DONE or feasible_mask[a] > 0.5):
            return decide(self, feasible_mask, policy)

        def first(a: int = a) -> tuple[int, np.ndarray | None]:
            _, scores = policy()
            counts["fired"] += 1
            scores = np.zeros(len(ACTIONS)) if scores is None else np.asarray(scores, dtype=np.float64).copy()
            scores[a] = scores.max() + 1.0  # first; a veto still falls back to the policy's own order
            return a, scores

        return decide(self, feasible_mask, first)

    algorithm.MemoryDecisions.decide = reusing


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demo", type=Path, default=Path("runs/main1"))
    ap.add_argument("--policy", action="append", default=[], help="LEARNER/SEED=SPEC")
    ap.add_argument("--rules", nargs="+", default=list(RULES), choices=RULES)
    ap.add_argument("--u-th", type=float, nargs="+", default=[0.5])
    ap.add_argument("--parts", nargs="+", default=["ke", "ue"], choices=["ke", "ue"])
    ap.add_argument("--reference", type=Path, default=Path("docs/lifelong/cells"), help="the lifelong memory's kept cells")
    ap.add_argument("--out", type=Path, default=Path("docs/lifelong/across_places.json"))
    ap.add_argument("--table", action="store_true")
    args = ap.parse_args()
    results = json.loads(args.out.read_text()) if args.out.is_file() else {}
    ke, ue, _ = demo_scans(args.demo)
    for item in [] if args.table else args.policy:
        name, spec = item.split("=", 1)
        for rule in args.rules:
            for u_th in args.u_th:
                for part in args.parts:
                    key = f"{name}|{rule}|{u_th}|{part}"
                    if key in results:
                        continue
                    # One process per cell would be cleaner; patches stack, so each cell restores the originals.
                    saved = (ContextualizedMemoryGraph.vetoed, algorithm.MemoryDecisions.decide)
                    counts = {"fired": 0}
                    install(rule, u_th, counts)
                    try:
                        agent, res = make_eval_agent(spec, 0, memory=True, mode="lifelong")
                        t0 = time.perf_counter()
                        s, _ = run_long_term(agent, ke if part == "ke" else ue, tasks_per_scene="all", seed=0, resolution=res, progress=False)
                    finally:
                        ContextualizedMemoryGraph.vetoed, algorithm.MemoryDecisions.decide = saved
                    results[key] = {k: s[k] for k in ("sr", "spl", "apl", "tasks", "failures", "sr_first_quarter", "sr_last_quarter")} | {
                        "fired": counts["fired"], "seconds": time.perf_counter() - t0}  # fmt: skip
                    keep_json(args.out, results, indent=1)
                    print(f"{key}: SR {s['sr']:.3f}, last quarter {s['sr_last_quarter']:.3f}, fired {counts['fired']}", flush=True)
    print(table(results, args.reference))


def table(results: dict, reference: Path) -> str:
    """Per rule and u_th: SR and last-quarter SR pooled over KE and UE by task count, mean ± std over seeds, beside the
    lifelong memory's own cells for the same learners and seeds."""

    def pooled(cells: list[dict], key: str) -> float:
        n = [c["tasks"] for c in cells]
        return float(np.average([c[key] for c in cells], weights=n))

    groups: dict[tuple[str, str, str], dict[str, list[dict]]] = {}
    for key, r in results.items():
        name, rule, u_th, part = key.split("|")
        learner, seed = name.split("/", 1)
        groups.setdefault((learner, rule, u_th), {}).setdefault(seed, []).append(r)
    lines = ["| learner | rule | u_th | seeds | SR: lifelong memory → + rule | last quarter: lifelong → + rule | fired |", "|---|---|---|---|---|---|---|"]
    for (learner, rule, u_th), seeds in sorted(groups.items()):
        full = {s: c for s, c in seeds.items() if len(c) == 2}
        if not full:  # a probe on one part only (a threshold tried on UE): its cells are in the JSON, not the table
            continue
        ref = {s: [json.loads((reference / f"{learner}_s{s}__lifelong__{p}.json").read_text()) for p in ("ke", "ue")] for s in full}
        sr, last = ([f"{mean_std([pooled(ref[s], k) for s in full])} → {mean_std([pooled(c, k) for c in full.values()])}"] for k in ("sr", "sr_last_quarter"))
        lines.append(f"| {learner} | {rule} | {u_th} | {len(full)} | {sr[0]} | {last[0]} | {sum(r['fired'] for c in full.values() for r in c)} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
