"""The AOD task as a gymnasium environment over one or more AVDB scans (Section III-A's rules).

- An empty pointer is a collision: terminated, failure.
- The target leaving the view: terminated, failure (`keep_in_view=False` relaxes it).
- `done` succeeds iff the target is in view within the goal distance; either way it ends the episode.
- `max_steps` moves without `done`: truncated.

With `image_features` (scan name -> an (images, D) array, e.g. a frozen encoder's per-image features
from `aod_lerobot.policies.image_features`), the observation also holds the current image's row as
`view_features`, so a policy that reads features needs no encoder during rollouts.

Each step also reports what the robot's odometry measures (`info["odometry"]`, and the `odometry`
property): the move's (forward, left, turn) in the robot's frame, from the scan's measured camera
poses of the two images; zeros for `done` and for a collision (the robot did not move).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from aod_lerobot import ENV_ID  # noqa: F401 - re-exported for older imports
from aod_lerobot.avdb.instances import AVDB_INSTANCES
from aod_lerobot.avdb.poses import relative_motion
from aod_lerobot.avdb.scene import ACTIONS, DONE, Scene, find_scans, load_scene
from aod_lerobot.avdb.state import STATE_DIM, state_vector
from aod_lerobot.avdb.tasks import DEFAULT_GOAL_DISTANCE, SceneTasks, Task
from aod_lerobot.errors import AODInputError, UnknownNameError

MAX_INSTANCE_ID = max(AVDB_INSTANCES.values())


class LoadedScan:
    """A loaded scan with its pixels decoded and resized once, and its task list."""

    def __init__(self, path: Path, resolution: tuple[int, int], goal_distance: float, keep_in_view: bool) -> None:
        self.scene: Scene = load_scene(path)
        self.tasks = SceneTasks(self.scene, goal_distance)
        self.resolution = resolution
        self._pixels: np.ndarray | None = None
        self.keep_in_view = keep_in_view
        self._task_list: list[Task] | None = None

    @property
    def pixels(self) -> np.ndarray:
        if self._pixels is None:
            w, h = self.resolution
            out = np.empty((len(self.scene), h, w, 3), dtype=np.uint8)
            for i, name in enumerate(self.scene.image_names):
                out[i] = self.scene.rgb_resized(name, self.resolution)
            self._pixels = out
        return self._pixels

    @property
    def task_list(self) -> list[Task]:
        """Tasks of the shared definition; under the strict view rule, only those some path can
        finish without losing the target (the others cannot be solved by any policy)."""
        if self._task_list is None:
            self._task_list = self.tasks.tasks(keep_in_view=self.keep_in_view)
        return self._task_list


class AODEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self, scene_dirs: list[str | Path] | str | Path, *, resolution: tuple[int, int] = (160, 90), max_steps: int = 100,
        goal_distance: float = DEFAULT_GOAL_DISTANCE, keep_in_view: bool = True, render_mode: str | None = None,
        image_features: Mapping[str, np.ndarray] | None = None,
    ) -> None:  # fmt: skip
        self.scan_paths = find_scans(scene_dirs)
        self.resolution = tuple(resolution)
        self.max_steps = max_steps
        self._max_episode_steps = max_steps  # read by lerobot-eval's rollout through VectorEnv.call
        self.goal_distance = goal_distance
        self.keep_in_view = keep_in_view
        self.render_mode = render_mode
        self._scans: dict[str, LoadedScan] = {}
        w, h = self.resolution
        obs_spaces = {
            "pixels": spaces.Box(0, 255, (h, w, 3), dtype=np.uint8),
            "agent_pos": spaces.Box(-np.inf, np.inf, (STATE_DIM,), dtype=np.float32),
            # The target's instance id (what the task string names), for policies that embed it.
            "target_id": spaces.Box(0, MAX_INSTANCE_ID, (1,), dtype=np.int64),
        }  # fmt: skip
        self.image_features = dict(image_features) if image_features is not None else None
        if self.image_features is not None:
            missing = [p.name for p in self.scan_paths if p.name not in self.image_features]
            if missing:
                raise AODInputError(f"image_features: no per-image features for scan(s) {', '.join(missing)}")
            dims = {v.shape[1] for v in self.image_features.values()}
            if len(dims) != 1:
                raise AODInputError(f"image_features: scans have features of different sizes {sorted(dims)}")
            obs_spaces["view_features"] = spaces.Box(-np.inf, np.inf, (dims.pop(),), dtype=np.float32)
        self.observation_space = spaces.Dict(obs_spaces)
        self.action_space = spaces.Discrete(len(ACTIONS))
        self._scan: LoadedScan | None = None
        self._cur = -1
        self._target = 0
        self._target_name = ""
        self._steps = 0
        self._odometry = np.zeros(3)

    # -- scans and tasks -----------------------------------------------------------------------
    def scan(self, name: str) -> LoadedScan:
        if name not in self._scans:
            path = next((p for p in self.scan_paths if p.name == name), None)
            if path is None:
                raise UnknownNameError(f"no scan {name!r}; scans: {[p.name for p in self.scan_paths]}")
            self._scans[name] = LoadedScan(path, self.resolution, self.goal_distance, self.keep_in_view)
        return self._scans[name]

    @property
    def scene(self) -> Scene:
        assert self._scan is not None, "call reset() first"
        return self._scan.scene

    @property
    def scene_tasks(self) -> SceneTasks:
        assert self._scan is not None, "call reset() first"
        return self._scan.tasks

    @property
    def task_list(self) -> list[Task]:
        """The tasks this env samples from in its current scan (see `LoadedScan.task_list`)."""
        assert self._scan is not None, "call reset() first"
        return self._scan.task_list

    @property
    def current_image(self) -> int:
        return self._cur

    @property
    def target_id(self) -> int:
        return self._target

    @property
    def task_description(self) -> str:
        """The task string policies see: the target's instance name (as in the dataset)."""
        return self._target_name

    task = task_description  # lerobot's rollout asks for either name

    @property
    def odometry(self) -> np.ndarray:
        """The last step's measured motion (forward, left, turn); zeros after a reset."""
        return self._odometry.copy()

    def _observation(self) -> dict[str, np.ndarray]:
        # A copy: gymnasium requires fresh observation data per call (users keep what they get).
        obs = {"pixels": self._scan.pixels[self._cur].copy(), "agent_pos": state_vector(self._scan.tasks, self._cur, self._target),
               "target_id": np.array([self._target], dtype=np.int64)}  # fmt: skip
        if self.image_features is not None:
            table = self.image_features[self._scan.scene.name]
            if len(table) != len(self._scan.scene):
                raise AODInputError(f"image_features of {self._scan.scene.name}: {len(table)} rows for {len(self._scan.scene)} images")
            obs["view_features"] = np.asarray(table[self._cur], dtype=np.float32)
        return obs

    def _info(self, success: bool = False, failure: str | None = None) -> dict[str, Any]:
        t = self._scan.tasks.targets.get(self._target)
        dist = float(t.distance[self._cur]) if t is not None else float("nan")
        return {
            "scene": self.scene.name, "image": self.scene.image_names[self._cur], "target": self._target_name,
            "distance": dist, "is_success": success, "failure": failure or "", "steps": self._steps,
            "odometry": self._odometry.copy(),
        }  # fmt: skip

    # -- gymnasium API -------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[dict, dict]:
        super().reset(seed=seed)
        options = dict(options or {})
        scan_name = options.get("scene")
        if "start" in options and "target" in options:
            if scan_name is None:
                scan_name = next((p.name for p in self.scan_paths if options["start"] in self.scan(p.name).scene.index), None)
                if scan_name is None:
                    raise UnknownNameError(f"start image {options['start']!r} is in none of the scans")
            self._scan = self.scan(scan_name)
            info = self._scan.tasks.target(options["target"])
            self._cur = self._scan.scene.index[options["start"]]
            self._target, self._target_name = info.instance_id, info.name
        else:
            names = [scan_name] if scan_name else [p.name for p in self.scan_paths]
            order = self.np_random.permutation(len(names))
            for k in order:
                scan = self.scan(names[int(k)])
                if scan.task_list:
                    break
            else:
                raise RuntimeError(f"no valid task in scans {names}")
            task = scan.task_list[int(self.np_random.integers(len(scan.task_list)))]
            self._scan = scan
            self._cur = scan.scene.index[task.start]
            self._target, self._target_name = task.target_id, task.target
        self._steps = 0
        self._odometry = np.zeros(3)
        return self._observation(), self._info()

    def step(self, action: int) -> tuple[dict, float, bool, bool, dict]:
        arr = np.asarray(action)
        # lerobot's rollout hands a (1,) array per sub-env: accept any one-element action.
        if arr.size != 1 or not np.issubdtype(arr.dtype, np.integer) or not self.action_space.contains(int(arr.reshape(-1)[0])):
            raise ValueError(f"action {action!r} is not in {self.action_space}")
        a = int(arr.reshape(-1)[0])
        self._steps += 1
        self._odometry = np.zeros(3)
        t = self._scan.tasks.targets.get(self._target)
        if a == DONE:
            in_view = t is not None and bool(t.in_view[self._cur])
            ok = in_view and bool(t.distance[self._cur] <= self.goal_distance)
            reason = None if ok else ("done_without_target" if not in_view else "done_too_far")
            return self._observation(), float(ok), True, False, self._info(ok, reason)
        nxt = int(self._scan.scene.pointers[self._cur, a])
        if nxt < 0:
            return self._observation(), 0.0, True, False, self._info(False, "collision")
        self._odometry = relative_motion(self._scan.scene.poses[self._cur], self._scan.scene.poses[nxt])
        self._cur = nxt
        if self.keep_in_view and (t is None or not t.in_view[nxt]):
            return self._observation(), 0.0, True, False, self._info(False, "target_lost")
        if self._steps >= self.max_steps:
            return self._observation(), 0.0, False, True, self._info(False, "max_steps")
        return self._observation(), 0.0, False, False, self._info()

    def render(self) -> np.ndarray | None:
        if self.render_mode == "rgb_array" and self._scan is not None:
            return self._scan.pixels[self._cur].copy()
        return None
