"""The robot's long-term memory over a scan's task sequence: the one implementation of the CMG's life
cycle that evaluation (`CMGAgent`), training rollouts (`envs.wrappers.CMGObservation`) and the
dataset export (`observation.cmg`) all use.

Per scan one CMG lives across the tasks; per task the robot is localised at its start, its node is
tracked by odometry, every decision is recorded, and at the end of the task the memory of actions is
written only if the task succeeded. A move that collided is remembered whatever the outcome. The
`lifelong` mode (beyond the paper) also writes, after every task, where the target was in view and,
after a failed one, the action that caused the failure (`failure_step`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from aod_lerobot.avdb.names import scan_seed
from aod_lerobot.avdb.scene import DONE, Scene
from aod_lerobot.avdb.state import BOX
from aod_lerobot.cmg.features import GFEConfig, graph_feature
from aod_lerobot.cmg.graph import CMGFileError, ContextualizedMemoryGraph
from aod_lerobot.cmg.odometry import Odometry, OdometryModel
from aod_lerobot.cmg.tracker import TaskTracker
from aod_lerobot.errors import AODInputError

Box = tuple[float, float, float, float]
CMGMode = Literal["paper", "lifelong"]
CMG_MODES: tuple[str, ...] = ("paper", "lifelong")


def box_of(agent_pos: np.ndarray) -> Box | None:
    """The normalised target box of an observation's state, None when the target is not in view."""
    box = tuple(float(v) for v in agent_pos[BOX])
    return None if box[2] <= box[0] or box[3] <= box[1] else box


@dataclass(frozen=True)
class CMGConfig:
    """How the CMG is built: odometry model and noise, the identity rule, and the graph feature."""

    odometry: OdometryModel = "measured"
    odometry_noise: float = 0.0
    view_tol: float | None = None  # None: node identity from pose alone
    gfe: GFEConfig = field(default_factory=GFEConfig)
    seed: int = 0  # odometry noise stream (per scan)
    # paper: Algorithm 1 as published (memory written after successes only); lifelong: also failures and
    # where each target was seen, for vetoes and planning on the robot's own map (`cmg.algorithm`).
    mode: CMGMode = "paper"

    def __post_init__(self) -> None:
        if self.mode not in CMG_MODES:
            raise AODInputError(f"unknown CMG mode {self.mode!r}; choose one of {', '.join(CMG_MODES)}")


class LongTermMemory:
    def __init__(self, config: CMGConfig | None = None, *, memory_dir: str | Path | None = None) -> None:
        self.config = config or CMGConfig()
        self.memory_dir = Path(memory_dir) if memory_dir else None
        if self.memory_dir is not None and self.memory_dir.is_dir():
            for stale in self.memory_dir.glob(".*.cmg.json.*.tmp"):  # left by a save that a kill interrupted
                stale.unlink(missing_ok=True)
        self.graphs: dict[str, ContextualizedMemoryGraph] = {}
        self.carried: dict[str, ContextualizedMemoryGraph] = {}  # scan -> the memory it starts from (another scan's)
        self._odometry: dict[str, Odometry] = {}
        self.cmg: ContextualizedMemoryGraph | None = None
        self.tracker: TaskTracker | None = None
        self.target = -1
        self.steps: list[tuple[int, Box | None, int]] = []
        self._box: Box | None = None

    # -- scans and tasks ----------------------------------------------------------------------
    def reset_scan(self, scene: Scene, *, keep: bool = False) -> ContextualizedMemoryGraph:
        """Switch to `scene`'s CMG. `keep=False` (evaluation) starts it from its file in `memory_dir`,
        else from the memory carried from another scan (`carry`), else afresh; `keep=True` (training
        over many episodes) goes on with the one already built."""
        if not (keep and scene.name in self.graphs):
            path = self.memory_path(scene.name)
            if path is not None and path.is_file():  # this scan's own memory, saved by an earlier run, goes on
                self.graphs[scene.name] = ContextualizedMemoryGraph.load(path, scene=scene.name)
            elif scene.name in self.carried:
                self.graphs[scene.name] = copy.deepcopy(self.carried[scene.name])
                self.graphs[scene.name].scene = scene.name
            else:
                self.graphs[scene.name] = ContextualizedMemoryGraph(scene.translation_step, scene.rotation_step, scene.name, view_tol=self.config.view_tol)
            self._odometry[scene.name] = Odometry(self.config.odometry, self.config.odometry_noise, seed=[self.config.seed, scan_seed(scene.name)])
        self.cmg = self.graphs[scene.name]
        self.odometry = self._odometry[scene.name]
        return self.cmg

    def carry(self, graph: ContextualizedMemoryGraph, scene: Scene, *, min_overlap: float = 0.8, max_view_difference: float = 0.025) -> float:
        """Start `scene`'s task sequence from `graph`, the memory built in another scan of the same home
        (the known-environment protocol). Poses are compared as they are, so both scans must share a
        frame: refused unless at least `min_overlap` of the graph's nodes stand where `scene` has a
        position, and unless the nodes' stored views look like `scene`'s images there (the median mean
        absolute difference of the 8 x 6 views at most `max_view_difference`: scan 2 of the same home,
        whose objects moved, stays far below it; another home whose grid happens to overlap, far
        above). Returns the overlap share."""
        share = frame_overlap(graph, scene)
        if share < min_overlap:
            raise CMGFileError(f"memory of scan {graph.scene!r} cannot be carried to {scene.name!r}: only {share:.0%} of its nodes stand at one of "
                               f"{scene.name}'s positions (need {min_overlap:.0%}); the two scans do not share a frame")  # fmt: skip
        diff = view_difference(graph, scene)
        if diff > max_view_difference:
            raise CMGFileError(
                f"memory of scan {graph.scene!r} cannot be carried to {scene.name!r}: its nodes' views differ from {scene.name}'s images "
                f"at the same poses by {diff:.3f} (median mean absolute difference, at most {max_view_difference}): not the same home"
            )
        self.carried[scene.name] = graph
        return share

    def start_task(self, start_pose: tuple[float, float, float], target: int) -> None:
        self.tracker = TaskTracker(self.cmg, start_pose, self.odometry)
        self.target = int(target)
        self.steps = []

    def observe(self, pixels: np.ndarray | None, agent_pos: np.ndarray, measured: np.ndarray | None = None, *, view: np.ndarray | None = None) -> int:
        """The current node, after the previous action's odometry; call once per decision (`view`:
        the view's precomputed `view_feature`, in place of `pixels`)."""
        self._box = box_of(agent_pos)
        return self.tracker.observe(pixels, measured, view=view)

    @property
    def node(self) -> int:
        return self.tracker.node

    @property
    def box(self) -> Box | None:
        return self._box

    def feature(self) -> np.ndarray:
        """The GFE of the current node (eqs. 2-3)."""
        return graph_feature(self.cmg, self.tracker.node, self.config.gfe)

    def record(self, action: int) -> None:
        self.steps.append((self.tracker.node, self._box, int(action)))
        self.tracker.acted(action)

    def end_task(self, info: dict, pixels: np.ndarray | None = None, agent_pos: np.ndarray | None = None, *, view: np.ndarray | None = None) -> None:
        """Write what the task taught (see the module docstring). `pixels` (or its `view`) and `agent_pos`:
        the observation the task ended on, which the lifelong memory places on the map when the last
        action moved the robot (with the odometry of `info`): where a move lost the target."""
        changed = False
        failure = "" if info.get("is_success") else str(info.get("failure") or "")
        if failure == "collision" and self.steps:
            node, _, action = self.steps[-1]
            self.cmg.block(node, action)
            changed = True
        if self.config.mode == "lifelong" and self.steps:
            seen = list(self.steps)
            moved = self.steps[-1][2] != DONE and failure != "collision"
            if moved and agent_pos is not None and (pixels is not None or view is not None) and info.get("odometry") is not None:
                seen.append((self.tracker.observe(pixels, info["odometry"], view=view), box_of(agent_pos), DONE))
            self.cmg.see(self.target, seen)
            cause = failure_step(self.steps, failure) if failure else None
            if cause is not None:
                node, box, action = self.steps[cause]
                self.cmg.fail(node, self.target, action, box, failure)
            changed = True
        if info.get("is_success"):
            self.cmg.commit(self.target, self.steps)
            changed = True
        self.cmg.tasks += 1
        path = self.memory_path(self.cmg.scene)
        if path is not None and changed:  # the memory survives a restart; the graph goes along with it
            self.cmg.save(path)

    def state_dict(self) -> dict:
        """Every scan's CMG and odometry stream, to resume a training run exactly (views as one tensor)."""
        import torch

        graphs = {}
        for name, g in self.graphs.items():
            data = g.to_json()
            data["features"] = torch.from_numpy(np.stack(g.features)) if g.features else torch.zeros(0, 0)
            graphs[name] = data
        return {"graphs": graphs, "odometry": {name: o.rng.bit_generator.state for name, o in self._odometry.items()}}

    def load_state_dict(self, state: dict) -> None:
        self.graphs = {name: ContextualizedMemoryGraph.from_json(data, f"training state, CMG of {name}") for name, data in state["graphs"].items()}
        for name, rng_state in state["odometry"].items():
            odo = Odometry(self.config.odometry, self.config.odometry_noise, seed=0)
            odo.rng.bit_generator.state = rng_state
            self._odometry[name] = odo

    def memory_path(self, scene: str) -> Path | None:
        return None if self.memory_dir is None else self.memory_dir / f"{scene}.cmg.json"


def failure_step(steps: list[tuple[int, Box | None, int]], failure: str) -> int | None:
    """The decision that caused a failed task: the last one where the task ended on it (done too far or
    without the target, the move that lost the target or collided); for a task that ran out of steps,
    the first move that brought the robot back to a node it had already stood on in that task (the
    loop it then went round; vetoing it breaks the loop), None when it never came back."""
    if not steps:
        return None
    if failure != "max_steps":
        return len(steps) - 1
    visited: set[int] = set()
    for i, (node, _, _) in enumerate(steps[:-1]):
        visited.add(node)
        if steps[i + 1][0] in visited:
            return i
    return None


def view_difference(graph: ContextualizedMemoryGraph, scene: Scene, sample: int = 60, seed: int = 0) -> float:
    """The median over a sample of the graph's nodes of the mean absolute difference between the node's
    stored view and the view of `scene`'s image nearest its pose (0 when no node stands near an image)."""
    from aod_lerobot.cmg.features import view_feature

    if not graph.poses:
        return 0.0
    poses = scene.poses
    nodes = np.random.default_rng(seed).permutation(len(graph))[:sample]
    diffs = []
    for n in nodes:
        x, y, b = graph.poses[n]
        dist = np.hypot(poses[:, 0] - x, poses[:, 1] - y)
        score = dist + 0.5 * np.abs(np.angle(np.exp(1j * (poses[:, 2] - b))))
        i = int(np.argmin(score))
        if dist[i] <= graph.pos_tol:
            diffs.append(float(np.abs(view_feature(scene.rgb(scene.image_names[i])) - graph.features[n]).mean()))
    return float(np.median(diffs)) if diffs else 0.0


def frame_overlap(graph: ContextualizedMemoryGraph, scene: Scene) -> float:
    """Share of the graph's nodes that stand at one of `scene`'s positions: within half the distance
    between neighbouring positions of the scan (the graph's own tolerance can be wider, since a
    diagonal move sets its step)."""
    if not graph.poses:
        return 1.0
    nodes = np.asarray(graph.poses)[:, :2]
    positions = np.unique(np.round(scene.poses[:, :2], 3), axis=0)
    if len(positions) > 1:
        gaps = np.hypot(positions[:, None, 0] - positions[None, :, 0], positions[:, None, 1] - positions[None, :, 1])
        np.fill_diagonal(gaps, np.inf)
        tol = min(graph.pos_tol, 0.5 * float(np.median(gaps.min(axis=1))))
    else:
        tol = graph.pos_tol
    d = np.hypot(nodes[:, None, 0] - positions[None, :, 0], nodes[:, None, 1] - positions[None, :, 1]).min(axis=1)
    return float((d <= tol).mean())
