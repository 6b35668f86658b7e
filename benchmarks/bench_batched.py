"""Training at the speed of the scan's lookup tables (issue 18): the gym path and the batched env side
by side, in one run, on the main job's split.

    .venv/bin/python benchmarks/bench_batched.py [--demo runs/demo] [--out runs/bench_batched] [--iterations 12]

Needs the main job's output (`bash scripts/main.sh`: scans, the BC checkpoint, the feature dataset).
1. Collection + update, frames/s, of `aod train gail` (A2C; LSTM 256, LSTM 1024, and LSTM 256 with the
   CMG feature), `aod train dqn` (D3QN, replay sampling) and `aod train reinforce`, each on the gym
   path (AODEnv -> GymWrapper -> ParallelEnv, 4 env processes, 128 frames per iteration: the default
   before this work) and on the batched env (256 envs, 16 steps each), with the time split between
   collection and update (what bounds each figure);
2. the behaviour-cloning warm start of `gail_aod`, samples/s: stock lerobot-train's windows against
   the in-memory windows of `aod train gail --gail.warm_start_steps`;
3. what a training minute buys: frames per minute of each learner on each backend.
The deep-RL rows read the BC encoder's frozen features here (a fixed encoder: what the throughput
depends on), the GAIL rows the feature dataset of the main job.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
from pathlib import Path

from common import aod, demo_scans, train_lerobot

from aod_lerobot.reproduce.rows import PAPER_INPUTS
from aod_lerobot.rl.logging import read_metrics


def steady(out: Path, skip: int) -> dict:
    """Median frames/s, collection and update seconds of the iterations after the first `skip`."""
    rows = [r for r in read_metrics(out) if r.get("kind") == "train" and r["step"] > skip]
    med = lambda k: statistics.median(r[k] for r in rows) if rows and all(k in r for r in rows) else float("nan")  # noqa: E731
    frames = rows[0]["frames"] / rows[0]["step"] if rows else float("nan")
    collect, update = med("collect_s"), med("update_s")
    return {"frames_per_batch": frames, "collect_s": collect, "update_s": update, "frames_per_s": frames / (collect + update)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"))
    ap.add_argument("--out", type=Path, default=Path("runs/bench_batched"))
    ap.add_argument("--iterations", type=int, default=12)
    ap.add_argument("--warm-steps", type=int, default=300)
    args = ap.parse_args()
    out, demo = args.out, args.demo
    out.mkdir(parents=True, exist_ok=True)
    _, _, scans = demo_scans(demo)
    bc = demo / "bc" / "checkpoints" / "last" / "pretrained_model"
    feats = demo / "lerobot" / "aod_optimal_demo_features"
    cache = f"--feature_cache_dir={demo / 'feature_cache'}"
    common = [f"--env.scene_dirs={scans}", "--env.observation_width=80", "--env.observation_height=45", "--env_eval_freq=0", "--save_freq=1000",
              "--policy.push_to_hub=false", cache]  # fmt: skip
    backends = {
        "gym": ["--env.backend=gym", "--collector.num_envs=4", "--collector.frames_per_batch=128"],
        "batched": ["--env.backend=batched", "--collector.num_envs=256", "--collector.frames_per_batch=4096"],
    }
    gail = ["train", "gail", "--dataset.repo_id=local/f", f"--dataset.root={feats}", "--policy.type=gail_aod", f"--policy.pretrained_backbone_weights={bc}",
            "--a2c.critic_warmup=1", "--gail.discriminator_warmup_updates=0", *PAPER_INPUTS]  # fmt: skip
    drl = ["--policy.encoder=cnn", f"--policy.pretrained_backbone_weights={bc}", "--policy.freeze_backbone=true"]
    learners = {
        "GAIL (A2C), LSTM 256": [*gail, "--policy.lstm_hidden_size=256", "--policy.use_cmg_feature=false"],
        "GAIL (A2C), LSTM 1024": [*gail, "--policy.lstm_hidden_size=1024", "--policy.use_cmg_feature=false"],
        "GAIL (A2C), LSTM 256 + CMG feature": [*gail, "--policy.lstm_hidden_size=256"],
        "D3QN (replay sampling)": ["train", "dqn", "--policy.type=aod_dqn", "--policy.variant=d3qn", *drl, "--dqn.init_random_frames=0"],
        "REINFORCE": ["train", "reinforce", "--policy.type=aod_reinforce", *drl, "--reward.kind=box"],
    }
    rows = []
    for name, cmd in learners.items():
        for backend, flags in backends.items():
            run = out / f"{name.split(',')[0].split(' ')[0].lower()}_{len(rows)}_{backend}"
            shutil.rmtree(run, ignore_errors=True)
            wall = aod([*cmd, *common, *flags, f"--steps={args.iterations}", f"--output_dir={run}"])
            r = {"learner": name, "backend": backend, "wall_s": wall, **steady(run, skip=2)}
            rows.append(r)
            print(json.dumps(r), flush=True)
    (out / "throughput.json").write_text(json.dumps(rows, indent=2))
    print("\n## Collection + update (frames/s)\n")
    print("| learner | gym path | batched env | batched / gym | batched: collection s / update s per batch | frames per training minute (batched) |")
    print("|---|---|---|---|---|---|")
    for name in learners:
        g, b = (next(r for r in rows if r["learner"] == name and r["backend"] == k) for k in ("gym", "batched"))
        print(f"| {name} | {g['frames_per_s']:,.0f} | {b['frames_per_s']:,.0f} | {b['frames_per_s'] / g['frames_per_s']:.0f}x | "
              f"{b['collect_s']:.3f} / {b['update_s']:.3f} ({b['frames_per_batch']:.0f} frames) | {60 * b['frames_per_s']:,.0f} |")  # fmt: skip

    # 2. The warm start: stock lerobot-train windows against in-memory windows, the same policy and data.
    extra = [f"--policy.pretrained_backbone_weights={bc}", "--policy.lstm_hidden_size=256"]
    stock = train_lerobot("gail_aod", feats, "local/f", out / "warm_lerobot", args.warm_steps, 64, 0, extra)
    run = out / "warm_inmemory"
    shutil.rmtree(run, ignore_errors=True)
    aod([*gail, "--policy.lstm_hidden_size=256", f"--gail.warm_start_steps={args.warm_steps * 5}", "--steps=0", *common, f"--output_dir={run}"])
    mem = [r for r in read_metrics(run) if r.get("kind") == "warm"][-1]
    print("\n## gail_aod warm start (window 8, batch 64, LSTM 256)\n\n| windows | samples/s |\n|---|---|")
    print(f"| stock lerobot-train (delta indices, {args.warm_steps} steps) | {stock['samples_per_s']:,.0f} |")
    print(f"| in-memory (`aod train gail --gail.warm_start_steps`, {args.warm_steps * 5} steps) | {mem['samples_per_s']:,.0f} |")
    print(f"\nin-memory / lerobot-train: {mem['samples_per_s'] / stock['samples_per_s']:.0f}x")


if __name__ == "__main__":
    main()
