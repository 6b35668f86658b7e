"""Synthetic AVDB homes: robot positions on the free floor, move pointers, rendering, scan folders."""

from __future__ import annotations

import json
import math
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from aod_lerobot import __version__
from aod_lerobot.avdb.camera import AVDB_WIDTH
from aod_lerobot.avdb.names import ImageName, scan_folder_name
from aod_lerobot.avdb.scene import MOVES, difficulty_of
from aod_lerobot.avdb.synth.layout import CAMERA_HEIGHT, HomeLayout, make_layout, rearrange
from aod_lerobot.avdb.synth.render import Camera, Renderer, boxes_from_instances, depth_to_mm
from aod_lerobot.avdb.writer import ImageRecord, ScanWriter, write_pixels
from aod_lerobot.errors import AODInputError, UnknownNameError

LAYOUT_FILE = "synth_layout.json"  # sidecar, not part of AVDB: readers ignore it, `scenes show` draws walls from it
GENERATOR = f"aod_lerobot.synth {__version__}"

# Eight grid neighbours ordered by angle, so that opposite directions sit 4 apart and ties break
# the same way both ways (forward then backward returns).
_NEIGHBOURS = [(1, 0), (1, 1), (0, 1), (-1, 1), (-1, 0), (-1, -1), (0, -1), (1, -1)]
_MOVE_OFFSET = {"forward": 0.0, "backward": math.pi, "left": math.pi / 2, "right": -math.pi / 2}


@dataclass
class SynthConfig:
    size: tuple[float, float] = (5.4, 4.2)  # home footprint, metres
    rotations: int = 12  # images per position (AVDB: 12 x 30 degrees)
    resolution: tuple[int, int] = (320, 180)
    spacing: float = 0.3  # metres between neighbouring positions, like AVDB
    robot_radius: float = 0.18
    n_objects: int = 10
    min_box_pixels: int = 4
    jpeg_quality: int = 92
    # False: plain walls (one colour for every room), floor and ceiling, so that views of different
    # places look alike, as in homes with bare walls; objects keep their appearance.
    textured: bool = True

    def to_json(self) -> dict:
        return asdict(self)


@dataclass
class Grid:
    xy: np.ndarray  # (P, 2) positions in metres
    ij: np.ndarray  # (P, 2) integer grid coordinates
    lookup: dict[tuple[int, int], int] = field(default_factory=dict)


def _clearance(layout: HomeLayout, pts: np.ndarray) -> np.ndarray:
    """Distance from each point to the nearest obstacle footprint (walls and furniture)."""
    rects = np.array([b.footprint for b in layout.obstacles])
    dx = np.maximum(np.maximum(rects[None, :, 0] - pts[:, None, 0], 0), pts[:, None, 0] - rects[None, :, 2])
    dy = np.maximum(np.maximum(rects[None, :, 1] - pts[:, None, 1], 0), pts[:, None, 1] - rects[None, :, 3])
    return np.hypot(dx, dy).min(axis=1)


def robot_grid(layout: HomeLayout, cfg: SynthConfig) -> Grid:
    """Positions on a `spacing` grid where the robot fits, reduced to the largest connected area."""
    W, D = layout.size
    s = cfg.spacing
    xs = np.arange(s / 2, W, s)
    ys = np.arange(s / 2, D, s)
    ii, jj = np.meshgrid(np.arange(len(xs)), np.arange(len(ys)), indexing="ij")
    ij = np.stack([ii.ravel(), jj.ravel()], axis=1)
    xy = np.stack([xs[ij[:, 0]], ys[ij[:, 1]]], axis=1)
    free = _clearance(layout, xy) >= cfg.robot_radius
    ij, xy = ij[free], xy[free]
    lookup = {(int(a), int(b)): k for k, (a, b) in enumerate(ij)}
    # Connected components over free moves; keep the largest, as a real scan covers one reachable area.
    parent = list(range(len(ij)))

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for k, (a, b) in enumerate(ij):
        for di, dj in _NEIGHBOURS[:4]:
            m = lookup.get((int(a) + di, int(b) + dj))
            if m is not None and _segment_free(layout, xy[k], xy[m], cfg.robot_radius):
                parent[find(k)] = find(m)
    roots = np.array([find(k) for k in range(len(ij))])
    if roots.size == 0:
        raise ValueError("no free floor for the robot in this layout")
    best = np.bincount(roots).argmax()
    keep = roots == best
    ij, xy = ij[keep], xy[keep]
    return Grid(xy=xy, ij=ij, lookup={(int(a), int(b)): k for k, (a, b) in enumerate(ij)})


def _segment_free(layout: HomeLayout, a: np.ndarray, b: np.ndarray, radius: float) -> bool:
    pts = a[None, :] + np.linspace(0, 1, 5)[:, None] * (b - a)[None, :]
    return bool((_clearance(layout, pts) >= radius).all())


def build_pointers(layout: HomeLayout, grid: Grid, cfg: SynthConfig) -> np.ndarray:
    """(P, R, 6) image indices (p * R + k) of every move, -1 where the move collides."""
    R = cfg.rotations
    P = len(grid.xy)
    out = np.full((P, R, len(MOVES)), -1, dtype=np.int64)
    nb_angle = np.array([math.atan2(dj, di) for di, dj in _NEIGHBOURS])
    seg_cache: dict[tuple[int, int], bool] = {}
    for p in range(P):
        i, j = (int(v) for v in grid.ij[p])
        for k in range(R):
            beta = 2 * math.pi * k / R
            out[p, k, MOVES.index("rotate_ccw")] = p * R + (k + 1) % R
            out[p, k, MOVES.index("rotate_cw")] = p * R + (k - 1) % R
            for move, off in _MOVE_OFFSET.items():
                err = np.abs(np.angle(np.exp(1j * (beta + off - nb_angle))))
                n = int(np.argmin(err))
                if err[n] > math.pi / 8 + 1e-9:
                    continue
                q = grid.lookup.get((i + _NEIGHBOURS[n][0], j + _NEIGHBOURS[n][1]))
                if q is None:
                    continue
                key = (min(p, q), max(p, q))
                if key not in seg_cache:
                    seg_cache[key] = _segment_free(layout, grid.xy[p], grid.xy[q], cfg.robot_radius)
                if seg_cache[key]:
                    out[p, k, MOVES.index(move)] = q * R + k
    return out


_WORKER: dict = {}


def _init_worker(layout_json: dict, resolution: tuple[int, int], textured: bool = True, worker: bool = False) -> None:
    if worker:
        from aod_lerobot.procs import die_with_parent

        die_with_parent()
    _WORKER["renderer"] = Renderer(HomeLayout.from_json(layout_json), Camera(*resolution), textured=textured)


def _render_chunk(args: tuple) -> list[tuple[str, list[list[int]]]]:
    scan_dir, jobs, min_pixels, quality = args
    renderer: Renderer = _WORKER["renderer"]
    scale = renderer.camera.width / AVDB_WIDTH
    out = []
    for name, x, y, beta in jobs:
        r = renderer.render(x, y, beta)
        write_pixels(Path(scan_dir), name, r.rgb, depth_to_mm(r.depth_m), quality)
        boxes = [
            [x1, y1, x2, y2, iid, difficulty_of(x2 - x1, y2 - y1, scale)]
            for iid, (x1, y1, x2, y2, _) in sorted(boxes_from_instances(r.instance, min_pixels).items())
        ]
        out.append((name, boxes))
    return out


def generate_scan(
    root: str | Path, layout: HomeLayout, home_number: int, scan: int, cfg: SynthConfig, *,
    workers: int | None = None, overwrite: bool = False, seed: int | None = None, progress: bool = True,
) -> Path:  # fmt: skip
    """Render every position and heading of `layout` and write the scan folder `Home_NNN_S`."""
    grid = robot_grid(layout, cfg)
    ptr = build_pointers(layout, grid, cfg)
    R = cfg.rotations
    names = [str(ImageName(0, home_number, scan, idx + 1, 1, 1)) for idx in range(len(grid.xy) * R)]
    scan_name = scan_folder_name(0, home_number, scan)
    writer = ScanWriter(root, scan_name, overwrite=overwrite)
    jobs = [(names[p * R + k], float(grid.xy[p, 0]), float(grid.xy[p, 1]), 2 * math.pi * k / R) for p in range(len(grid.xy)) for k in range(R)]
    chunk = max(R, 24)
    chunks = [(str(writer.tmp), jobs[a : a + chunk], cfg.min_box_pixels, cfg.jpeg_quality) for a in range(0, len(jobs), chunk)]
    workers = workers if workers is not None else min(len(os.sched_getaffinity(0)), max(1, len(chunks)))
    boxes: dict[str, list] = {}
    with writer, tqdm(total=len(jobs), desc=f"render {scan_name}", unit="img", disable=not progress) as bar:
        if workers <= 1:
            _init_worker(layout.to_json(), cfg.resolution, cfg.textured)
            results = map(_render_chunk, chunks)
            for res in results:
                boxes.update(res)
                bar.update(len(res))
        else:
            import multiprocessing as mp

            init = (layout.to_json(), cfg.resolution, cfg.textured, True)
            with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork"), initializer=_init_worker, initargs=init) as ex:
                for res in ex.map(_render_chunk, chunks):
                    boxes.update(res)
                    bar.update(len(res))
        for p in range(len(grid.xy)):
            for k in range(R):
                idx = p * R + k
                pointers = {m: (names[ptr[p, k, mi]] if ptr[p, k, mi] >= 0 else "") for mi, m in enumerate(MOVES)}
                writer.add(ImageRecord(names[idx], float(grid.xy[p, 0]), float(grid.xy[p, 1]), 2 * math.pi * k / R, CAMERA_HEIGHT, boxes[names[idx]], pointers))
        from aod_lerobot.avdb.instances import AVDB_INSTANCES

        id_to_name = {v: k for k, v in AVDB_INSTANCES.items()}
        present = sorted(id_to_name[o.instance_id] for o in layout.objects)
        meta = {"generator": GENERATOR, "seed": seed, "home": home_number, "scan": scan, "config": cfg.to_json(), "layout": layout.to_json()}
        return writer.close(present, extra_files={LAYOUT_FILE: json.dumps(meta)})


def home_layout(seed: int, home_number: int, scan: int, cfg: SynthConfig) -> HomeLayout:
    """Deterministic layout of a home's scan: scan 1 from (seed, home), scan s > 1 rearranges it."""
    layout = make_layout(np.random.default_rng([seed, home_number]), cfg.size, cfg.n_objects)
    for s in range(2, scan + 1):
        layout = rearrange(layout, np.random.default_rng([seed, home_number, s]))
    return layout


def make_homes(
    out: str | Path, homes: int | list[int], scans: int | list[int] = 1, seed: int = 0, cfg: SynthConfig | None = None,
    *, workers: int | None = None, overwrite: bool = False, progress: bool = True,
) -> list[Path]:  # fmt: skip
    """Homes numbered 1..N (or the given numbers), scans 1..S (or the given scan numbers) of each."""
    cfg = cfg or SynthConfig()
    numbers = list(range(1, homes + 1)) if isinstance(homes, int) else list(homes)
    scan_ids = list(range(1, scans + 1)) if isinstance(scans, int) else list(scans)
    paths = []
    for h in numbers:
        for s in scan_ids:
            layout = home_layout(seed, h, s, cfg)
            paths.append(generate_scan(out, layout, h, s, cfg, workers=workers, overwrite=overwrite, seed=seed, progress=progress))
    return paths


def load_split(name_or_path: str | Path) -> dict:
    """A split file from `configs/splits/` by name (`synthetic`, `avdb`) or by path."""
    p = Path(name_or_path)
    if not p.suffix:
        p = Path(__file__).resolve().parents[3] / "configs" / "splits" / f"{name_or_path}.json"
    if not p.is_file():
        raise FileNotFoundError(f"split {name_or_path!r}: no file {p}")
    return json.loads(p.read_text())


def make_split(
    split: str | Path, out: str | Path, *, workers: int | None = None, overwrite: bool = False, progress: bool = True,
    train_homes: int | None = None, **overrides: object,
) -> dict[str, list[Path]]:  # fmt: skip
    """Generate every scan a synthetic split names, with the split's own generator settings; with
    `train_homes`, only the first that many train scans (and every test scan: the points of a scaling
    figure share their test scans)."""
    spec = load_split(split)
    if train_homes is not None:
        if not 1 <= train_homes <= len(spec["train"]):
            raise AODInputError(f"split {split}: --train-homes must be in [1, {len(spec['train'])}] (its train scans), got {train_homes}")
        spec = {**spec, "train": spec["train"][:train_homes]}
    gen = dict(spec.get("generator", {}))
    split_seed = gen.pop("seed", 0)
    seed_override = overrides.pop("seed", None)
    seed = int(split_seed if seed_override is None else seed_override)
    cfg = SynthConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in gen.items()})
    cfg = replace(cfg, **{k: v for k, v in overrides.items() if v is not None})
    out = Path(out)
    result: dict[str, list[Path]] = {}
    from aod_lerobot.avdb.names import parse_scan_folder

    for part in ("train", "ke_test", "ue_test"):
        paths = []
        for scan_name in spec[part]:
            parsed = parse_scan_folder(scan_name)
            if parsed is None:
                raise AODInputError(f"split {split}: {scan_name!r} is not a scan name like Home_001_1")
            _, h, s = parsed
            dest = out / scan_name
            if not dest.exists() or overwrite:
                generate_scan(out, home_layout(seed, h, s, cfg), h, s, cfg, workers=workers, overwrite=overwrite, seed=seed, progress=progress)
            paths.append(dest)
        result[part] = paths
    return result


SPLIT_PARTS = {"ke": "ke_test", "ue": "ue_test", "train": "train", "ke_test": "ke_test", "ue_test": "ue_test"}


def split_scans(split: str | Path, part: str, root: str | Path) -> list[Path]:
    """The scan folders of one part (train, ke, ue) of a split under `root`; a synthetic split's
    missing scans are generated first, a real split's must already be there."""
    spec = load_split(split)
    key = SPLIT_PARTS.get(part)
    if key is None:
        raise UnknownNameError(f"unknown split part {part!r}; choose one of ke, ue, train")
    root = Path(root)
    missing = [n for n in spec[key] if not (root / n).is_dir()]
    if missing:
        if "generator" not in spec:
            raise FileNotFoundError(f"split {split}: scans {missing} are not under {root} (the real AVDB is not shipped; download it)")
        make_split(split, root)
    return [root / n for n in spec[key]]
