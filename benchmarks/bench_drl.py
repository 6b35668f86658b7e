"""The deep-RL baselines of Table III, Fig. 7 and Table IV (issue 10), 3 training seeds.

    .venv/bin/python benchmarks/bench_drl.py [--demo runs/demo] [--gail runs/bench_gail] [--out runs/bench_drl] [--seeds 0 1 2] [--steps 150]

Needs the main job's scans (`bash scripts/main.sh`) and, for the imitation rows, bench_gail.py's
results. Every deep-RL method gets the same environment-frame budget (`--steps` iterations of 128
frames) from scratch, on the same train scans, evaluated by the same harness on the same task
sequences. Writes the all-rows Table III, Fig. 7 (SR on KE and UE of checkpoints along training, per
method, mean and deviation over seeds) and Table IV (FLOPs per decision by torch's FLOP counter,
parameters, peak memory of a decision process, ADT on this CPU, and iterations to convergence).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
from pathlib import Path

from common import aod, demo_scans, evaluate, mean_std

from aod_lerobot.eval.cost import decision_cost
from aod_lerobot.reproduce.rows import DRL

CONVERGED = 0.95  # Min-Epochs: the first checkpoint whose mean KE/UE SR reaches 95% of the run's best


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"))
    ap.add_argument("--gail", type=Path, default=Path("runs/bench_gail"))
    ap.add_argument("--out", type=Path, default=Path("runs/bench_drl"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--tasks-per-scene", type=int, default=50)
    ap.add_argument("--curve-tasks", type=int, default=20)
    args = ap.parse_args()
    demo, out = args.demo, args.out
    out.mkdir(parents=True, exist_ok=True)
    ke, ue, scans_json = demo_scans(demo)
    w, h = json.loads((demo / "lerobot" / "aod_optimal_demo" / "meta" / "aod_lerobot.json").read_text())["resolution"]

    classifier = out / "classifier"
    if not (classifier / "config.json").is_file():
        aod(["train", "classifier", f"--env.scene_dirs={scans_json}", f"--env.scenes_root={demo / 'scenes'}", f"--output_dir={classifier}"])
    cls_scores = json.loads((classifier / "metrics.json").read_text())["accuracy"]
    print("## Instance classifier of the -C rewards\n\n" + " | ".join(f"{k}: {v:.3f}" for k, v in cls_scores.items()) + "\n")

    save_every = max(1, args.steps // 5)
    runs: dict[str, list[dict]] = {m: [] for m in DRL}
    for seed in args.seeds:
        for method, (algo, *flags) in DRL.items():
            run = out / f"{method.lower()}_seed{seed}"
            if not (run / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file():
                shutil.rmtree(run, ignore_errors=True)
                aod(["train", algo, *flags, "--policy.push_to_hub=false", "--policy.device=cpu", f"--env.scene_dirs={scans_json}",
                     f"--env.observation_width={w}", f"--env.observation_height={h}", f"--steps={args.steps}", f"--save_freq={save_every}",
                     "--env_eval_freq=0", f"--seed={seed}", f"--reward.classifier_path={classifier}", f"--output_dir={run}"])  # fmt: skip
            ckpts = sorted(p for p in (run / "checkpoints").iterdir() if p.name != "last")
            curve = []
            for c in ckpts:  # Fig. 7: test SR along training (after training: never used to train or select)
                k = evaluate(str(c / "pretrained_model"), ke, args.curve_tasks, seed=0)
                u = evaluate(str(c / "pretrained_model"), ue, args.curve_tasks, seed=0)
                curve.append((int(c.name), k["sr"], u["sr"]))
            final = ckpts[-1] / "pretrained_model"
            runs[method].append({"ke": evaluate(str(final), ke, args.tasks_per_scene), "ue": evaluate(str(final), ue, args.tasks_per_scene),
                                 "curve": curve, "ckpt": str(final)})  # fmt: skip
            (out / "results.json").write_text(json.dumps(runs, indent=2, default=str))

    # Table III, all rows: Random and Forward here, the imitation rows from bench_gail.py.
    rows: dict[str, list[dict]] = {
        "Random": [{p: evaluate("random", sc, args.tasks_per_scene, seed=s) for p, sc in (("ke", ke), ("ue", ue))} for s in args.seeds],
        "Forward": [{"ke": evaluate("forward", ke, args.tasks_per_scene), "ue": evaluate("forward", ue, args.tasks_per_scene)}],
        **runs,
    }  # fmt: skip
    gail_file = args.gail / "results.json"
    if gail_file.is_file():
        g = json.loads(gail_file.read_text())["seeds"]
        for m in ("BC", "GAIL-AOD", "BC-G", "Ours (GAIL-AOD + CMG)"):
            rows[m] = [g[s][m] for s in g]
    print(f"## Table III, {args.tasks_per_scene} tasks per test scan; deep-RL budget {args.steps} x 128 = {args.steps * 128} env frames from scratch\n")
    print("| method | KE SR | KE APL | KE ADT (ms) | UE SR | UE APL | UE ADT (ms) | avg SR |\n|---|---|---|---|---|---|---|---|")
    for m, rs in rows.items():
        avg = [(r["ke"]["sr"] + r["ue"]["sr"]) / 2 for r in rs]
        cells = [
            f"{mean_std([r[p]['sr'] for r in rs])} | {mean_std([r[p]['apl'] for r in rs], 2)} | {mean_std([1000 * r[p]['adt'] for r in rs], 2)}"
            for p in ("ke", "ue")
        ]
        print(f"| {m} | {cells[0]} | {cells[1]} | {mean_std(avg)} |")

    # Fig. 7: one plot per split.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for part, col in (("KE", 1), ("UE", 2)):
        fig, ax = plt.subplots(figsize=(6.5, 3.8))
        for m, rs in runs.items():
            steps = [c[0] for c in rs[0]["curve"]]
            vals = [[r["curve"][i][col] for r in rs] for i in range(len(steps))]
            mu = [statistics.mean(v) for v in vals]
            sd = [statistics.pstdev(v) for v in vals]
            ax.plot(steps, mu, "-o", ms=3, label=m)
            ax.fill_between(steps, [a - b for a, b in zip(mu, sd, strict=True)], [a + b for a, b in zip(mu, sd, strict=True)], alpha=0.15)
        ax.set_xlabel("iteration (128 env frames each)")
        ax.set_ylabel(f"SR on the {part} test scans")
        ax.set_ylim(0, 1)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(out / f"fig7_{part.lower()}.png", dpi=110)
        plt.close(fig)

    # Table IV.
    print("\n## Table IV: cost per decision (CPU) and iterations to convergence\n")
    print("| method | FLOPs / decision | parameters | peak memory (MB) | decision time (ms) | Min-Epochs (iterations) |\n|---|---|---|---|---|---|")
    cost_rows = {m: runs[m][0]["ckpt"] for m in runs}
    if gail_file.is_file():
        gres = json.loads(gail_file.read_text())
        for m in ("BC", "GAIL-AOD"):
            cost_rows[m] = gres.get("checkpoints", {}).get(m)
    for m, ckpt in cost_rows.items():
        if not ckpt:
            continue
        c = decision_cost(Path(ckpt))
        if m in runs:
            mins = []
            for r in runs[m]:
                means = [(k + u) / 2 for _, k, u in r["curve"]]
                best = max(means) if means else 0
                mins.append(next((s for (s, _, _), v in zip(r["curve"], means, strict=True) if v >= CONVERGED * best), float("nan")))
            min_epochs = mean_std(mins, 0)
        else:
            min_epochs = "-"
        print(f"| {m} | {c['flops'] / 1e6:.1f} M | {c['params'] / 1e6:.2f} M | {c['peak_rss_mb']:.0f} | {1000 * c['decision_s']:.2f} | {min_epochs} |")
    print(f"\nMin-Epochs rule: the first checkpoint whose mean KE/UE SR ({args.curve_tasks} tasks per scan) reaches {CONVERGED:.0%} of the run's best.")
    print(f"results: {out / 'results.json'}; plots: {out / 'fig7_ke.png'}, {out / 'fig7_ue.png'}")


if __name__ == "__main__":
    main()
