"""Scene-layer benchmark: synthetic generation speed and loading speed of a >= 1,000-image home.

.venv/bin/python benchmarks/bench_scenes.py [--workers 2]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from aod_lerobot.avdb import load_scene
from aod_lerobot.avdb.synth import SynthConfig, make_homes


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    cfg = SynthConfig()  # the default home and resolution
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        (scan,) = make_homes(Path(tmp), [1], [1], seed=0, cfg=cfg, workers=args.workers, progress=False)
        gen_s = time.perf_counter() - t0
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            s = load_scene(scan)
            _ = s.stn
            times.append(time.perf_counter() - t0)
        n = len(s)
        print(f"home: {cfg.size[0]}x{cfg.size[1]} m, {cfg.rotations} headings, {cfg.resolution[0]}x{cfg.resolution[1]} px")
        print(f"generate: {n} images in {gen_s:.1f} s ({n / gen_s:.0f} images/s)")
        print(f"load annotations+poses+STN: median {statistics.median(times):.3f} s over {args.repeats} runs ({n} images, {s.stn.number_of_edges()} edges)")


if __name__ == "__main__":
    main()
