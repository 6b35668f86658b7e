"""Environment speed: random-policy steps per second in one process at the default resolution.

.venv/bin/python benchmarks/bench_env.py [--scenes runs/bench/scenes/Home_001_1] [--steps 20000]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from aod_lerobot.avdb.synth import make_split
from aod_lerobot.envs import AODEnv


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenes", type=Path, default=None)
    ap.add_argument("--steps", type=int, default=20000)
    args = ap.parse_args()
    if args.scenes is None:
        args.scenes = make_split("synthetic", "runs/bench/scenes", progress=False)["train"][0]
    env = AODEnv(args.scenes, keep_in_view=False)
    t0 = time.perf_counter()
    env.reset(seed=0)
    warm = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    t0 = time.perf_counter()
    episodes = 0
    for _ in range(args.steps):
        *_, term, trunc, _ = env.step(int(rng.integers(7)))
        if term or trunc:
            env.reset()
            episodes += 1
    dt = time.perf_counter() - t0
    print(f"scan load + pixel cache + task list: {warm:.2f} s ({len(env.scene)} images at {env.resolution[0]}x{env.resolution[1]})")
    print(f"{args.steps} steps ({episodes} episodes) in {dt:.2f} s: {args.steps / dt:.0f} steps/s")


if __name__ == "__main__":
    main()
