"""Expert trajectories and their JSON-lines file: one trajectory a line."""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import asdict, dataclass
from pathlib import Path

from aod_lerobot.atomic import atomic_path
from aod_lerobot.avdb.scene import ACTIONS, MOVES, Scene
from aod_lerobot.errors import AODInputError

_KEYS = ("scene", "target", "target_id", "start", "images", "actions")


@dataclass
class Trajectory:
    """`images[i]` is the state where `actions[i]` is taken; the last action is `done`."""

    scene: str
    target: str
    target_id: int
    start: str
    images: list[str]
    actions: list[str]

    def __len__(self) -> int:
        return len(self.actions)

    @classmethod
    def from_path(cls, scene: Scene, target: str, target_id: int, path: list[int]) -> Trajectory:
        names = scene.image_names
        actions = [action_between(scene, u, v) for u, v in zip(path[:-1], path[1:], strict=True)] + ["done"]
        return cls(scene.name, target, target_id, names[path[0]], [names[i] for i in path], actions)


def action_between(scene: Scene, u: int, v: int) -> str:
    for k, j in enumerate(scene.pointers[u]):
        if j == v:
            return MOVES[k]
    raise ValueError(f"{scene.name}: no move from {scene.image_names[u]} to {scene.image_names[v]}")


def trajectory_meta_path(trajectories: str | Path) -> Path:
    """The sidecar beside a trajectory file: scan folders, strategy, generator and seed."""
    return Path(f"{trajectories}.meta.json")


class TrajectoryFileError(AODInputError):
    """A trajectory file or line that cannot be read; the message names the file and the line."""


def read_trajectories(path: str | Path) -> Iterator[Trajectory]:
    """Yield trajectories; a broken line raises an error naming the file and the line number."""
    path = Path(path)
    with path.open() as fh:
        for lineno, line in enumerate(fh, start=1):
            if not line.strip():
                continue
            try:
                rec = json.loads(line)
            except json.JSONDecodeError as exc:
                raise TrajectoryFileError(f"{path}, line {lineno}: not valid JSON ({exc.msg} at column {exc.colno})") from exc
            missing = [k for k in _KEYS if k not in rec] if isinstance(rec, dict) else list(_KEYS)
            if missing:
                raise TrajectoryFileError(f"{path}, line {lineno}: missing field(s) {', '.join(missing)}")
            traj = Trajectory(**{k: rec[k] for k in _KEYS})
            if len(traj.images) != len(traj.actions) or not traj.actions or traj.actions[-1] != "done":
                raise TrajectoryFileError(f"{path}, line {lineno}: field 'actions' must match 'images' one to one and end with 'done'")
            bad = [a for a in traj.actions if a not in ACTIONS]
            if bad:
                raise TrajectoryFileError(f"{path}, line {lineno}: field 'actions' has unknown action {bad[0]!r}")
            yield traj


def write_trajectories(path: str | Path, trajectories: Iterable[Trajectory]) -> int:
    """Write atomically (temporary file renamed into place); returns the number written."""
    n = 0
    with atomic_path(path) as tmp, tmp.open("w") as fh:
        for t in trajectories:
            fh.write(json.dumps(asdict(t)) + "\n")
            n += 1
    return n
