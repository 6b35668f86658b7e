"""Helpers the benchmark scripts share: stock lerobot-train runs with their throughput, evaluations,
and table formatting. Run the scripts from the repository root (`.venv/bin/python benchmarks/X.py`)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

from aod_lerobot.atomic import write_json
from aod_lerobot.avdb.synth.generate import load_split
from aod_lerobot.demo import lerobot_train_command
from aod_lerobot.eval import run_long_term
from aod_lerobot.eval.agents import make_eval_agent
from aod_lerobot.procs import die_with_parent
from aod_lerobot.reproduce.report import fmt, mean_std  # noqa: F401 - the benchmark scripts take them from here
from aod_lerobot.reproduce.rows import PAPER_INPUTS
from aod_lerobot.reproduce.steps import slug

_SPS = re.compile(r"smp/s:(\d+)")
# lerobot logs the step rounded ("step:2K" from 1,500 on): the k-th log line is step k * log_freq instead.
_LOSS = re.compile(r"step:\S+ .*?loss:([0-9.]+)")
_LOG_FREQ = re.compile(r"--log_freq=(\d+)")


def demo_scans(demo: Path) -> tuple[list[Path], list[Path], str]:
    """The main job's KE and UE test scans, and its train scans as the JSON list `--env.scene_dirs` takes."""
    split = load_split("synthetic")
    ke, ue = ([demo / "scenes" / s for s in split[k]] for k in ("ke_test", "ue_test"))
    return ke, ue, json.dumps([str(demo / "scenes" / s) for s in split["train"]])


def train_lerobot(policy_type: str, dataset: Path, repo_id: str, out: Path, steps: int, batch: int, seed: int, extra: list[str] | None = None) -> dict:
    """Stock lerobot-train; returns the checkpoint, wall time and the samples/s lerobot logged last. The
    policy reads the paper's inputs unless `extra` says otherwise: the rows BENCHMARKS.md keeps were
    measured before the target's distance became the policies' default."""
    if out.exists():
        shutil.rmtree(out)
    cmd = lerobot_train_command(policy_type, dataset, repo_id, out, steps, batch, seed, [*PAPER_INPUTS, *(extra or [])])
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, preexec_fn=die_with_parent)
    seconds = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(proc.stdout[-3000:] + proc.stderr[-3000:])
    log = proc.stdout + proc.stderr
    rates = [int(m) for m in _SPS.findall(log)]
    freq = int(next((m.group(1) for a in cmd if (m := _LOG_FREQ.fullmatch(a))), "200"))  # lerobot's default log_freq
    curve = [[(k + 1) * freq, float(loss)] for k, loss in enumerate(_LOSS.findall(log))]  # the training loss every log_freq steps
    return {"ckpt": out / "checkpoints" / "last" / "pretrained_model", "seconds": seconds, "samples_per_s": rates[-1] if rates else float("nan"),
            "loss_curve": curve}  # fmt: skip


def aod(args: list[str]) -> float:
    """Run the `aod` command; returns its wall time."""
    t0 = time.perf_counter()
    # A killed benchmark must not leave its training running into the folder the next call starts afresh.
    proc = subprocess.run([str(Path(sys.executable).with_name("aod")), *args], capture_output=True, text=True, preexec_fn=die_with_parent)
    if proc.returncode != 0:
        raise RuntimeError(proc.stdout[-3000:] + proc.stderr[-3000:])
    return time.perf_counter() - t0


def evaluate(spec: str, scans: list[Path], tasks: int | str, seed: int = 0, *, cmg: bool = False, memory: bool = True) -> dict:
    """The long-term harness on `scans`; a policy taking the CMG feature is wrapped (memory off unless `cmg`)."""
    agent, res = make_eval_agent(spec, seed, memory=cmg and memory)
    summary, _ = run_long_term(agent, scans, tasks_per_scene=tasks, seed=seed, resolution=res, progress=False)
    return summary


def keep_json(path: Path, obj: object, indent: int | None = None) -> None:
    """Write `obj` as JSON to `path` through a temporary file of this process, renamed into place: a kept
    result is whole or absent, also with several benchmark processes sharing one output folder."""
    write_json(path, obj, indent=indent)


def checkpoints(run: Path, steps: list[int] | None) -> dict[int, Path]:
    """The row's saved checkpoints by step (`checkpoints/NNNNNN/pretrained_model`), those in `steps` if given."""
    found = {int(d.name): d / "pretrained_model" for d in (run / "checkpoints").glob("[0-9]*") if (d / "pretrained_model").is_dir()}
    if not found:
        raise SystemExit(f"{run}: no checkpoints/NNNNNN/pretrained_model (was the row trained on this machine?)")
    if steps:
        missing = sorted(set(steps) - set(found))
        if missing:
            raise SystemExit(f"{run}: no checkpoint at step(s) {missing} (saved: {sorted(found)})")
        return {s: found[s] for s in sorted(steps)}
    return dict(sorted(found.items()))


def kept_sr(study: str, seed: int, row: str, part: str, tasks_per_scene: int | str) -> float | None:
    """The study's own record of this row's last checkpoint on `part`, if kept and of as many tasks per scan."""
    path = Path("docs/reproduction") / study / "steps" / f"seed{seed}" / "eval" / slug(row) / f"{part}.json"
    if not path.is_file():
        return None
    rec = json.loads(path.read_text())
    if rec.get("settings", {}).get("tasks", tasks_per_scene) != tasks_per_scene:
        return None
    return rec.get("result", rec).get("sr")


def save_figure(fig: object, path: Path) -> None:
    """A matplotlib figure laid out and written to `path` through a temporary file renamed into place, then closed."""
    import matplotlib.pyplot as plt

    from aod_lerobot.atomic import atomic_path

    fig.tight_layout()
    with atomic_path(path, keep_suffix=True) as tmp:
        fig.savefig(tmp, dpi=110)
    plt.close(fig)
