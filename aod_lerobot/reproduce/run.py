"""`aod reproduce`: run (or resume) the plan of a profile or a study for some seeds, then write the report
over every seed kept."""

from __future__ import annotations

import fcntl
import os
import re
import time
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path

from aod_lerobot.errors import AODInputError
from aod_lerobot.reproduce.pipeline import build_plan
from aod_lerobot.reproduce.plan import Plan, RayExecutor
from aod_lerobot.reproduce.profile import Profile, is_study, load_profile, plan_file
from aod_lerobot.reproduce.report import commit, machine, write_report
from aod_lerobot.reproduce.study import Study, build_study_plan, load_study, write_study_report


def kept_seeds(keep: Path) -> list[int]:
    """The seeds with step records under `keep` (made by any machine)."""
    return sorted(int(m.group(1)) for d in (keep / "steps").glob("seed*") if d.is_dir() and (m := re.fullmatch(r"seed(\d+)", d.name)))


def load_plan_file(name_or_path: str | Path) -> Profile | Study:
    """A reproduction profile or a study, by name (`configs/reproduce/NAME.json`) or by path."""
    path = plan_file(name_or_path)
    return load_study(path) if path.is_file() and is_study(path) else load_profile(name_or_path)


def plan_builder(p: Profile | Study) -> Callable[..., Plan]:
    """The function that builds `p`'s plan: a study's or a profile's."""
    return build_study_plan if isinstance(p, Study) else build_plan


@contextmanager
def work_folder_lock(out: Path) -> Iterator[None]:
    """One `aod reproduce` per work folder at a time: two would render, write and train into the same files (the
    second of two started together crashed renaming a scan the first had just written). Raises at once where
    another run holds it."""
    path = out / ".reproduce.lock"
    fh = path.open("a+")
    try:
        fcntl.flock(fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        fh.seek(0)
        holder = fh.read().strip() or "another process"
        fh.close()
        msg = f"{out}: another `aod reproduce` ({holder}) is using this work folder (lock {path}); wait for it to end, or give this run another --out"
        raise AODInputError(msg) from None
    fh.seek(0)
    fh.truncate()
    fh.write(f"pid {os.getpid()}")
    fh.flush()
    try:
        yield
    finally:
        fcntl.flock(fh, fcntl.LOCK_UN)
        fh.close()


def run_reproduce(
    out: Path, p: Profile | Study, seeds: Iterable[int] | None = None, *, keep: Path | None = None, rerun: Iterable[str] = (), only: Iterable[str] = (),
    ray: str | None = None, ray_cpus: int | None = None, progress: bool = True, command: str = "", trust_rebuilt: bool = False, report_only: bool = False,
) -> Path:  # fmt: skip
    """Run (or resume) the plan of `seeds` (default: the profile's 0..seeds-1) with its files under
    `out` and its records under `keep` (default `out`), then write `keep/REPORT.md` over every seed
    whose records `keep` holds with the current settings; returns the report's path. `rerun`: glob
    patterns of step names to run again whatever their records say; `only`: glob patterns of the
    steps to run, with the steps they read that lack a record, the rest left for a later run; `ray`: run the steps as Ray tasks
    on that cluster ("local": one of `ray_cpus` workers here); `trust_rebuilt`: keep the records that read a
    rebuilt step even where it did not reproduce its products (`Plan.finish`); `report_only`: run nothing, write
    the report from the kept records (of every kept seed unless `seeds` says which)."""
    keep = keep or out
    out.mkdir(parents=True, exist_ok=True)
    keep.mkdir(parents=True, exist_ok=True)
    with work_folder_lock(out):
        build = plan_builder(p)
        if report_only:  # run nothing: the kept records' report, which says "ran 0"
            every = sorted(set(seeds)) if seeds is not None else kept_seeds(keep)
            plan = report = build(out, p, every, keep=keep)
            report.load()
            plan.reused = list(plan.steps)
            wall_s = 0.0
        else:
            seed_list = sorted(set(seeds)) if seeds is not None else list(range(p.seeds))
            plan = build(out, p, seed_list, keep=keep, stamp={"commit": commit(), "machine": machine()})
            executor = RayExecutor(ray, ray_cpus) if ray else None
            t0 = time.perf_counter()
            try:
                plan.trust_rebuilt = trust_rebuilt
                plan.run(progress=progress, rerun=rerun, only=only, executor=executor)
            finally:
                if executor is not None:
                    executor.shutdown()
            every = sorted(set(seed_list) | set(kept_seeds(keep)))
            report = build(out, p, every, keep=keep)
            report.load()  # the other seeds' current records; a record of other settings is left out (rerun that seed)
            wall_s = time.perf_counter() - t0
        if isinstance(p, Study):
            return write_study_report(keep, p, report, every, command=command, ran=plan)
        return write_report(keep, p, report, every, command=command, wall_s=wall_s, work=out, ran=plan)
