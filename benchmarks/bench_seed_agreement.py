"""Do training seeds fail on the same tasks? From kept study records alone (no evaluation runs): for each
study's row, the share of test tasks failed by 0, 1, ... k of its seeds, against what independent failures
and fully shared ones would give (`eval.analysis.seed_agreement`).

    .venv/bin/python benchmarks/bench_seed_agreement.py --rows "many_homes_4=BC with depth" \
        "many_homes_4=BC with depth, 8,000 steps" "many_homes_16=BC with depth" --out docs/generalisation/seed_agreement.json

A failure every seed shares is the inputs' or the data's (what no training of this recipe learns); one that a
single seed makes is that training's own (its initialisation, its data order, where it stopped).

`--ensemble STUDY=ROW` also evaluates the seeds' policies together (each decision the argmax of their mean
action probabilities) on every task of the test scans: what combining the trainings gives in fact, beside
the task-wise majority of their outcomes, which no policy can act on. It reads the checkpoints from the
study's work folder (`runs/reproduce/STUDY/seedN/<row>/checkpoints/last/pretrained_model`).

`--where STUDY=ROW` says what the tasks every seed fails have in common, from the per-task files the
study's evaluations left in its work folder (`seedN/eval/<row>/ue/tasks.jsonl`): their optimal length, how
they fail, at which step, and for those lost at the first move whether that move was among the exact
expert's optimal ones and whether it kept the target in view.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from aod_lerobot.atomic import write_text
from aod_lerobot.eval.agents import LeRobotAgent
from aod_lerobot.eval.analysis import seed_agreement
from aod_lerobot.eval.batched import run_batched
from aod_lerobot.eval.harness import ALL_TASKS, in_task_order
from aod_lerobot.reproduce.profile import plan_file
from aod_lerobot.reproduce.steps import CHECKPOINT, scans_of, slug
from aod_lerobot.reproduce.study import load_study


class EnsembleAgent(LeRobotAgent):
    """Saved `aod_bc` policies deciding together: the argmax of their mean action probabilities. Each runs
    its own encoder on the pixels (no per-image feature table: the members' encoders differ)."""

    def __init__(self, paths: list[Path]) -> None:
        self.members = [LeRobotAgent(p) for p in paths]
        first = self.members[0]
        self._setup(first.policy, first.pre, first.post, f"ensemble of {len(paths)}")

    def encode_images(self, pixels: np.ndarray, task: str, batch_size: int = 256) -> None:
        return None

    def act_batch(self, pixels: np.ndarray, agent_pos: np.ndarray, tasks: list[str], view_features: np.ndarray | None = None) -> np.ndarray:
        with torch.inference_mode():
            p = sum(m.policy.action_scores(m.stacked(pixels, agent_pos, tasks)).softmax(-1) for m in self.members)
        return np.asarray(p.argmax(-1).cpu(), dtype=np.int64)


def evaluate_ensemble(study_name: str, row: str, seeds: list[int], work: Path) -> dict:
    study = load_study(plan_file(study_name))
    out = work / study_name
    agent = EnsembleAgent([out / f"seed{x}" / slug(row) / CHECKPOINT for x in seeds])
    res = {}
    for part in ("ke", "ue"):
        summary, _ = run_batched(agent, scans_of(out, study, part), tasks_per_scene="all", seed=0, resolution=study.resolution, progress=True)
        res[part] = {"sr": summary["sr"], "tasks": summary["tasks"], "failures": summary["failures"]}
    return res


def kept_outcomes(keep: Path, row: str, part: str) -> dict[int, dict[str, str]]:
    """Per seed kept under `keep/steps/seedN/eval/<row>/<part>.json`, per scan its tasks' outcomes in the
    order of the scan's task list: a record keeps them in its sequence's order, which its task seed shuffled
    (`eval.harness.in_task_order`), so two seeds' records are aligned task by task here."""
    found = {}
    for path in sorted(keep.glob(f"steps/seed*/eval/{slug(row)}/{part}.json")):
        record = json.loads(path.read_text())
        if record["settings"]["tasks"] != ALL_TASKS:
            raise SystemExit(f"{path}: a sample of {record['settings']['tasks']} tasks per scan; aligning seeds needs every task ('all')")
        seed = int(path.parts[-4].removeprefix("seed"))
        seq = record["result"]["sequence"]
        found[seed] = {scan: in_task_order(s["success"], scan, record["settings"]["seed"]) for scan, s in seq.items()}
    return found


def shared_failures(study_name: str, row: str, seeds: list[int], work: Path, part: str = "ue") -> dict:
    """Tasks grouped by how many of the seeds failed them (`none`, `some`, `all`), from the seeds' per-task files."""
    from collections import Counter

    from aod_lerobot.avdb.scene import ACTIONS, load_scene
    from aod_lerobot.avdb.tasks import SceneTasks
    from aod_lerobot.expert.information import optimal_actions
    from aod_lerobot.expert.strategies import ExpertPlanner

    out = work / study_name
    per: dict[tuple, list[dict]] = {}
    for x in seeds:
        for line in (out / f"seed{x}" / "eval" / slug(row) / part / "tasks.jsonl").read_text().splitlines():
            d = json.loads(line)
            per.setdefault((d["scene"], d["start"], d["target"]), []).append(d)
    scans: dict[str, tuple] = {}
    groups: dict[str, list[list[dict]]] = {"none": [], "some": [], "all": []}
    for v in per.values():
        failed = sum(not d["success"] for d in v)
        groups["none" if failed == 0 else "all" if failed == len(seeds) else "some"].append(v)
    summary = {}
    for name, tasks in groups.items():
        fails = [d for v in tasks for d in v if not d["success"]]
        summary[name] = {
            "tasks": len(tasks),
            "mean_optimal_length": sum(v[0]["optimal_length"] for v in tasks) / max(1, len(tasks)),
            "failures": dict(Counter(d["failure"] for d in fails).most_common()),
            "failed_at_first_move": sum(len(d["actions"]) == 1 for d in fails) / max(1, len(fails)),
        }
    first = Counter()
    for v in groups["all"]:
        if not all(len(d["actions"]) == 1 and d["failure"] == "target_lost" for d in v):
            continue
        scene, start, target = v[0]["scene"], v[0]["start"], v[0]["target"]
        if scene not in scans:
            sc = load_scene(out / "scenes" / scene)
            tasks = SceneTasks(sc)
            scans[scene] = (sc, tasks, ExpertPlanner(tasks), {})
        sc, tasks, planner, opt = scans[scene]
        tid = sc.instance_map[target]
        if tid not in opt:
            opt[tid] = optimal_actions(planner, tid)
        i = sc.index[start]
        moves = {d["actions"][0] for d in v}
        same = moves.pop() if len(moves) == 1 else "differs"
        optimal = same != "differs" and bool(opt[tid][i][ACTIONS.index(same)])
        first[(same, "optimal" if optimal else "not optimal")] += 1
    summary["all"]["first_move_losses_by_action"] = {f"{a} ({o})": n for (a, o), n in first.most_common()}
    return summary


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", nargs="+", required=True, metavar="STUDY=ROW")
    ap.add_argument("--parts", nargs="+", default=["ke", "ue"])
    ap.add_argument("--kept", type=Path, default=Path("docs/reproduction"))
    ap.add_argument("--out", type=Path, default=None, help="write the figures as JSON here")
    ap.add_argument("--ensemble", nargs="*", default=[], metavar="STUDY=ROW", help="also evaluate these rows' seeds together")
    ap.add_argument("--where", nargs="*", default=[], metavar="STUDY=ROW", help="what the tasks every seed fails have in common (UE)")
    ap.add_argument("--work", type=Path, default=Path("runs/reproduce"), help="where the studies ran (their checkpoints, per-task files)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    results = []
    print("| study: row | part | seeds | tasks | SR per seed | failed by 0 / 1 / 2 / 3 seeds | all seeds fail: seen / if independent / if shared "
          "| task-wise majority SR |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for spec in args.rows:
        study, _, row = spec.partition("=")
        for part in args.parts:
            per_seed = kept_outcomes(args.kept / study, row, part)
            if len(per_seed) < 2:
                print(f"| {study}: {row} | {part} | {len(per_seed)} | - | (needs two seeds kept) | - | - | - |")
                continue
            a = seed_agreement([per_seed[s] for s in sorted(per_seed)])
            results.append({"study": study, "row": row, "part": part, "seeds": sorted(per_seed), **a})
            by = " / ".join(f"{a['failed_by'][j]:.3f}" for j in range(a["seeds"] + 1))
            sr = ", ".join(f"{x:.3f}" for x in a["sr_per_seed"])
            fail_all = f"{a['failed_by'][a['seeds']]:.3f} / {a['failed_by_all_if_independent']:.3f} / {a['failed_by_all_if_shared']:.3f}"
            print(f"| {study}: {row} | {part.upper()} | {a['seeds']} | {a['tasks']:,} | {sr} | {by} | {fail_all} | {a['majority_sr']:.3f} |")
    ensembles = []
    for spec in args.ensemble:
        study, _, row = spec.partition("=")
        seeds = sorted(kept_outcomes(args.kept / study, row, "ke"))
        res = evaluate_ensemble(study, row, seeds, args.work)
        ensembles.append({"study": study, "row": row, "seeds": seeds, **res})
        print(f"ensemble of {study}: {row}, seeds {seeds}: KE {res['ke']['sr']:.3f}, UE {res['ue']['sr']:.3f}")
    where = []
    for spec in args.where:
        study, _, row = spec.partition("=")
        seeds = sorted(kept_outcomes(args.kept / study, row, "ue"))
        w = shared_failures(study, row, seeds, args.work)
        where.append({"study": study, "row": row, "seeds": seeds, "part": "ue", **w})
        print(f"{study}: {row}, UE, seeds {seeds}:")
        for g in ("none", "some", "all"):
            print(f"  failed by {g} of the seeds: {json.dumps(w[g])}")
    if args.out:
        old = json.loads(args.out.read_text()) if args.out.is_file() else {}
        kept = [e for e in old.get("ensembles", []) if (e["study"], e["row"]) not in {(x["study"], x["row"]) for x in ensembles}]
        write_text(
            args.out,
            json.dumps(
                {
                    "command": "benchmarks/bench_seed_agreement.py",
                    "results": results,
                    "ensembles": kept + ensembles,
                    "shared_failures": where or old.get("shared_failures", []),
                },
                indent=1,
            )
            + "\n",
        )


if __name__ == "__main__":
    main()
