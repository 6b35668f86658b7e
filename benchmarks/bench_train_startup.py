"""What lerobot-train's data-worker start method costs: the same stock lerobot-train of `aod_bc` with its
workers spawned (lerobot's default) and forked (what `lerobot_train_command` picks for a dataset without
videos), side by side, alternating, at a short run (the test suite's and the plans' tiny trainings) and a
longer one (steady-state samples/s).

    .venv/bin/python benchmarks/bench_train_startup.py [--out runs/bench_train_startup] [--repeats 2]

Prints wall time, the CPU time of the run's processes and lerobot's last samples/s per start method, and
the ratios.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import subprocess
import time
from pathlib import Path

from aod_lerobot.avdb.synth import make_split
from aod_lerobot.datasets import export_dataset
from aod_lerobot.demo import lerobot_train_command
from aod_lerobot.expert import generate, write_trajectories
from aod_lerobot.expert.generate import write_trajectory_meta
from aod_lerobot.procs import die_with_parent


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("runs/bench_train_startup"))
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--steps", type=int, nargs="+", default=[20, 300])
    ap.add_argument("--workers", type=int, default=2, help="lerobot-train's --num_workers (the project's commands use 2)")
    args = ap.parse_args()
    scans = make_split("tiny", args.out / "scenes", progress=False)["train"]
    data = args.out / "lerobot" / "tiny_images"
    if not (data / "meta" / "info.json").is_file():
        report = generate(scans, "optimal", max_tasks=200, seed=0, progress=False)
        traj = args.out / "optimal.jsonl"
        write_trajectories(traj, report.trajectories)
        write_trajectory_meta(traj, scans, report, 1.0)
        export_dataset(traj, "local/tiny_images", data, resolution=(80, 45), progress=False)
    rows: dict[tuple[int, str], list[dict]] = {}
    for steps in args.steps:
        for rep in range(args.repeats):
            for method in ("spawn", "fork"):
                run = args.out / "runs" / f"{method}_{steps}_{rep}"
                if run.exists():
                    shutil.rmtree(run)
                cmd = lerobot_train_command("aod_bc", data, "local/tiny_images", run, steps, 64, rep, ["--policy.use_cmg_feature=false"])
                cmd += [f"--num_workers={args.workers}", f"--dataloader_multiprocessing_context={method}", "--log_freq=10"]  # the last flag wins
                cpu0, t0 = _children_cpu(), time.perf_counter()
                proc = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=die_with_parent)
                wall, cpu = time.perf_counter() - t0, _children_cpu() - cpu0
                if proc.returncode != 0:
                    raise RuntimeError(proc.stdout[-3000:] + proc.stderr[-3000:])
                rates = [float(x.split("smp/s:")[1].split()[0]) for x in (proc.stdout + proc.stderr).splitlines() if "smp/s:" in x]
                rows.setdefault((steps, method), []).append({"wall_s": wall, "cpu_s": cpu, "samples_per_s": rates[-1] if rates else None})
                print(f"steps {steps} rep {rep} {method}: wall {wall:.1f} s, cpu {cpu:.1f} s, last smp/s {rates[-1] if rates else '-'}", flush=True)
    print("\n| steps | start method | wall s | CPU s | last samples/s | spawn's wall / this |")
    print("|---|---|---|---|---|---|")
    summary = {}
    for steps in args.steps:
        mean = {m: {k: sum(r[k] for r in rows[(steps, m)]) / len(rows[(steps, m)]) for k in ("wall_s", "cpu_s")} for m in ("spawn", "fork")}
        for m in ("spawn", "fork"):
            sps = "/".join(f"{r['samples_per_s']:.0f}" for r in rows[(steps, m)] if r["samples_per_s"] is not None) or "-"
            ratio = mean["spawn"]["wall_s"] / mean[m]["wall_s"]
            print(f"| {steps} | {m} | {mean[m]['wall_s']:.1f} | {mean[m]['cpu_s']:.1f} | {sps} | {ratio:.2f}× |")
        summary[steps] = {m: rows[(steps, m)] for m in ("spawn", "fork")}
    (args.out / "results.json").write_text(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
