"""Building a LeRobotDataset (v3) from an expert trajectory file."""

from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from aod_lerobot import __version__
from aod_lerobot.avdb.names import scan_seed
from aod_lerobot.avdb.scene import ACTION_INDEX, ACTIONS, MOVES, find_scans, load_scene
from aod_lerobot.avdb.state import OBS_MOVE_OUTCOMES, OBS_OPTIMAL, STATE_DIM, STATE_NAMES, state_vector
from aod_lerobot.avdb.tasks import DEFAULT_GOAL_DISTANCE, SceneTasks
from aod_lerobot.cmg.features import GFE_DIM, GFEConfig
from aod_lerobot.cmg.memory import CMGConfig
from aod_lerobot.datasets.fast_writer import EpisodeColumns, ImageColumn, write_lerobot_dataset
from aod_lerobot.errors import AODInputError
from aod_lerobot.expert.information import optimal_actions
from aod_lerobot.expert.strategies import ExpertPlanner
from aod_lerobot.expert.trajectory import Trajectory, TrajectoryFileError, read_trajectories, trajectory_meta_path

AOD_META_FILE = "meta/aod_lerobot.json"
FPS = 10  # nominal: one frame per decision; AOD steps are discrete, not timed


def features(
    resolution: tuple[int, int], cmg_feature: bool = False, image_feature_dim: int | None = None, images: bool = True, optimal: bool = False,
    move_outcomes: bool = False,
) -> dict:  # fmt: skip
    w, h = resolution
    extra = {}
    if optimal:
        extra[OBS_OPTIMAL] = {"dtype": "float32", "shape": (len(ACTIONS),), "names": list(ACTIONS)}
    if move_outcomes:
        extra[OBS_MOVE_OUTCOMES] = {"dtype": "float32", "shape": (len(MOVES),), "names": list(MOVES)}
    if cmg_feature:
        extra["observation.cmg"] = {"dtype": "float32", "shape": (GFE_DIM,), "names": None}
    if image_feature_dim is not None:
        extra["observation.view_features"] = {"dtype": "float32", "shape": (image_feature_dim,), "names": None}
    if images:
        extra["observation.image"] = {"dtype": "image", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
    return extra | {
        "observation.state": {"dtype": "float32", "shape": (STATE_DIM,), "names": STATE_NAMES},
        "action": {"dtype": "int64", "shape": (1,), "names": ["action_index"]},
        "scene": {"dtype": "string", "shape": (1,), "names": None},
        "image_name": {"dtype": "string", "shape": (1,), "names": None},
    }


def card_text(meta: dict) -> str:
    layout = "\n".join(f"  - `[{i}]` {n}" for i, n in enumerate(meta["state_names"]))
    return (
        "Expert trajectories for long-term active object detection (AOD) on AVDB-format scans, "
        f"made with aod_lerobot {meta['aod_lerobot_version']}.\n\n"
        f"- **Strategy:** `{meta['strategy']}`\n"
        f"- **Scans:** {', '.join(meta['scans'])}\n"
        f"- **Scene generator:** {meta.get('generator') or 'real AVDB'} (seed {meta.get('generator_seed')})\n"
        f"- **Actions** (`action` is the index): {', '.join(f'{i} `{a}`' for i, a in enumerate(meta['actions']))}\n"
        f"- **Task** string: the target's AVDB instance name; one episode per trajectory, the last action is `done`.\n"
        f"- **`observation.state`** layout:\n{layout}\n"
        f"- **Goal distance:** {meta.get('goal_distance')} m (median valid depth inside the target box)\n"
    )


def _scan_paths(traj_file: Path, scenes: list[str | Path] | None) -> tuple[dict[str, Path], dict]:
    side = trajectory_meta_path(traj_file)
    meta = json.loads(side.read_text()) if side.is_file() else {}
    dirs = scenes if scenes else meta.get("scene_dirs")
    if not dirs:
        raise FileNotFoundError(f"{traj_file}: no --scenes given and no sidecar {side.name} naming the scan folders")
    return {p.name: p for p in find_scans(dirs)}, meta


def export_dataset(
    trajectories: str | Path, repo_id: str, root: str | Path, *, scenes: list[str | Path] | None = None,
    resolution: tuple[int, int] = (160, 90), overwrite: bool = False, progress: bool = True, cmg_feature: bool = False,
    gfe: GFEConfig | None = None, cmg_sequence_length: int = 50, seed: int = 0, image_features: str | None = None, encoder: str = "cnn",
    images: bool = True, feature_cache_dir: str | Path | None = None, writer: str = "fast", optimal: bool = False, move_outcomes: bool = False,
) -> dict:  # fmt: skip
    """Write one episode per trajectory; the folder appears at `root` only once it is complete.

    With `cmg_feature`, each frame also gets `observation.cmg`: the GFE of the CMG the robot has built
    by then, drawn the way evaluation draws it. Per scan the trajectories are put in a seeded order
    and cut into long-term sequences of `cmg_sequence_length` tasks (evaluation's tasks per scan),
    each replayed through the environment with one fresh CMG (`envs.wrappers.CMGObservation`, the same
    memory code as `CMGAgent`), the memory written after every successful one.

    With `image_features` (a saved policy folder whose encoder is taken, or a weights file for
    `encoder`), each frame also gets `observation.view_features`: that frozen encoder's features of
    the frame's image, computed once per distinct image (`policies.image_features`, cached);
    `images=False` leaves `observation.image` out. `writer`: `fast` (one pass, `fast_writer`) or
    `lerobot` (lerobot's own `add_frame` / `save_episode`, about 10x slower; same dataset).

    With `optimal`, each frame also gets `observation.optimal_actions`: 1 for every action on some optimal
    path from the frame's state to its target (the exact expert's ties; `done` alone at a goal), whatever
    strategy made the trajectory. The trajectory's own action breaks those ties one way (`optimal` takes the
    first in action order); a policy can learn the set instead (`--policy.optimal_set_loss=true`).

    With `move_outcomes`, each frame also gets `observation.move_outcomes`: per move, 1 if it is feasible
    and the target is still in view after it (the scan's graph and boxes say so for every move, not only
    the trajectory's), the label of `--policy.move_outcome_loss`."""
    if writer not in WRITERS:
        raise AODInputError(f"writer must be one of {', '.join(WRITERS)}, got {writer!r}")
    if not images and image_features is None:
        raise AODInputError("a dataset without images needs image_features")
    if image_features not in (None, "", "none"):
        _check_encoder_resolution(image_features, resolution)  # before any frame is built
    traj_file = Path(trajectories)
    root = Path(root)
    if root.exists() and not overwrite:
        raise FileExistsError(f"{root} exists (pass overwrite to replace it)")
    scans, side = _scan_paths(traj_file, scenes)
    trajs = list(read_trajectories(traj_file))
    if not trajs:
        raise TrajectoryFileError(f"{traj_file}: no trajectories")
    t0 = time.perf_counter()
    gfe = gfe or GFEConfig()
    frames = _frames(traj_file, trajs, scans, resolution, side.get("goal_distance") or DEFAULT_GOAL_DISTANCE, progress, optimal, move_outcomes)
    if cmg_feature:
        cmg = _replay_cmg_features(traj_file, trajs, scans, resolution, gfe, cmg_sequence_length, seed, progress)
        frames.values["observation.cmg"] = np.concatenate([np.stack(c) for c in cmg]).astype(np.float32)
    feature_info = None
    if image_features is not None:
        feature_info, table = _image_feature_table(frames, scans, resolution, image_features, encoder, feature_cache_dir)
        frames.values["observation.view_features"] = table
    if not images:
        frames.images.clear()
    feats = features(resolution, cmg_feature, feature_info["dim"] if feature_info else None, images, optimal, move_outcomes)
    meta = {
        "aod_lerobot_version": __version__, "actions": list(ACTIONS), "state_names": STATE_NAMES,
        "strategy": side.get("strategy", "unknown"), "generator": side.get("generator"), "generator_seed": side.get("generator_seed"),
        "goal_distance": side.get("goal_distance"), "scans": sorted({t.scene for t in trajs}), "resolution": list(resolution),
        "episodes": len(trajs), "frames": frames.num_frames, "cmg_feature": cmg_feature,
        "gfe": gfe.to_json() if cmg_feature else None, "cmg_sequence_length": cmg_sequence_length if cmg_feature else None,
        "image_features": feature_info, "images": images, "writer": writer, "optimal_actions": optimal, "move_outcomes": move_outcomes,
    }  # fmt: skip
    write_dataset(root, repo_id, feats, frames, meta, writer)
    seconds = time.perf_counter() - t0
    size = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
    return {"episodes": len(trajs), "frames": frames.num_frames, "seconds": seconds, "bytes": size, "root": str(root)}


def write_dataset(root: Path, repo_id: str, feats: dict, frames: EpisodeColumns, meta: dict, writer: str = "fast") -> Path:
    """The dataset of `frames` with its `meta/aod_lerobot.json` and card, built in a hidden temporary folder
    beside `root` and renamed into place: an interrupted write leaves nothing that looks like a dataset,
    and the stale temporary folder of a killed one is removed here first."""
    root = Path(root)
    root.parent.mkdir(parents=True, exist_ok=True)
    for stale in root.parent.glob(f".{root.name}.*.tmp"):
        shutil.rmtree(stale, ignore_errors=True)
    tmp_parent = Path(tempfile.mkdtemp(prefix=f".{root.name}.", suffix=".tmp", dir=root.parent))
    try:
        out = tmp_parent / "dataset"
        (write_lerobot_dataset if writer == "fast" else _write_with_lerobot)(out, repo_id, FPS, feats, frames)
        (out / AOD_META_FILE).write_text(json.dumps(meta, indent=2))
        _write_card(out, repo_id, meta)
        if root.exists():
            shutil.rmtree(root)
        out.rename(root)
    finally:
        shutil.rmtree(tmp_parent, ignore_errors=True)
    return root


WRITERS = ("fast", "lerobot")


def _frames(
    traj_file: Path, trajs: list[Trajectory], scans: dict[str, Path], resolution: tuple[int, int], goal_distance: float, progress: bool,
    optimal: bool = False, move_outcomes: bool = False,
) -> EpisodeColumns:  # fmt: skip
    """The dataset's columns: every frame's state, action, scan and image name (and with `optimal` the
    exact expert's optimal actions), and its image as an index into the distinct images (each decoded and
    resized once, however many episodes use it)."""
    loaded: dict[str, SceneTasks] = {}
    planners: dict[str, ExpertPlanner] = {}
    tables: dict[tuple[str, int], np.ndarray] = {}  # (scan, target) -> (N, 7) optimal flags, one Dijkstra each
    best: list[np.ndarray] = []
    outcomes: list[np.ndarray] = []
    image_ids: dict[tuple[str, str], int] = {}
    distinct: list[np.ndarray] = []
    states, actions, scene_col, name_col, index = [], [], [], [], []
    for lineno, t in enumerate(tqdm(trajs, desc="export", unit="episode", disable=not progress), start=1):
        if t.scene not in scans:
            raise TrajectoryFileError(f"{traj_file}, trajectory {lineno}: field 'scene' names {t.scene!r}, not among the scans {sorted(scans)}")
        tasks = loaded.get(t.scene) or loaded.setdefault(t.scene, SceneTasks(load_scene(scans[t.scene]), goal_distance))
        scene = tasks.scene
        for name, action in zip(t.images, t.actions, strict=True):
            if name not in scene.index:
                raise TrajectoryFileError(f"{traj_file}, trajectory {lineno}: field 'images' has {name!r}, not an image of {t.scene}")
            key = (t.scene, name)
            if key not in image_ids:
                image_ids[key] = len(distinct)
                distinct.append(scene.rgb_resized(name, resolution))
            index.append(image_ids[key])
            states.append(state_vector(tasks, scene.index[name], t.target_id))
            actions.append(ACTION_INDEX[action])
            scene_col.append(t.scene)
            name_col.append(name)
            if optimal:
                key = (t.scene, t.target_id)
                if key not in tables:
                    planner = planners.get(t.scene) or planners.setdefault(t.scene, ExpertPlanner(tasks))
                    tables[key] = optimal_actions(planner, t.target_id)
                best.append(tables[key][scene.index[name]])
            if move_outcomes:
                nxt = scene.pointers[scene.index[name]]
                outcomes.append((nxt >= 0) & tasks.targets[t.target_id].in_view[np.maximum(nxt, 0)])
    values = {"observation.state": np.stack(states), "action": np.array(actions, dtype=np.int64)[:, None], "scene": scene_col, "image_name": name_col}
    if optimal:
        values[OBS_OPTIMAL] = np.stack(best).astype(np.float32)
    if move_outcomes:
        values[OBS_MOVE_OUTCOMES] = np.stack(outcomes).astype(np.float32)
    return EpisodeColumns(
        lengths=np.array([len(t) for t in trajs]), tasks=[t.target for t in trajs], values=values,
        images={"observation.image": ImageColumn(np.stack(distinct), np.array(index))},
    )  # fmt: skip


def _image_feature_table(
    frames: EpisodeColumns, scans: dict[str, Path], resolution: tuple[int, int], source: str, encoder: str, cache_dir: str | Path | None,
) -> tuple[dict, np.ndarray]:  # fmt: skip
    """Per frame, the frozen encoder's features of its image (through the per-scan cache)."""
    from aod_lerobot.policies.encoders import fingerprint
    from aod_lerobot.policies.image_features import DEFAULT_CACHE, frozen_encoder, scan_features

    weights = source if source not in ("", "none") else None  # its resolution was checked before any frame was built
    enc = frozen_encoder(encoder, weights)
    tables = {}
    for name in dict.fromkeys(frames.values["scene"]):
        tables[name] = scan_features(load_scene(scans[name]), enc, resolution, cache_dir or DEFAULT_CACHE)
    rows = np.empty((frames.num_frames, enc.dim), dtype=np.float32)
    scene_index = {name: load_scene(scans[name]).index for name in tables}
    for i, (scene, image) in enumerate(zip(frames.values["scene"], frames.values["image_name"], strict=True)):
        rows[i] = tables[scene][scene_index[scene][image]]
    info = {"fingerprint": fingerprint(enc, resolution), "encoder": encoder, "weights": weights, "dim": enc.dim}
    return info, rows


def _check_encoder_resolution(weights: str | None, resolution: tuple[int, int]) -> None:
    """A saved policy's encoder learned on images of one resolution: its features of another are not what it was trained to give."""
    config = Path(weights) / "config.json" if weights else None
    if config is None or not config.is_file():
        return
    saved = json.loads(config.read_text())
    if "type" not in saved:
        return
    from lerobot.configs.policies import PreTrainedConfig

    import aod_lerobot.policies  # noqa: F401 - registers the policy types
    from aod_lerobot.policies.checks import policy_resolution

    try:
        trained = policy_resolution(PreTrainedConfig.from_pretrained(weights))
    except AODInputError:
        return  # a policy that records no resolution: nothing to compare
    if tuple(trained) != tuple(resolution):
        raise AODInputError(f"--image-features {weights}: that policy's encoder was trained at {trained[0]}x{trained[1]}, the export is at "
                            f"{resolution[0]}x{resolution[1]} (pass --resolution {trained[0]}x{trained[1]})")  # fmt: skip


def _write_with_lerobot(root: Path, repo_id: str, fps: int, feats: dict, frames: EpisodeColumns) -> None:
    """The same dataset through lerobot's own writer (the reference of the fast path)."""
    import datasets
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    datasets.disable_progress_bars()  # one bar per episode drowns our own progress bar
    ds = LeRobotDataset.create(repo_id, fps, feats, root=root, use_videos=False, image_writer_threads=4)
    try:
        i = 0
        for length, task in zip(frames.lengths, frames.tasks, strict=True):
            for _ in range(length):
                frame = {"task": task}
                for key, col in frames.images.items():
                    frame[key] = col.images[col.index[i]]
                for key, v in frames.values.items():
                    frame[key] = v[i]
                ds.add_frame(frame)
                i += 1
            ds.save_episode()
    except BaseException:
        # Flush lerobot's writer threads and buffered metadata into the temporary folder now; left to
        # garbage collection they would recreate it after it is removed.
        ds.clear_episode_buffer()
        raise
    finally:
        ds.finalize()
    # The writer's staging folder for PNGs is empty once frames are embedded in the parquet files.
    shutil.rmtree(root / "images", ignore_errors=True)


def _write_card(root: Path, repo_id: str, meta: dict) -> None:
    from lerobot.datasets.io_utils import load_info
    from lerobot.datasets.utils import create_lerobot_dataset_card

    info = load_info(root)
    card = create_lerobot_dataset_card(tags=["aod", "avdb", "active-object-detection"], dataset_info=info, license="apache-2.0", repo_id=repo_id,
                                       dataset_description=card_text(meta))  # fmt: skip
    card.save(str(root / "README.md"))


def _replay_cmg_features(
    traj_file: Path, trajs: list[Trajectory], scans: dict[str, Path], resolution: tuple[int, int], gfe: GFEConfig, sequence_length: int,
    seed: int, progress: bool,
) -> list[list[np.ndarray]]:  # fmt: skip
    """Per trajectory, the `observation.cmg` of each of its frames (see `export_dataset`)."""
    from aod_lerobot.envs.aod_env import AODEnv
    from aod_lerobot.envs.wrappers import CMGObservation

    by_scan: dict[str, list[int]] = {}
    for i, t in enumerate(trajs):
        if t.scene not in scans:
            raise TrajectoryFileError(f"{traj_file}, trajectory {i + 1}: field 'scene' names {t.scene!r}, not among the scans {sorted(scans)}")
        by_scan.setdefault(t.scene, []).append(i)
    out: list[list[np.ndarray]] = [[] for _ in trajs]
    bar = tqdm(total=len(trajs), desc="CMG feature", unit="episode", disable=not progress)
    for scan, idxs in by_scan.items():
        # The expert's few unavoidable out-of-view states must not end the replay early.
        env = CMGObservation(AODEnv([scans[scan]], resolution=resolution, keep_in_view=False, max_steps=10**6), CMGConfig(gfe=gfe),
                             sequence_length=sequence_length)  # fmt: skip
        for i in np.random.default_rng([seed, scan_seed(scan)]).permutation(idxs):
            t = trajs[i]
            obs, info = env.reset(options={"scene": scan, "start": t.start, "target": t.target})
            for name, action in zip(t.images, t.actions, strict=True):
                if info["image"] != name:
                    raise TrajectoryFileError(f"{traj_file}, trajectory {i + 1}: field 'images' has {name!r} where its actions lead to {info['image']!r}")
                out[i].append(obs["cmg"])
                obs, _, _, _, info = env.step(ACTION_INDEX[action])
            bar.update(1)
    bar.close()
    return out
