"""The AOD task as a batched torchrl environment on tensors: a scan is a lookup table, so a step of N
robots is a handful of gathers.

Per scan, `ScanTables` holds tensors built once from the same `Scene` / `SceneTasks` code `AODEnv`
uses: the next image of every (image, move) (-1 = collision), the odometry of every move, and per
(target, image) the whole `observation.state` row (box, feasible moves, pose, distance), the in-view
and goal flags; optionally the frozen encoder's per-image features, the pixels, the CMG's per-image
view and the instance classifier's confidence. `BatchedAODEnv` concatenates the tables of its scans
and keeps per env the current image, target and step count.

The rules are `AODEnv`'s (which stays the reference, tested transition by transition, and the
evaluation env): an empty pointer is a collision (terminated, failure); the target leaving the view
terminates with failure under the strict view rule; `done` succeeds iff the target is in view within
the goal distance and ends the episode either way; `max_steps` moves truncate. Finished envs are
reset inside the batch through torchrl's partial reset (the `_reset` mask) to a task drawn from the
same task list as `AODEnv` (uniform over the env's scans, then over the scan's tasks), from the env's
own seeded generator.

Env i runs the scans i, i + N, ... when there are more scans than envs, else scan i mod S, so that
each env, like a robot living in its home, keeps one CMG per scan across its episodes (`cmg`): the
same `LongTermMemory` the gym path's `CMGObservation` uses, run beside the tensors in-process.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from aod_lerobot.avdb.instances import AVDB_INSTANCES
from aod_lerobot.avdb.poses import relative_motion
from aod_lerobot.avdb.scene import ACTIONS, DONE, MOVES, Scene
from aod_lerobot.avdb.state import BOX, DISTANCE, FEASIBLE, POSE, STATE_DIM
from aod_lerobot.avdb.tasks import SceneTasks
from aod_lerobot.errors import AODInputError

MAX_INSTANCE_ID = max(AVDB_INSTANCES.values())
# Why an episode ended, as the `failure` entry codes it (0: it did not fail).
FAILURES: tuple[str, ...] = ("", "collision", "target_lost", "done_too_far", "done_without_target", "max_steps")
FAILURE_CODE = {name: i for i, name in enumerate(FAILURES)}


@dataclass
class ScanTables:
    """One scan as lookup tables (numpy; `BatchedAODEnv` concatenates them into tensors)."""

    scene: Scene
    next_image: np.ndarray  # (images, 6) int64, -1 where the move collides
    odometry: np.ndarray  # (images, 6, 3) float64: the move's (forward, left, turn), zeros for collisions
    targets: np.ndarray  # (targets,) AVDB instance ids, the order of the per-target tables
    state: np.ndarray  # (targets, images, STATE_DIM) float32: observation.state
    in_view: np.ndarray  # (targets, images) bool
    goal: np.ndarray  # (targets, images) bool: in view within the goal distance
    tasks: np.ndarray  # (tasks, 2) int64: start image, target row
    view_features: np.ndarray | None = None  # (images, D) float32
    pixels: np.ndarray | None = None  # (images, H, W, 3) uint8
    cmg_views: np.ndarray | None = None  # (images, VIEW_FEATURE_DIM) float32: what a CMG node stores
    confidence: np.ndarray | None = None  # (targets, images) float32: the "-C" rewards' classifier confidence
    # (targets, images) int64: the exact expert's action (`optimal` strategy) from every state, -1 where
    # no goal of the target is reachable; and whether its best path from there loses the target.
    expert_action: np.ndarray | None = None
    expert_loses_view: np.ndarray | None = None

    @property
    def name(self) -> str:
        return self.scene.name

    def __len__(self) -> int:
        return len(self.next_image)


def state_table(tasks: SceneTasks, targets: Sequence[int]) -> np.ndarray:
    """(targets, images, STATE_DIM) float32: `avdb.state.state_vector` of every (image, target) at once."""
    scene = tasks.scene
    n, w, h = len(scene), *scene.image_size
    row = {int(t): k for k, t in enumerate(targets)}
    out = np.zeros((len(targets), n, STATE_DIM), dtype=np.float32)
    out[:, :, FEASIBLE] = (scene.pointers >= 0)[None]
    out[:, :, POSE] = np.stack([scene.poses[:, 0], scene.poses[:, 1], np.cos(scene.poses[:, 2]), np.sin(scene.poses[:, 2])], axis=1)[None]
    for i, boxes in enumerate(scene.boxes):
        seen = set()
        for b in boxes:  # `Scene.box_of` takes an instance's first box in the image
            k = row.get(b.instance_id)
            if k is None or k in seen:
                continue
            seen.add(k)
            out[k, i, BOX] = (b.x1 / w, b.y1 / h, b.x2 / w, b.y2 / h)
            d = float(tasks.targets[b.instance_id].distance[i])
            if np.isfinite(d):
                out[k, i, DISTANCE] = (d, 1.0)
    # The pose's cos / sin as state_vector computes them (math.cos of each heading), bit for bit.
    import math

    cs = np.array([(math.cos(b), math.sin(b)) for b in scene.poses[:, 2].tolist()], dtype=np.float32)
    out[:, :, POSE.start + 2 : POSE.stop] = cs[None]
    return out


def expert_action_table(scene: Scene, tasks: SceneTasks, targets: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """(targets, images) the optimal expert's action from every image for every target — the first move
    of an optimal path under the lexicographic cost (fewest states without the target, then fewest
    steps), `done` at a goal, -1 where no goal is reachable at all — and whether that path loses the
    target on the way (the goal is reachable only out of view)."""
    from aod_lerobot.expert.strategies import ExpertPlanner

    planner = ExpertPlanner(tasks)
    out = np.full((len(targets), len(scene)), -1, dtype=np.int64)
    loses = np.zeros((len(targets), len(scene)), dtype=bool)
    for k, t in enumerate(targets):
        cost, nxt = planner.optimal_tables(int(t))
        goal = tasks.goals(int(t))
        moves = (scene.pointers == nxt[:, None]) & (nxt[:, None] >= 0)
        has = moves.any(axis=1)
        out[k, has] = moves[has].argmax(axis=1)
        out[k, goal] = DONE
        loses[k] = np.isfinite(cost) & (cost > len(scene))  # the cost's out-of-view weight is images + 1
    return out, loses


def scan_tables(
    scene: Scene, tasks: SceneTasks, *, keep_in_view: bool = True, view_features: np.ndarray | None = None, pixels: np.ndarray | None = None,
    cmg_views: np.ndarray | None = None, confidence: np.ndarray | None = None, oracle: bool = False,
) -> ScanTables:  # fmt: skip
    """The tables of one scan. `confidence`: an (images, instance classes) table such as
    `InstanceClassifier.confidence_table` gives; the rows of this scan's targets are kept."""
    n = len(scene)
    nxt = scene.pointers.astype(np.int64)
    odo = np.zeros((n, len(MOVES), 3), dtype=np.float64)
    for i, k in zip(*np.nonzero(nxt >= 0), strict=True):
        odo[i, k] = relative_motion(scene.poses[i], scene.poses[nxt[i, k]])
    targets = np.array(sorted(tasks.targets), dtype=np.int64)
    row = {int(t): k for k, t in enumerate(targets)}
    in_view = np.stack([tasks.targets[int(t)].in_view for t in targets]) if len(targets) else np.zeros((0, n), bool)
    goal = np.stack([tasks.goals(int(t)) for t in targets]) if len(targets) else np.zeros((0, n), bool)
    task_list = [(scene.index[t.start], row[t.target_id]) for t in tasks.tasks(keep_in_view=keep_in_view)]
    for what, table in (("view_features", view_features), ("pixels", pixels), ("cmg_views", cmg_views), ("confidence", confidence)):
        if table is not None and len(table) != n:
            raise AODInputError(f"{what} of {scene.name}: {len(table)} rows for {n} images")
    conf = None
    if confidence is not None:
        conf = np.zeros((len(targets), n), dtype=np.float32)
        for k, t in enumerate(targets):
            if t < confidence.shape[1]:
                conf[k] = confidence[:, t]
    return ScanTables(
        scene, nxt, odo, targets, state_table(tasks, targets), in_view, goal, np.asarray(task_list, dtype=np.int64).reshape(-1, 2),
        None if view_features is None else np.asarray(view_features, dtype=np.float32), pixels,
        None if cmg_views is None else np.asarray(cmg_views, dtype=np.float32), conf,
        *(expert_action_table(scene, tasks, targets) if oracle else (None, None)),
    )  # fmt: skip


def load_tables(
    scans: Sequence[str | Path], *, resolution: tuple[int, int] = (160, 90), goal_distance: float = 1.0, keep_in_view: bool = True,
    view_features: Mapping[str, np.ndarray] | None = None, pixels: bool = False, cmg_views: bool = False, classifier: object | None = None,
    oracle: bool = False,
) -> list[ScanTables]:  # fmt: skip
    """The tables of `scans`, loaded by the same code as `AODEnv`'s (`LoadedScan`): pixels decoded and
    resized once per scan when the tables keep them or the CMG's views need them. `classifier`: an
    `InstanceClassifier` whose confidence the "-C" rewards read."""
    from aod_lerobot.avdb.scene import find_scans
    from aod_lerobot.cmg.features import view_feature
    from aod_lerobot.envs.aod_env import LoadedScan

    out = []
    for path in find_scans(list(scans)):
        scan = LoadedScan(path, tuple(resolution), goal_distance, keep_in_view)
        feats = None
        if view_features is not None:
            if scan.scene.name not in view_features:
                raise AODInputError(f"image_features: no per-image features for scan {scan.scene.name}")
            feats = view_features[scan.scene.name]
        px = scan.pixels if (pixels or cmg_views) else None
        out.append(scan_tables(
            scan.scene, scan.tasks, keep_in_view=keep_in_view, view_features=feats, pixels=px if pixels else None,
            cmg_views=np.stack([view_feature(p) for p in px]) if cmg_views else None,
            confidence=classifier.confidence_table(scan.scene) if classifier is not None else None, oracle=oracle,
        ))  # fmt: skip
    return out


def scan_groups(n_envs: int, n_scans: int) -> list[list[int]]:
    """The scans each env samples its tasks from: scans i, i + N, ... (more scans than envs), else scan i mod S."""
    return [list(range(i, n_scans, n_envs)) or [i % n_scans] for i in range(n_envs)]


class BatchedAODEnv(EnvBase):
    """`batch_size=[num_envs]` AOD envs over `tables` (see the module docstring).

    Observation keys are the ones the policies read, as the gym path's transforms name them:
    `observation.state` (16,), `observation.target_id` (1,), `observation.view_features` (D,) with
    per-image features, `pixels` (H, W, 3) uint8 with pixels, `observation.cmg` (150,) with `cmg`,
    `expert_action` (1,), `expert_loses_view` (1,) and `image_index` (1,) with tables built with the
    oracle (the exact expert's action, -1: none; whether its path loses the target; the global image);
    `is_success` and `failure` (an index into `FAILURES`) say how a step ended. `reward` is the
    success reward (1 for a correct `done`), or the deep-RL rewards of `reward` (`envs.rewards`).

    A reset tensordict may carry `task_index` (N,): the row of `task_table` each reset env starts
    (the parity tests and evaluation-style rollouts set tasks so); otherwise tasks are sampled.
    """

    _supports_set_state = False

    def __init__(
        self, tables: Sequence[ScanTables], num_envs: int, *, max_steps: int = 100, keep_in_view: bool = True, reward: object | None = None,
        cmg: object | None = None, seed: int = 0, device: str | torch.device = "cpu",
    ) -> None:  # fmt: skip
        super().__init__(batch_size=torch.Size([num_envs]), device=device)
        if not tables:
            raise AODInputError("the batched env needs at least one scan")
        self.tables = list(tables)
        self.max_steps, self.keep_in_view = int(max_steps), bool(keep_in_view)
        self.num_envs = int(num_envs)
        offsets = np.cumsum([0] + [len(t) for t in self.tables])
        self.image_offset = torch.as_tensor(offsets[:-1], dtype=torch.long)
        # Global image index g = image_offset[scan] + local index; a (target, image) pair p = pair_offset[scan] + row * images + local.
        pair_counts = [len(t.targets) * len(t) for t in self.tables]
        pair_offsets = np.cumsum([0] + pair_counts)
        nxt = [np.where(t.next_image >= 0, t.next_image + offsets[s], -1) for s, t in enumerate(self.tables)]
        self.next_image = torch.as_tensor(np.concatenate(nxt), dtype=torch.long)
        self.odometry = torch.as_tensor(np.concatenate([t.odometry for t in self.tables]), dtype=torch.float64)
        self.state = torch.as_tensor(np.concatenate([t.state.reshape(-1, STATE_DIM) for t in self.tables]))
        self.in_view = torch.as_tensor(np.concatenate([t.in_view.reshape(-1) for t in self.tables]))
        self.goal = torch.as_tensor(np.concatenate([t.goal.reshape(-1) for t in self.tables]))
        self.pair_target_id = torch.as_tensor(np.concatenate([np.repeat(t.targets, len(t)) for t in self.tables]), dtype=torch.long)
        # Tasks of all scans: (scan, start image global, pair base of the target: pair of image g is base + g).
        rows = []
        self.task_offset = torch.zeros(len(self.tables) + 1, dtype=torch.long)
        for s, t in enumerate(self.tables):
            base = pair_offsets[s] + t.tasks[:, 1] * len(t) - offsets[s]
            rows.append(np.stack([np.full(len(t.tasks), s), t.tasks[:, 0] + offsets[s], base], axis=1))
            self.task_offset[s + 1] = self.task_offset[s] + len(t.tasks)
        self.task_table = torch.as_tensor(np.concatenate(rows), dtype=torch.long).reshape(-1, 3)
        self.scan_of_image = torch.as_tensor(np.repeat(np.arange(len(self.tables)), [len(t) for t in self.tables]), dtype=torch.long)
        self._groups = self._make_groups(scan_groups(self.num_envs, len(self.tables)))
        self.view_features = self._stack("view_features", torch.float32)
        self.pixels = self._stack("pixels", torch.uint8)
        has_oracle = [t.expert_action is not None for t in self.tables]
        self.expert_action = torch.as_tensor(np.concatenate([t.expert_action.reshape(-1) for t in self.tables])) if all(has_oracle) else None
        self.expert_loses_view = torch.as_tensor(np.concatenate([t.expert_loses_view.reshape(-1) for t in self.tables])) if all(has_oracle) else None
        self.reward_fn = reward
        if reward is not None:
            reward.bind(self)
        self.cmg = cmg
        if cmg is not None:
            cmg.bind(self)
        self._make_specs()
        # Per env: current global image, pair base of its target, steps so far.
        self._image = torch.zeros(self.num_envs, dtype=torch.long)
        self._base = torch.zeros(self.num_envs, dtype=torch.long)
        self._steps = torch.zeros(self.num_envs, dtype=torch.long)
        self._rng = torch.Generator()
        self._set_seed(seed)

    # -- construction ---------------------------------------------------------------------------
    def _stack(self, field: str, dtype: torch.dtype) -> torch.Tensor | None:
        have = [getattr(t, field) is not None for t in self.tables]
        if not any(have):
            return None
        if not all(have):
            missing = [t.name for t in self.tables if getattr(t, field) is None]
            raise AODInputError(f"{field}: none for scan(s) {', '.join(missing)}")
        shapes = {getattr(t, field).shape[1:] for t in self.tables}
        if len(shapes) != 1:
            raise AODInputError(f"{field}: scans have different shapes {sorted(shapes)}")
        return torch.as_tensor(np.concatenate([getattr(t, field) for t in self.tables]), dtype=dtype)

    def _make_groups(self, groups: list[list[int]]) -> tuple[torch.Tensor, torch.Tensor]:
        """Per env its scans with tasks (padded) and how many: sampling is uniform over those, as AODEnv's."""
        counts = (self.task_offset[1:] - self.task_offset[:-1]).tolist()
        usable = [s for s in range(len(self.tables)) if counts[s] > 0]
        if not usable:
            raise AODInputError(f"no valid task in scans {[t.name for t in self.tables]}")
        groups = [[s for s in g if counts[s] > 0] or usable for g in groups]
        width = max(len(g) for g in groups)
        table = torch.tensor([g + [g[0]] * (width - len(g)) for g in groups], dtype=torch.long)
        return table, torch.tensor([len(g) for g in groups], dtype=torch.long)

    def _make_specs(self) -> None:
        n = self.batch_size
        obs = {
            "observation.state": Unbounded(shape=(*n, STATE_DIM), dtype=torch.float32),
            "observation.target_id": Bounded(0, MAX_INSTANCE_ID, shape=(*n, 1), dtype=torch.int64),
            "is_success": Unbounded(shape=(*n, 1), dtype=torch.bool),
            "failure": Bounded(0, len(FAILURES) - 1, shape=(*n, 1), dtype=torch.int64),
        }
        if self.view_features is not None:
            obs["observation.view_features"] = Unbounded(shape=(*n, self.view_features.shape[1]), dtype=torch.float32)
        if self.pixels is not None:
            obs["pixels"] = Bounded(0, 255, shape=(*n, *self.pixels.shape[1:]), dtype=torch.uint8)
        if self.cmg is not None:
            obs["observation.cmg"] = self.cmg.spec(n)
        if self.expert_action is not None:
            obs["expert_action"] = Bounded(-1, len(ACTIONS) - 1, shape=(*n, 1), dtype=torch.int64)
            obs["expert_loses_view"] = Categorical(2, shape=(*n, 1), dtype=torch.bool)
            obs["image_index"] = Bounded(0, len(self.next_image) - 1, shape=(*n, 1), dtype=torch.int64)
        self.observation_spec = Composite(obs, shape=n)
        self.action_spec = Categorical(len(ACTIONS), shape=n, dtype=torch.int64)
        self.reward_spec = Unbounded(shape=(*n, 1), dtype=torch.float32)
        self.done_spec = Composite(
            {k: Categorical(2, shape=(*n, 1), dtype=torch.bool) for k in ("done", "terminated", "truncated")}, shape=n
        )  # fmt: skip

    # -- what an env sees -----------------------------------------------------------------------
    def pair(self, image: torch.Tensor | None = None, env: torch.Tensor | slice = slice(None)) -> torch.Tensor:
        """The (target, image) pair index of each env's target at `image` (default: its current image)."""
        return self._base[env] + (self._image[env] if image is None else image)

    @property
    def current_image(self) -> torch.Tensor:
        """(N,) each env's current image, as a global index (`image_name` turns it into a scan and a name)."""
        return self._image.clone()

    @property
    def target_id(self) -> torch.Tensor:
        return self.pair_target_id[self.pair()]

    @property
    def steps(self) -> torch.Tensor:
        return self._steps.clone()

    def image_name(self, image: int) -> tuple[str, str]:
        s = int(self.scan_of_image[image])
        return self.tables[s].name, self.tables[s].scene.image_names[image - int(self.image_offset[s])]

    def task_index(self, scan: str, start: str, target: str | int) -> int:
        """The row of `task_table` of (scan, start image name, target name or id)."""
        s = next((k for k, t in enumerate(self.tables) if t.name == scan), None)
        if s is None:
            raise AODInputError(f"no scan {scan!r}; scans: {[t.name for t in self.tables]}")
        t = self.tables[s]
        tid = target if isinstance(target, int) else t.scene.instance_map.get(target, -1)
        rows = np.nonzero(t.targets == tid)[0]
        hit = np.nonzero((t.tasks[:, 0] == t.scene.index.get(start, -1)) & (rows.size > 0) & (t.tasks[:, 1] == (rows[0] if rows.size else -1)))[0]
        if hit.size == 0:
            raise AODInputError(f"{scan}: ({start}, {target}) is not one of the scan's tasks")
        return int(self.task_offset[s]) + int(hit[0])

    def _observation(self, out: TensorDictBase) -> TensorDictBase:
        pair = self.pair()
        out.set("observation.state", self.state[pair])
        out.set("observation.target_id", self.pair_target_id[pair].unsqueeze(-1))
        if self.view_features is not None:
            out.set("observation.view_features", self.view_features[self._image])
        if self.pixels is not None:
            out.set("pixels", self.pixels[self._image])
        if self.expert_action is not None:
            out.set("expert_action", self.expert_action[pair].unsqueeze(-1))
            out.set("expert_loses_view", self.expert_loses_view[pair].unsqueeze(-1))
            out.set("image_index", self._image.unsqueeze(-1))
        return out

    # -- torchrl API ----------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._rng.manual_seed(int(seed) if seed is not None else int(torch.empty((), dtype=torch.int64).random_().item()))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: object) -> TensorDictBase:
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        envs = torch.arange(self.num_envs) if mask is None else mask.reshape(-1).nonzero().squeeze(-1)
        given = tensordict.get("task_index", None) if tensordict is not None else None
        if given is not None:
            task = given.reshape(-1).long()[envs]
        else:
            table, counts = self._groups
            pick = (torch.rand(len(envs), generator=self._rng) * counts[envs]).long()
            scan = table[envs, pick]
            n_tasks = self.task_offset[scan + 1] - self.task_offset[scan]
            task = self.task_offset[scan] + (torch.rand(len(envs), generator=self._rng) * n_tasks).long()
        row = self.task_table[task]
        self._image[envs] = row[:, 1]
        self._base[envs] = row[:, 2]
        self._steps[envs] = 0
        out = TensorDict({}, batch_size=self.batch_size, device=self.device)
        self._observation(out)
        zeros = torch.zeros((*self.batch_size, 1), dtype=torch.bool)
        out.update({"done": zeros, "terminated": zeros.clone(), "truncated": zeros.clone(), "is_success": zeros.clone(),
                    "failure": torch.zeros((*self.batch_size, 1), dtype=torch.long)})  # fmt: skip
        if self.reward_fn is not None:
            self.reward_fn.reset(envs)
        if self.cmg is not None:
            out.set("observation.cmg", self.cmg.reset(envs))
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").reshape(-1).long()
        if (action < 0).any() or (action >= len(ACTIONS)).any():
            raise ValueError(f"actions must be in 0..{len(ACTIONS) - 1}, got {action.tolist()}")
        if self.cmg is not None:
            self.cmg.record(action)
        before = self._image
        is_done = action == DONE
        move = action.clamp(max=len(MOVES) - 1)
        nxt = self.next_image[before, move]
        collision = ~is_done & (nxt < 0)
        moved = ~is_done & ~collision
        after = torch.where(moved, nxt, before)
        pair_before, pair_after = self._base + before, self._base + after
        success = is_done & self.goal[pair_before]
        lost = moved & ~self.in_view[pair_after] if self.keep_in_view else torch.zeros_like(moved)
        self._steps = self._steps + 1
        self._image = after
        terminated = is_done | collision | lost
        truncated = ~terminated & (self._steps >= self.max_steps)
        failure = torch.zeros_like(action)
        failure[collision] = FAILURE_CODE["collision"]
        failure[lost] = FAILURE_CODE["target_lost"]
        failure[is_done & ~success] = torch.where(self.in_view[pair_before], FAILURE_CODE["done_too_far"], FAILURE_CODE["done_without_target"])[
            is_done & ~success
        ]
        failure[truncated] = FAILURE_CODE["max_steps"]
        out = TensorDict({}, batch_size=self.batch_size, device=self.device)
        self._observation(out)
        reward = success.to(torch.float32)
        if self.reward_fn is not None:
            reward = self.reward_fn.step(action, success, collision, lost, pair_after)
        done = terminated | truncated
        out.update({"reward": reward.unsqueeze(-1), "done": done.unsqueeze(-1), "terminated": terminated.unsqueeze(-1),
                    "truncated": truncated.unsqueeze(-1), "is_success": success.unsqueeze(-1), "failure": failure.unsqueeze(-1)})  # fmt: skip
        if self.cmg is not None:
            odometry = torch.where(moved[:, None], self.odometry[before, move], torch.zeros(3, dtype=torch.float64))
            out.set("observation.cmg", self.cmg.step(done, success, failure, odometry))
        return out
