"""Reading one AVDB scan folder into a `Scene`: names, floor poses, boxes, move pointers and the STN."""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import networkx as nx
import numpy as np

from aod_lerobot.avdb.errors import AVDBFormatError
from aod_lerobot.avdb.instances import AVDB_INSTANCES, INSTANCE_MAP_FILE, read_instance_map
from aod_lerobot.avdb.names import depth_name

# The shared action order: dataset, environment and policies all index actions by this tuple.
MOVES: tuple[str, ...] = ("forward", "backward", "left", "right", "rotate_ccw", "rotate_cw")
ACTIONS: tuple[str, ...] = MOVES + ("done",)
ACTION_INDEX: dict[str, int] = {a: i for i, a in enumerate(ACTIONS)}
DONE = ACTION_INDEX["done"]

RGB_DIR = "jpg_rgb"
DEPTH_DIR = "high_res_depth"
ANNOTATIONS_FILE = "annotations.json"
STRUCTS_FILE = "image_structs.mat"
PRESENT_FILE = "present_instance_names.txt"
STRUCT_FIELDS: tuple[str, ...] = (
    "image_name", "t", "R", "world_pos", "direction", "quat", "scaled_world_pos", "image_id",
    "camera_id", "cluster_id", "rotate_cw", "rotate_ccw", "translate_forward",
    "translate_backward", "translate_right", "translate_left",
)  # fmt: skip
# Fields the loader needs; the others are read through but not required.
_REQUIRED_STRUCT_FIELDS = ("image_name", "world_pos", "direction")


# The depth camera's image as the camera model's occlusion reads it: (width, height), a 30th of AVDB's 1920x1080
# (finer foresees no more: BENCHMARKS.md, "The camera's view veto").
DEPTH_GRID = (64, 36)


@dataclass(frozen=True)
class Box:
    """A target box in image pixels (inclusive-exclusive is not defined by AVDB; we keep its numbers)."""

    x1: float
    y1: float
    x2: float
    y2: float
    instance_id: int
    difficulty: int

    @property
    def width(self) -> float:
        return self.x2 - self.x1

    @property
    def height(self) -> float:
        return self.y2 - self.y1

    def as_list(self) -> list[float | int]:
        return [self.x1, self.y1, self.x2, self.y2, self.instance_id, self.difficulty]


def difficulty_of(width: float, height: float, scale: float = 1.0) -> int:
    """AVDB's size class of a box; `scale` is image width / 1920 for resized copies."""
    big, small = max(width, height), min(width, height)
    for level, (b, s) in enumerate(((300, 100), (200, 75), (100, 50), (50, 30)), start=1):
        if big > b * scale and small > s * scale:
            return level
    return 5


@dataclass
class Scene:
    """One scan of a scene, loaded without pixels; pixels and depth are read on demand."""

    root: Path
    image_names: list[str]
    poses: np.ndarray  # (N, 3): x, y in metres on the floor plane, heading beta in radians
    pointers: np.ndarray  # (N, 6) int32 indices into image_names, -1 where the move is impossible
    boxes: list[list[Box]]
    instance_map: dict[str, int]
    present_instances: list[str]
    image_size: tuple[int, int]  # (width, height) of the RGB images
    scale: float
    skipped: list[AVDBFormatError] = field(default_factory=list)
    mirrored: bool = False  # the reconstruction frame was left-handed seen from above

    @property
    def name(self) -> str:
        return self.root.name

    def __len__(self) -> int:
        return len(self.image_names)

    @cached_property
    def index(self) -> dict[str, int]:
        return {n: i for i, n in enumerate(self.image_names)}

    @cached_property
    def id_to_name(self) -> dict[int, str]:
        return {v: k for k, v in self.instance_map.items()}

    @cached_property
    def rotation_step(self) -> float:
        """Angle of one rotate_ccw, in radians, inferred from the poses."""
        diffs = self._pointer_angle_diffs(MOVES.index("rotate_ccw"))
        if diffs.size == 0:
            raise AVDBFormatError(self.root / ANNOTATIONS_FILE, "no rotate_ccw pointers to infer the rotation step from", field="rotate_ccw")
        return float(np.median(np.abs(diffs)))

    @property
    def n_rotations(self) -> int:
        return int(round(2 * math.pi / self.rotation_step))

    @cached_property
    def translation_step(self) -> float:
        """Length of one forward move, in metres, inferred from the poses."""
        k = MOVES.index("forward")
        src = np.nonzero(self.pointers[:, k] >= 0)[0]
        if src.size == 0:
            raise AVDBFormatError(self.root / ANNOTATIONS_FILE, "no forward pointers to infer the translation step from", field="forward")
        d = self.poses[self.pointers[src, k], :2] - self.poses[src, :2]
        return float(np.median(np.hypot(d[:, 0], d[:, 1])))

    @cached_property
    def move_motions(self) -> np.ndarray:
        """(moves, 3) each move's motion (forward, left in metres, turn in radians: `relative_motion`'s), the
        median over the scan's pointers of that move: what the robot's motion primitives do in this scan, for
        12 x 30-degree or 8 x 45-degree headings and any step. Zeros for a move the scan never makes."""
        out = np.zeros((len(MOVES), 3))
        for k in range(len(MOVES)):
            has = self.pointers[:, k] >= 0
            if has.any():
                out[k] = np.median(self.pointer_motions[has, k], axis=0)
        return out

    @cached_property
    def heading_of(self) -> np.ndarray:
        """(images,) each image's heading class, 0 .. n_rotations - 1: its heading rounded to the scan's lattice of
        headings (one rotation step apart, offset as the scan's own; reconstruction noise of real scans included)."""
        n = self.n_rotations
        offset = np.angle(np.exp(1j * n * self.poses[:, 2].astype(np.float64)).mean()) / n
        return np.round((self.poses[:, 2] - offset) / self.rotation_step).astype(np.int64) % n

    @cached_property
    def heading_motions(self) -> np.ndarray:
        """(images, moves, 3) the motion each move makes from each image (`move_motions`' convention): the median
        over the scan's pointers of that move from images of the same heading class (`heading_of`), since a
        primitive's motion depends on the heading (on a square grid a forward move at a diagonal heading goes
        sqrt(2) steps). What the robot's motion primitives promise at its heading before it moves, not where one
        edge of the scan ends; the move's median (`move_motions`) for a heading the scan never makes it from."""
        motions = self.pointer_motions
        heading = self.heading_of
        out = np.broadcast_to(self.move_motions, motions.shape).copy()
        for h in range(self.n_rotations):
            rows = heading == h
            for k in range(len(MOVES)):
                has = rows & (self.pointers[:, k] >= 0)
                if has.any():
                    out[rows, k] = np.median(motions[has, k], axis=0)
        return out

    @cached_property
    def pointer_motions(self) -> np.ndarray:
        """(images, moves, 3) `relative_motion` from each image to its pointer of each move (where that edge of the
        scan ends); NaN where it has none."""
        src = self.poses[:, None, :].astype(np.float64)
        dst = self.poses[np.clip(self.pointers, 0, None)].astype(np.float64)
        dx, dy = dst[..., 0] - src[..., 0], dst[..., 1] - src[..., 1]
        c, s = np.cos(src[..., 2]), np.sin(src[..., 2])
        out = np.stack([c * dx + s * dy, -s * dx + c * dy, np.angle(np.exp(1j * (dst[..., 2] - src[..., 2])))], axis=-1)
        out[self.pointers < 0] = np.nan
        return out

    def _pointer_angle_diffs(self, k: int) -> np.ndarray:
        src = np.nonzero(self.pointers[:, k] >= 0)[0]
        d = self.poses[self.pointers[src, k], 2] - self.poses[src, 2]
        return np.angle(np.exp(1j * d))

    @cached_property
    def position_of(self) -> np.ndarray:
        """Position id of every image: images joined by rotations stand at one position."""
        parent = np.arange(len(self))

        def find(i: int) -> int:
            while parent[i] != i:
                parent[i] = parent[parent[i]]
                i = parent[i]
            return i

        for k in (MOVES.index("rotate_ccw"), MOVES.index("rotate_cw")):
            for i, j in enumerate(self.pointers[:, k]):
                if j >= 0:
                    ri, rj = find(i), find(int(j))
                    if ri != rj:
                        parent[ri] = rj
        roots = np.array([find(i) for i in range(len(self))])
        _, pos = np.unique(roots, return_inverse=True)
        return pos

    @property
    def n_positions(self) -> int:
        return int(self.position_of.max()) + 1 if len(self) else 0

    @cached_property
    def stn(self) -> nx.DiGraph:
        """The scene topology network: a node per image, an edge per possible move, labelled `action`."""
        g = nx.DiGraph()
        g.add_nodes_from(self.image_names)
        names = self.image_names
        edges = [(names[i], names[j], {"action": MOVES[k]}) for k in range(len(MOVES)) for i, j in enumerate(self.pointers[:, k].tolist()) if j >= 0]
        g.add_edges_from(edges)
        return g

    def box_of(self, image: str | int, instance: int | str) -> Box | None:
        i = image if isinstance(image, int) else self.index[image]
        iid = instance if isinstance(instance, int) else self.instance_map[instance]
        for b in self.boxes[i]:
            if b.instance_id == iid:
                return b
        return None

    def rgb_path(self, image: str) -> Path:
        return self.root / RGB_DIR / image

    def depth_path(self, image: str) -> Path:
        return self.root / DEPTH_DIR / depth_name(image)

    def rgb(self, image: str) -> np.ndarray:
        """HxWx3 uint8 RGB."""
        import cv2

        bgr = cv2.imread(str(self.rgb_path(image)), cv2.IMREAD_COLOR)
        if bgr is None:
            raise AVDBFormatError(self.rgb_path(image), "cannot decode RGB image", image=image)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def rgb_resized(self, image: str, resolution: tuple[int, int]) -> np.ndarray:
        """HxWx3 uint8 RGB resized (area interpolation) to `resolution` = (W, H): what every policy,
        dataset and feature cache of a scan sees at that resolution."""
        import cv2

        return cv2.resize(self.rgb(image), tuple(resolution), interpolation=cv2.INTER_AREA)

    def depth(self, image: str) -> np.ndarray:
        """HxW uint16 depth in millimetres, 0 where there is no reading."""
        import cv2

        path = self.depth_path(image)
        d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if d is None:
            raise AVDBFormatError(path, "missing or unreadable depth image", image=image)
        if d.dtype != np.uint16 or d.ndim != 2:
            raise AVDBFormatError(path, f"depth must be 16-bit single channel, got {d.dtype} {d.shape}", image=image)
        return d

    def depth_grid(self, images: np.ndarray | list[int], size: tuple[int, int] = DEPTH_GRID) -> np.ndarray:
        """(B, height, width) float32 metres, 0 where there is no reading: these images' depth at `size` (width,
        height; nearest pixels, so no depth is averaged across an edge), each decoded once and kept (what the
        camera model's occlusion reads, `avdb.camera.occluded_share`)."""
        import cv2

        kept = self._depth_grids.setdefault(tuple(size), {})
        out = np.empty((len(images), size[1], size[0]), dtype=np.float32)
        for row, i in enumerate(np.asarray(images, dtype=np.int64).tolist()):
            if i not in kept:
                kept[i] = cv2.resize(self.depth(self.image_names[i]), tuple(size), interpolation=cv2.INTER_NEAREST).astype(np.float32) / 1000
            out[row] = kept[i]
        return out

    @cached_property
    def _depth_grids(self) -> dict[tuple[int, int], dict[int, np.ndarray]]:
        return {}

    def summary(self) -> dict[str, object]:
        n_boxes = sum(len(b) for b in self.boxes)
        present_ids = {b.instance_id for bs in self.boxes for b in bs}
        return {
            "scan": self.name,
            "images": len(self),
            "positions": self.n_positions,
            "rotations": self.n_rotations,
            "rotation_step_deg": round(math.degrees(self.rotation_step), 2),
            "translation_step_m": round(self.translation_step, 3),
            "instances": len(self.present_instances),
            "instances_with_boxes": len(present_ids),
            "boxes": n_boxes,
            "stn_edges": int((self.pointers >= 0).sum()),
            "empty_pointers": int((self.pointers < 0).sum()),
            "image_size": f"{self.image_size[0]}x{self.image_size[1]}",
            "skipped_records": len(self.skipped),
        }


class _Problems:
    """Collects format problems: raises at once in strict mode, keeps them in lenient mode."""

    def __init__(self, strict: bool) -> None:
        self.strict = strict
        self.items: list[AVDBFormatError] = []

    def __call__(self, err: AVDBFormatError) -> None:
        if self.strict:
            raise err
        self.items.append(err)


def _image_size(path: Path) -> tuple[int, int]:
    from PIL import Image

    try:
        with Image.open(path) as im:
            return im.size
    except Exception as exc:  # noqa: BLE001 - PIL raises many types for a bad file
        raise AVDBFormatError(path, f"cannot read image header: {exc}", image=path.name) from exc


def _load_structs(path: Path) -> tuple[float, dict[str, tuple[np.ndarray, np.ndarray]]]:
    """`image_structs.mat` -> (scale, {image_name: (world_pos[3], direction[3])})."""
    import scipy.io as sio

    if not path.is_file():
        raise AVDBFormatError(path, "missing camera pose file")
    try:
        mat = sio.loadmat(str(path))
    except Exception as exc:  # noqa: BLE001 - scipy raises ValueError/TypeError/OSError variously
        raise AVDBFormatError(path, f"not a readable MATLAB file: {exc}") from exc
    for key in ("image_structs", "scale"):
        if key not in mat:
            raise AVDBFormatError(path, "missing variable", field=key)
    try:
        scale = float(np.asarray(mat["scale"]).reshape(-1)[0])
    except (IndexError, TypeError, ValueError) as exc:
        raise AVDBFormatError(path, "scale must be a number", field="scale") from exc
    structs = np.asarray(mat["image_structs"])
    names = structs.dtype.names or ()
    for f in _REQUIRED_STRUCT_FIELDS:
        if f not in names:
            raise AVDBFormatError(path, f"image_structs has no field {f!r} (fields: {list(names)})", field=f)
    out: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for rec in structs.reshape(-1):
        name = np.asarray(rec["image_name"]).reshape(-1)
        if name.size == 0:
            continue
        out[str(name[0])] = (np.asarray(rec["world_pos"], dtype=float).reshape(-1), np.asarray(rec["direction"], dtype=float).reshape(-1))
    return scale, out


def load_scene(path: str | Path, *, strict: bool = True, instance_map: dict[str, int] | None = None) -> Scene:
    """Load a scan folder (e.g. `.../Home_001_1`).

    `strict=False` skips bad records instead of raising; each skipped record is kept in
    `Scene.skipped` (an `AVDBFormatError` naming file, image and field) so nothing is lost silently.
    The instance map is read from the dataset root (the scan's parent) when not given.
    """
    root = Path(path)
    if not root.is_dir():
        raise AVDBFormatError(root, "scan folder does not exist")
    problems = _Problems(strict)

    if instance_map is None:
        map_path = root.parent / INSTANCE_MAP_FILE
        instance_map = read_instance_map(map_path) if map_path.is_file() else dict(AVDB_INSTANCES)
    valid_ids = set(instance_map.values())

    ann_path = root / ANNOTATIONS_FILE
    if not ann_path.is_file():
        raise AVDBFormatError(ann_path, "missing annotations file")
    try:
        annotations = json.loads(ann_path.read_text())
    except json.JSONDecodeError as exc:
        raise AVDBFormatError(ann_path, f"bad JSON at line {exc.lineno} column {exc.colno}: {exc.msg}") from exc
    if not isinstance(annotations, dict):
        raise AVDBFormatError(ann_path, "top level must be an object keyed by image name")

    rgb_dir = root / RGB_DIR
    if not rgb_dir.is_dir():
        raise AVDBFormatError(rgb_dir, "missing RGB image folder")
    on_disk = set(os.listdir(rgb_dir))

    scale, structs = _load_structs(root / STRUCTS_FILE)
    struct_path = root / STRUCTS_FILE

    names: list[str] = []
    for name, rec in annotations.items():
        if not isinstance(rec, dict):
            problems(AVDBFormatError(ann_path, "record must be an object", image=name))
            continue
        if name not in on_disk:
            problems(AVDBFormatError(rgb_dir, "annotated image has no RGB file", image=name, field="jpg_rgb"))
            continue
        if name not in structs:
            problems(AVDBFormatError(struct_path, "image has no camera pose record", image=name, field="image_name"))
            continue
        wp, dr = structs[name]
        if wp.size != 3 or dr.size != 3 or not (np.isfinite(wp).all() and np.isfinite(dr).all()):
            problems(
                AVDBFormatError(struct_path, "world_pos and direction must be finite 3-vectors", image=name, field="world_pos" if wp.size != 3 else "direction")
            )
            continue
        names.append(name)
    if not names:
        raise AVDBFormatError(ann_path, "no usable images")
    index = {n: i for i, n in enumerate(names)}

    width, height = _image_size(rgb_dir / names[0])
    n = len(names)
    pointers = np.full((n, len(MOVES)), -1, dtype=np.int32)
    boxes: list[list[Box]] = []
    wp_all = np.empty((n, 3))
    dir_all = np.empty((n, 3))
    for i, name in enumerate(names):
        rec = annotations[name]
        wp_all[i], dir_all[i] = structs[name]
        for k, move in enumerate(MOVES):
            target = rec.get(move, "")
            if target in ("", None):
                continue
            if not isinstance(target, str) or target not in index:
                problems(AVDBFormatError(ann_path, f"points to {target!r}, which is not an image of this scan", image=name, field=move))
                continue
            pointers[i, k] = index[target]
        img_boxes: list[Box] = []
        raw = rec.get("bounding_boxes", [])
        if not isinstance(raw, list):
            problems(AVDBFormatError(ann_path, "must be a list", image=name, field="bounding_boxes"))
            raw = []
        for j, b in enumerate(raw):
            fld = f"bounding_boxes[{j}]"
            if not isinstance(b, (list, tuple)) or len(b) != 6 or not all(isinstance(v, (int, float)) for v in b):
                problems(AVDBFormatError(ann_path, f"expected [xmin, ymin, xmax, ymax, instance_id, difficulty], got {b!r}", image=name, field=fld))
                continue
            x1, y1, x2, y2, iid, diff = b
            if not (0 <= x1 < x2 <= width and 0 <= y1 < y2 <= height):
                problems(AVDBFormatError(ann_path, f"box {b[:4]} is outside the {width}x{height} image or empty", image=name, field=fld))
                continue
            if int(iid) not in valid_ids:
                problems(AVDBFormatError(ann_path, f"unknown instance id {iid}", image=name, field=fld))
                continue
            img_boxes.append(Box(float(x1), float(y1), float(x2), float(y2), int(iid), int(diff)))
        boxes.append(img_boxes)

    # Millimetres (scale) to metres; the floor plane is the reconstruction's x-z plane.
    xy = np.stack([wp_all[:, 0], wp_all[:, 2]], axis=1) * scale / 1000.0
    beta = np.arctan2(dir_all[:, 2], dir_all[:, 0])
    scene = Scene(
        root=root, image_names=names, poses=np.column_stack([xy, beta]), pointers=pointers, boxes=boxes,
        instance_map=dict(instance_map), present_instances=_read_present(root, problems), image_size=(width, height),
        scale=scale, skipped=problems.items,
    )  # fmt: skip
    # eq. (6) of the paper turns rotate_ccw by +alpha. A reconstruction whose x-z plane is mirrored
    # when seen from above turns it by -alpha; flipping the second axis makes both frames agree.
    ccw = scene._pointer_angle_diffs(MOVES.index("rotate_ccw"))
    if ccw.size and np.median(ccw) < 0:
        scene.poses[:, 1] *= -1
        scene.poses[:, 2] *= -1
        scene.mirrored = True
    return scene


def _read_present(root: Path, problems: _Problems) -> list[str]:
    path = root / PRESENT_FILE
    if not path.is_file():
        problems(AVDBFormatError(path, "missing list of present instances"))
        return []
    return [line.strip() for line in path.read_text().splitlines() if line.strip()]


def find_scans(paths: list[str | Path] | str | Path) -> list[Path]:
    """Each path is a scan folder (holds annotations.json) or a root holding scan folders."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    scans: list[Path] = []
    for p in map(Path, paths):
        if (p / ANNOTATIONS_FILE).is_file():
            scans.append(p)
        elif p.is_dir():
            found = sorted(c for c in p.iterdir() if (c / ANNOTATIONS_FILE).is_file())
            if not found:
                raise AVDBFormatError(p, f"neither a scan folder nor a root holding scan folders (no {ANNOTATIONS_FILE})")
            scans.extend(found)
        else:
            raise AVDBFormatError(p, "does not exist")
    return scans
