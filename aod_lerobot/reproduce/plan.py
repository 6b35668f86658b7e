"""A plan of named steps that is safe to interrupt, rerun, and run a seed at a time on several machines.

Each step has its own settings and the steps it reads. Its key is a hash of both, its inputs' keys
included, so a changed setting reruns that step and everything downstream and nothing else. A step
that finished writes its record `KEEP/steps/<name>.json` (its key, result, time, and the commit and
machine that ran it), renamed into place; a rerun skips every step whose record has the current key.

Records are small and meant to be committed (`KEEP` is `docs/reproduction/<profile>/` for
`aod reproduce`); what a step writes for the steps after it (scans, datasets, checkpoints: its
`products`) stays in the work folder `OUT` and is not. So a clone with the records of seed 0 and
nothing else runs `--seeds 1` as: every seed-1 step, and every finished step whose products seed 1
reads but this machine lacks (the scans, the expert data) again, to rebuild them. A rebuilt step is
checked against its record: its products' digest (`products_sha256`) must be the record's, else (or
for a training kept before digests: trainings are not bit-reproducible from one run to the next, data
made by seeded code is) every kept step downstream of it read other products, and runs again in the
same run (`Plan.diverged` names the steps that did not reproduce). Products the work folder holds are
read only when their digest is their record's; other files there (a killed run's rebuild) are built again
and checked the same way. A code change
that changes results is not in any key: `rerun` (glob patterns of step names: those steps and every
step that reads them) or deleting a record is how a user says so. `only` (glob patterns too) runs part
of a plan: the matching steps that lack a current record and what they need; the rest is left for a later run.

Steps run one after another in this process, or as Ray tasks (`RayExecutor`): each step as soon as
the steps it reads have finished, so seeds and rows run side by side on a cluster. Records are written
by this process either way; `OUT` must be one folder every worker sees.
"""

from __future__ import annotations

import fnmatch
import hashlib
import json
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

from tqdm.auto import tqdm

from aod_lerobot.atomic import write_json
from aod_lerobot.errors import AODInputError


@dataclass
class Step:
    name: str
    settings: dict
    deps: list[str]
    fn: Callable[[], dict]
    products: tuple[Path, ...] = ()  # what the steps after it read from OUT
    # Whether running it again on the same inputs makes the same products (data made by seeded code: yes;
    # a training: no, its updates are not bit-reproducible from one run to the next).
    reproducible: bool = True


@dataclass
class Plan:
    out: Path
    keep: Path | None = None  # where records live; None: OUT
    stamp: dict = field(default_factory=dict)  # written into every record this run makes (commit, machine)
    steps: dict[str, Step] = field(default_factory=dict)
    results: dict[str, dict] = field(default_factory=dict)
    records: dict[str, dict] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    reused: list[str] = field(default_factory=list)
    rebuilt: list[str] = field(default_factory=list)  # finished elsewhere, run again for their products
    diverged: list[str] = field(default_factory=list)  # rebuilt into other products than its record's: its readers ran again
    left: list[str] = field(default_factory=list)  # without a current record, not run: outside this run's `only` patterns
    trust_rebuilt: bool = False  # True: such readers keep their records (the user's call, `aod reproduce --trust-rebuilt`)
    _digests: dict[str, str | None] = field(default_factory=dict, repr=False)  # products' digests read here (`_lacks`)

    def add(self, name: str, settings: dict, deps: list[str], fn: Callable[[], dict], products: Iterable[Path] = (), *, reproducible: bool = True) -> str:
        unknown = [d for d in deps if d not in self.steps]
        if unknown:
            raise ValueError(f"step {name!r} reads {unknown}, which are not planned before it")
        if name in self.steps:
            raise ValueError(f"step {name!r} planned twice")
        self.steps[name] = Step(name, settings, deps, fn, tuple(products), reproducible)
        return name

    @property
    def ran(self) -> list[str]:
        """The steps the last `run` ran: neither reused nor left."""
        return [n for n in self.steps if n not in self.reused and n not in self.left]

    def readers(self, name: str) -> list[str]:
        """Every step that reads `name`'s products, directly or through other steps, in plan order."""
        found = {name}
        for n, step in self.steps.items():  # deps are planned before their readers: one forward pass
            if any(d in found for d in step.deps):
                found.add(n)
        return [n for n in self.steps if n in found and n != name]

    def key(self, name: str) -> str:
        step = self.steps[name]
        blob = json.dumps({"settings": step.settings, "deps": {d: self.key(d) for d in step.deps}}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def marker(self, name: str) -> Path:
        return (self.keep or self.out) / "steps" / f"{name}.json"

    def load(self, rerun: Iterable[str] = ()) -> list[str]:
        """Read every record that has its step's current key (and is not asked to rerun); returns the
        names of the steps without one, in plan order."""
        patterns = list(rerun)
        forced: set[str] = set()
        for name, step in self.steps.items():  # a forced step's readers read its new output: forced too
            if any(fnmatch.fnmatchcase(name, p) for p in patterns) or any(d in forced for d in step.deps):
                forced.add(name)
        missing = []
        for name in self.steps:
            done = self._read(name)
            if done is None or done.get("key") != self.key(name) or name in forced:
                missing.append(name)
                continue
            self.records[name], self.results[name], self.seconds[name] = done, done["result"], done["seconds"]
        return missing

    def to_run(self, rerun: Iterable[str] = (), only: Iterable[str] = ()) -> list[str]:
        """The steps this machine must run: those without a current record, and every finished step
        whose products are missing here while a step that must run reads them (transitively). `only`:
        of the steps without a record, those matching one of these patterns and the ones they read, alone;
        the others are `left`."""
        missing = self.load(rerun)
        need = self._only(missing, list(only)) if only else set(missing)
        names = self._with_products(need)
        self.left = [n for n in missing if n not in need]
        return names

    def _only(self, missing: list[str], patterns: list[str]) -> set[str]:
        """The steps of `missing` matching `patterns`, and every step of `missing` they read (transitively)."""
        unmatched = [p for p in patterns if not any(fnmatch.fnmatchcase(n, p) for n in self.steps)]
        if unmatched:
            examples = ", ".join(list(self.steps)[-3:])
            raise AODInputError(f"--only {', '.join(map(repr, unmatched))}: no step of this plan has such a name (its steps are named like {examples})")
        lacking = set(missing)
        need = {n for n in missing if any(fnmatch.fnmatchcase(n, p) for p in patterns)}
        for name in reversed(list(self.steps)):  # deps are planned before their readers: one backward pass closes the set
            if name in need:
                need.update(d for d in self.steps[name].deps if d in lacking)
        return need

    def _with_products(self, need: set[str]) -> list[str]:
        """`need` and every finished step whose products a step of it reads and this machine lacks, in plan order."""
        for name in reversed(list(self.steps)):  # deps are planned before their readers: one backward pass closes the set
            if name not in need:
                continue
            for dep in self.steps[name].deps:
                if dep not in need and self._lacks(dep):
                    need.add(dep)
                    self.rebuilt.append(dep)
        return [n for n in self.steps if n in need]

    def _lacks(self, name: str) -> bool:
        """Whether this machine lacks `name`'s products as its record made them: some are missing, or their
        digest is not the record's (another build's, e.g. of a run killed after it rebuilt the step), which
        a reader must not take for the kept one. Rebuilt, the step is checked against its record (`finish`)."""
        products = self.steps[name].products
        if not all(p.exists() for p in products):
            return True
        if name not in self._digests:
            self._digests[name] = products_digest(products)
        was, here = self.records.get(name, {}).get("products_sha256"), self._digests[name]
        return bool(was and here and was != here)

    def run(self, *, progress: bool = True, rerun: Iterable[str] = (), only: Iterable[str] = (), executor: RayExecutor | None = None) -> dict[str, dict]:
        names = self.to_run(rerun, only)
        self.reused = [n for n in self.steps if n not in names and n not in self.left]
        bar = tqdm(total=len(self.steps) - len(self.left), initial=len(self.reused), desc="reproduce", unit="step", disable=not progress)
        bar.set_postfix(reused=len(self.reused))
        if executor is None:
            queue, done = list(names), set()
            while queue:
                name = queue.pop(0)
                bar.set_description(name)
                more = self.finish(name, *_timed(self.steps[name].fn))
                done.add(name)
                bar.update(1)
                if more:  # counted as reused so far: back to be done
                    bar.n -= len(more)
                    queue = [n for n in self.steps if n not in done and (n in queue or n in more)]
        else:
            executor.run(self, names, lambda name: (bar.set_description(name), bar.update(1)))
        bar.close()
        return self.results

    def finish(self, name: str, result: dict, seconds: float) -> list[str]:
        """Record a finished step. When it was rebuilt for its products and they are not its record's
        (their digests differ, or a training's record has none to compare), every kept record that read
        the old ones is stale: returns those readers (and any step whose products they need and this
        machine lacks) for this run to run too, else []."""
        step = self.steps[name]
        old = self.records.get(name) if name in self.rebuilt else None
        digest = products_digest(step.products)
        self.results[name], self.seconds[name] = result, seconds
        self.records[name] = {"key": self.key(name), "settings": step.settings, "deps": step.deps, "result": result, "seconds": seconds,
                              "finished": time.strftime("%Y-%m-%d %H:%M:%S"), **self.stamp,
                              **({"products_sha256": digest} if digest else {})}  # fmt: skip
        self._write(name, self.records[name])
        if old is None:
            return []
        was = old.get("products_sha256")
        if (was == digest) if (was and digest) else step.reproducible:
            return []
        self.diverged.append(name)
        if self.trust_rebuilt:
            return []
        stale = [n for n in self.readers(name) if n in self.reused]
        more = [n for n in self._with_products(set(stale)) if n in self.reused]
        self.reused = [n for n in self.reused if n not in more]
        return more

    def _read(self, name: str) -> dict | None:
        path = self.marker(name)
        try:
            return json.loads(path.read_text()) if path.is_file() else None
        except json.JSONDecodeError:
            return None  # a torn file from another tool: the step runs again

    def _write(self, name: str, record: dict) -> None:
        write_json(self.marker(name), record, indent=1, default=str)


def products_digest(products: tuple[Path, ...]) -> str | None:
    """sha256 over the bytes of a step's product files, in order: whether a step run again made the same
    products. None where a product is a folder (a scan: made by seeded code, never hashed) or missing."""
    if not products or not all(p.is_file() for p in products):
        return None
    h = hashlib.sha256()
    for p in products:
        with p.open("rb") as fh:
            for block in iter(lambda fh=fh: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()[:16]


def _timed(fn: Callable[[], dict]) -> tuple[dict, float]:
    t0 = time.perf_counter()
    return fn(), time.perf_counter() - t0


class RayExecutor:
    """Runs a plan's steps as Ray tasks, each once the steps it reads have finished. `address`: a
    running cluster's (`ray start --head` prints it; "auto" finds one), or "local" for a cluster of
    `num_cpus` workers on this machine. A task takes one CPU; a training inside it runs on that CPU."""

    def __init__(self, address: str, num_cpus: int | None = None) -> None:
        import ray

        self.ray = ray
        kwargs = {"num_cpus": num_cpus or os.cpu_count()} if address == "local" else {"address": address}
        self.started = not ray.is_initialized()
        if self.started and address == "local":
            # Ray starts its workers at a lower priority (nice 15); here they are the work, not a background to it.
            os.environ.setdefault("RAY_worker_niceness", "0")
        if self.started:
            # The workers import this package from the same environment; their prints stay in Ray's logs.
            ray.init(**kwargs, include_dashboard=False, log_to_driver=False, configure_logging=False)
        self.remote = ray.remote(num_cpus=1, max_retries=0)(_timed)

    def run(self, plan: Plan, names: list[str], on_done: Callable[[str], object]) -> None:
        waiting = list(names)
        pending: dict[object, str] = {}
        todo = set(names)
        while waiting or pending:
            for name in [n for n in waiting if not any(d in todo for d in plan.steps[n].deps)]:
                waiting.remove(name)
                pending[self.remote.remote(plan.steps[name].fn)] = name
            if not pending:
                raise RuntimeError(f"steps {waiting} wait on steps that never run")
            ready, _ = self.ray.wait(list(pending), num_returns=1)
            name = pending.pop(ready[0])
            result, seconds = self.ray.get(ready[0])  # a failed step raises here, naming its log as in-process
            more = plan.finish(name, result, seconds)
            todo.discard(name)
            waiting.extend(more)
            todo.update(more)
            on_done(name)

    def shutdown(self) -> None:
        if self.started:  # a connection someone else opened stays theirs
            self.ray.shutdown()
