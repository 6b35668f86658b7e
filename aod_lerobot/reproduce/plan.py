"""A plan of named steps that is safe to interrupt and rerun.

Each step has its own settings and the steps it reads. Its key is a hash of both, its inputs' keys
included, so a changed setting reruns that step and everything downstream and nothing else. A step
that finished writes `OUT/steps/<name>.json` (its key, result and time), renamed into place; a
rerun skips every step whose file has the current key.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from tqdm.auto import tqdm


@dataclass
class Step:
    name: str
    settings: dict
    deps: list[str]
    fn: Callable[[], dict]


@dataclass
class Plan:
    out: Path
    steps: dict[str, Step] = field(default_factory=dict)
    results: dict[str, dict] = field(default_factory=dict)
    seconds: dict[str, float] = field(default_factory=dict)
    reused: list[str] = field(default_factory=list)

    def add(self, name: str, settings: dict, deps: list[str], fn: Callable[[], dict]) -> str:
        unknown = [d for d in deps if d not in self.steps]
        if unknown:
            raise ValueError(f"step {name!r} reads {unknown}, which are not planned before it")
        if name in self.steps:
            raise ValueError(f"step {name!r} planned twice")
        self.steps[name] = Step(name, settings, deps, fn)
        return name

    def key(self, name: str) -> str:
        step = self.steps[name]
        blob = json.dumps({"settings": step.settings, "deps": {d: self.key(d) for d in step.deps}}, sort_keys=True, default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def marker(self, name: str) -> Path:
        return self.out / "steps" / f"{name}.json"

    def run(self, *, progress: bool = True) -> dict[str, dict]:
        bar = tqdm(total=len(self.steps), desc="reproduce", unit="step", disable=not progress)
        for name, step in self.steps.items():
            bar.set_description(name)
            key = self.key(name)
            done = self._read(name)
            if done is not None and done.get("key") == key:
                self.results[name], self.seconds[name] = done["result"], done["seconds"]
                self.reused.append(name)
            else:
                t0 = time.perf_counter()
                result = step.fn()
                self.results[name], self.seconds[name] = result, time.perf_counter() - t0
                self._write(name, {"key": key, "settings": step.settings, "deps": step.deps, "result": result, "seconds": self.seconds[name],
                                   "finished": time.strftime("%Y-%m-%d %H:%M:%S")})  # fmt: skip
            bar.update(1)
            bar.set_postfix(reused=len(self.reused))
        bar.close()
        return self.results

    def _read(self, name: str) -> dict | None:
        path = self.marker(name)
        try:
            return json.loads(path.read_text()) if path.is_file() else None
        except json.JSONDecodeError:
            return None  # a torn file from another tool: the step runs again

    def _write(self, name: str, record: dict) -> None:
        path = self.marker(name)
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w") as fh:
            json.dump(record, fh, indent=1, default=str)
        os.replace(tmp, path)
