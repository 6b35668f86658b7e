"""What a training run writes besides checkpoints: JSON-lines metrics (one line per iteration, and a
line per validation), and the learning curves drawn from them (the paper's Fig. 7 shape: validation
SR against iterations), next to the log."""

from __future__ import annotations

import json
import math
from pathlib import Path

from aod_lerobot.atomic import write_text

METRICS_FILE = "metrics.jsonl"


class MetricsLog:
    """`metrics.jsonl`: a new run starts it afresh; a resumed one keeps the lines up to the step it resumes
    from and drops the later ones (a kill between a step's metrics and its checkpoint wrote them, and
    the resumed run writes them again), so every step appears once."""

    def __init__(self, output_dir: Path, resume: bool = False, from_step: int | None = None) -> None:
        self.path = Path(output_dir) / METRICS_FILE
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # The training time the kept lines already account for: a resumed run's clock goes on from it, so that a
        # curve against wall time (Fig. 7) does not step back at the resume.
        self.seconds_before = 0.0
        if not resume and self.path.exists():
            self.path.unlink()
        elif resume and from_step is not None and self.path.exists():
            kept = [line for line in self.path.read_text().splitlines() if line.strip() and _step_of(line) <= from_step]
            write_text(self.path, "".join(f"{line}\n" for line in kept))
            train = [r for r in map(json.loads, kept) if r.get("kind") == "train" and isinstance(r.get("seconds"), (int, float))]
            self.seconds_before = float(train[-1]["seconds"]) if train else 0.0

    def write(self, record: dict) -> None:
        with self.path.open("a") as fh:
            fh.write(json.dumps({k: _plain(v) for k, v in record.items()}) + "\n")
            fh.flush()


def _step_of(line: str) -> int:
    try:
        return int(json.loads(line).get("step", 0))
    except (json.JSONDecodeError, TypeError, ValueError, AttributeError):
        return 2**62  # the torn last line of a killed run: dropped with the later steps


def _plain(v: object) -> object:
    if hasattr(v, "item"):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def read_metrics(output_dir: Path) -> list[dict]:
    path = Path(output_dir) / METRICS_FILE
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()] if path.is_file() else []


def plot_learning_curves(output_dir: Path, title: str = "") -> list[Path]:
    """`train_metrics.png` (every logged training metric against the iteration) and `val_sr.png`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(output_dir)
    train = [r for r in rows if r.get("kind") == "train"]
    val = [r for r in rows if r.get("kind") == "val"]
    out = []
    keys = [k for k in (train[0] if train else {}) if k not in ("kind", "step", "frames", "seconds") and isinstance(train[0][k], (int, float))]
    if keys:
        cols = min(3, len(keys))
        n_rows = math.ceil(len(keys) / cols)
        fig, axes = plt.subplots(n_rows, cols, figsize=(4 * cols, 2.6 * n_rows), squeeze=False)
        for ax, k in zip(axes.flat, keys, strict=False):
            xs = [r["step"] for r in train if r.get(k) is not None]
            ax.plot(xs, [r[k] for r in train if r.get(k) is not None], lw=1)
            ax.set_title(k, fontsize=9)
            ax.set_xlabel("iteration", fontsize=8)
        for ax in list(axes.flat)[len(keys) :]:
            ax.axis("off")
        fig.suptitle(title, fontsize=10)
        fig.tight_layout()
        out.append(Path(output_dir) / "train_metrics.png")
        fig.savefig(out[-1], dpi=100)
        plt.close(fig)
    if val:
        fig, ax = plt.subplots(figsize=(5.5, 3.4))
        ax.plot([r["step"] for r in val], [r["sr"] for r in val], "-o", ms=3)
        ax.set_xlabel("iteration")
        ax.set_ylabel("validation SR (train scans)")
        ax.set_ylim(0, 1)
        ax.set_title(title or "validation SR")
        fig.tight_layout()
        out.append(Path(output_dir) / "val_sr.png")
        fig.savefig(out[-1], dpi=110)
        plt.close(fig)
    return out


GAUGES = (("d_auc", "D AUC, expert vs policy"), ("d_rank_auc", "D AUC, optimal vs other actions"), ("agreement", "agreement with the expert"),
          ("p_done_goal", "P(done) at goal states"), ("reward", "mean reward"), ("loss_critic", "critic loss"))  # fmt: skip


# The gauges a benchmark reports for a finished run: what D separates, and how the policy stands against the exact expert.
REPORTED_GAUGES = ("d_auc", "d_rank_auc", "agreement", "p_done_goal")


def last_quarter_gauges(rows: list[dict]) -> dict[str, float]:
    """The reported gauges' means over the last quarter of a run's training iterations (where it ended up,
    not one noisy iteration); only those the run logged."""
    train = [r for r in rows if r.get("kind") == "train"]
    tail = train[len(train) - max(1, len(train) // 4) :]
    out = {}
    for key in REPORTED_GAUGES:
        vals = [r[key] for r in tail if isinstance(r.get(key), int | float) and math.isfinite(r[key])]
        if vals:
            out[key] = sum(vals) / len(vals)
    return out


def plot_gail_gauges(output_dir: Path, title: str = "") -> Path | None:
    """`gauges.png`: validation SR (Fig. 7's shape) beside the discriminator's gauges, against frames."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(output_dir)
    train = [r for r in rows if r.get("kind") == "train"]
    val = [r for r in rows if r.get("kind") == "val"]
    if not train:
        return None
    fig, axes = plt.subplots(1, len(GAUGES) + 1, figsize=(3.1 * (len(GAUGES) + 1), 2.8))
    ax = axes[0]
    ax.plot([r["frames"] for r in val], [r["sr"] for r in val], "-o", ms=3, color="tab:green")
    ax.set_ylim(0, 1)
    ax.set_title("validation SR", fontsize=9)
    for ax, (key, label) in zip(axes[1:], GAUGES, strict=True):
        pts = [(r["frames"], r[key]) for r in train if r.get(key) is not None]
        if pts:
            ax.plot(*zip(*pts, strict=True), lw=1)
        if key in ("d_auc", "d_rank_auc"):
            ax.axhline(0.5, color="grey", lw=0.6, ls="--")
        ax.set_title(label, fontsize=9)
    for ax in axes:
        ax.set_xlabel("frames", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(output_dir) / "gauges.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
