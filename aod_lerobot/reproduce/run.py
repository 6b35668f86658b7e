"""`aod reproduce`: run (or resume) the plan, then write the report."""

from __future__ import annotations

import time
from pathlib import Path

from aod_lerobot.reproduce.pipeline import build_plan
from aod_lerobot.reproduce.profile import Profile
from aod_lerobot.reproduce.report import write_report


def run_reproduce(out: Path, p: Profile, seeds: int | None = None, *, progress: bool = True, command: str = "") -> Path:
    """Run (or resume) the whole plan under `out` and write `out/REPORT.md`; returns its path."""
    out.mkdir(parents=True, exist_ok=True)
    seed_list = list(range(seeds or p.seeds))
    plan = build_plan(out, p, seed_list)
    t0 = time.perf_counter()
    plan.run(progress=progress)
    return write_report(out, p, plan, seed_list, command=command, wall_s=time.perf_counter() - t0)
