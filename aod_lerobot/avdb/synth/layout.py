"""Procedural home layouts: rooms, walls with doorways, furniture and AVDB objects on it.

Everything is an axis-aligned box in a floor frame (X, Y in metres, Z up). Boxes keep a kind
(wall, furniture type, object) and, for objects, the AVDB instance id; the renderer and the robot
position sampler both work from this one description.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from aod_lerobot.avdb.instances import AVDB_INSTANCES

WALL_HEIGHT = 2.5
WALL_THICKNESS = 0.1
DOOR_WIDTH = 1.0
DOOR_HEIGHT = 2.1
CAMERA_HEIGHT = 1.0  # metres above the floor, like AVDB's robot-mounted camera

# Furniture footprint (width along the wall, depth), height of the top where objects stand.
FURNITURE: dict[str, tuple[float, float, float]] = {
    "table": (1.2, 0.8, 0.75),
    "counter": (1.6, 0.6, 0.9),
    "sofa": (1.8, 0.85, 0.45),
    "shelf": (0.9, 0.4, 1.25),
    "bed": (1.9, 1.4, 0.55),
    "side_table": (0.5, 0.5, 0.6),
}
# Surfaces low enough to hold objects seen from a 1 m camera; the sofa and bed stay obstacles mostly.
OBJECT_SURFACES = ("table", "counter", "shelf", "side_table", "bed")


@dataclass
class Block:
    """One axis-aligned box of the home."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    kind: str  # "wall", a furniture type, or "object"
    room: int = -1
    instance_id: int = 0  # AVDB id for objects, 0 otherwise
    colour: tuple[float, float, float] = (0.7, 0.7, 0.7)

    @property
    def footprint(self) -> tuple[float, float, float, float]:
        return (self.lo[0], self.lo[1], self.hi[0], self.hi[1])


@dataclass
class Room:
    lo: tuple[float, float]
    hi: tuple[float, float]
    wall_colour: tuple[float, float, float]


@dataclass
class HomeLayout:
    size: tuple[float, float]
    rooms: list[Room]
    blocks: list[Block]
    surfaces: list[dict] = field(default_factory=list)  # furniture tops objects may stand on

    @property
    def objects(self) -> list[Block]:
        return [b for b in self.blocks if b.kind == "object"]

    @property
    def obstacles(self) -> list[Block]:
        """Everything the robot's base can hit: walls and furniture (objects stand on furniture)."""
        return [b for b in self.blocks if b.kind != "object" and b.lo[2] < 0.3]

    def to_json(self) -> dict:
        return {
            "size": list(self.size), "rooms": [asdict(r) for r in self.rooms],
            "blocks": [asdict(b) for b in self.blocks], "surfaces": self.surfaces,
        }  # fmt: skip

    @classmethod
    def from_json(cls, data: dict) -> HomeLayout:
        rooms = [Room(tuple(r["lo"]), tuple(r["hi"]), tuple(r["wall_colour"])) for r in data["rooms"]]
        blocks = [Block(tuple(b["lo"]), tuple(b["hi"]), b["kind"], b["room"], b["instance_id"], tuple(b["colour"])) for b in data["blocks"]]
        surfaces = [{**s, "rect": tuple(s["rect"])} for s in data.get("surfaces", [])]
        return cls(tuple(data["size"]), rooms, blocks, surfaces)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_json()))

    @classmethod
    def load(cls, path: str | Path) -> HomeLayout:
        return cls.from_json(json.loads(Path(path).read_text()))


# Physical sizes (w, d, h) in metres of the BigBIRD objects, roughly; the id picks the appearance.
_OBJECT_SIZE: dict[str, tuple[float, float, float]] = {
    "aunt_jemima_original_syrup": (0.09, 0.06, 0.25), "coca_cola_glass_bottle": (0.07, 0.07, 0.24),
    "honey_bunches_of_oats_honey_roasted": (0.2, 0.07, 0.29), "honey_bunches_of_oats_with_almonds": (0.2, 0.07, 0.29),
    "mahatma_rice": (0.14, 0.07, 0.22), "pringles_bbq": (0.08, 0.08, 0.24), "paper_plate": (0.23, 0.23, 0.05),
    "red_cup": (0.09, 0.09, 0.12), "progresso_new_england_clam_chowder": (0.08, 0.08, 0.11),
    "listerine_green": (0.09, 0.06, 0.23), "vo5_tea_therapy_healthful_green_tea_smoothing_shampoo": (0.08, 0.05, 0.21),
}  # fmt: skip
_DEFAULT_OBJECT_SIZE = (0.1, 0.07, 0.18)


def object_size(name: str) -> tuple[float, float, float]:
    return _OBJECT_SIZE.get(name, _DEFAULT_OBJECT_SIZE)


def instance_colours(instance_id: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Primary colour, secondary colour and pattern (0 bands, 1 stripes, 2 checks, 3 label) of an id.

    Hues are spread by the golden ratio so that the 33 instances stay apart in colour, and the
    pattern and its frequency split the ones whose hues come close.
    """
    import colorsys

    h = (instance_id * 0.61803398875) % 1.0
    s = 0.55 + 0.4 * ((instance_id * 7) % 5) / 4
    v = 0.55 + 0.4 * ((instance_id * 3) % 4) / 3
    primary = np.array(colorsys.hsv_to_rgb(h, s, v))
    secondary = np.array(colorsys.hsv_to_rgb((h + 0.5) % 1.0, 0.3 + 0.5 * ((instance_id * 5) % 3) / 2, 0.95 - 0.6 * (instance_id % 2)))
    return primary, secondary, instance_id % 4


def _wall(x0: float, y0: float, x1: float, y1: float, z0: float = 0.0, z1: float = WALL_HEIGHT) -> Block:
    return Block((x0, y0, z0), (x1, y1, z1), "wall", colour=(0.85, 0.83, 0.8))


def _split_wall(fixed: float, lo: float, hi: float, door_at: float, vertical: bool) -> list[Block]:
    """An interior wall along x=fixed (vertical) or y=fixed from lo to hi, with a doorway and lintel."""
    t = WALL_THICKNESS / 2
    d0, d1 = door_at - DOOR_WIDTH / 2, door_at + DOOR_WIDTH / 2
    spans = [(lo, d0, 0.0, WALL_HEIGHT), (d1, hi, 0.0, WALL_HEIGHT), (d0, d1, DOOR_HEIGHT, WALL_HEIGHT)]
    out = []
    for a, b, z0, z1 in spans:
        if b - a <= 1e-6:
            continue
        out.append(_wall(fixed - t, a, fixed + t, b, z0, z1) if vertical else _wall(a, fixed - t, b, fixed + t, z0, z1))
    return out


def make_layout(rng: np.random.Generator, size: tuple[float, float] = (6.0, 4.5), n_objects: int = 10) -> HomeLayout:
    """A home of `size` metres with 2-4 rooms joined by doorways, furniture and objects."""
    W, D = size
    t = WALL_THICKNESS
    blocks = [_wall(-t, -t, W + t, 0), _wall(-t, D, W + t, D + t), _wall(-t, 0, 0, D), _wall(W, 0, W + t, D)]
    # One vertical split, then each side may split horizontally: 2 to 4 rooms.
    sx = float(rng.uniform(0.4, 0.6) * W)
    blocks += _split_wall(sx, 0, D, float(rng.uniform(0.25, 0.75) * D), vertical=True)
    rects: list[tuple[float, float, float, float]] = []
    for x0, x1 in ((0.0, sx), (sx, W)):
        if (x1 - x0) > 2.4 and D > 3.6 and rng.random() < 0.7:
            sy = float(rng.uniform(0.4, 0.6) * D)
            blocks += _split_wall(sy, x0, x1, float(rng.uniform(x0 + 0.7, x1 - 0.7)), vertical=False)
            rects += [(x0, 0.0, x1, sy), (x0, sy, x1, D)]
        else:
            rects.append((x0, 0.0, x1, D))
    palette = [(0.88, 0.84, 0.72), (0.72, 0.8, 0.86), (0.82, 0.74, 0.7), (0.76, 0.84, 0.74), (0.86, 0.8, 0.86)]
    rooms = [Room((r[0], r[1]), (r[2], r[3]), palette[(i + int(rng.integers(5))) % 5]) for i, r in enumerate(rects)]

    furniture_colour = {
        "table": (0.55, 0.38, 0.22), "counter": (0.92, 0.92, 0.9), "sofa": (0.3, 0.34, 0.55),
        "shelf": (0.62, 0.5, 0.36), "bed": (0.85, 0.85, 0.95), "side_table": (0.4, 0.28, 0.18),
    }  # fmt: skip
    surfaces: list[dict] = []
    walls_only = list(blocks)
    for ri, (x0, y0, x1, y1) in enumerate(rects):
        placed: list[tuple[float, float, float, float]] = []
        kinds = list(rng.choice(list(FURNITURE), size=int(rng.integers(2, 4)), replace=False))
        if not any(k in OBJECT_SURFACES for k in kinds):
            kinds[0] = str(rng.choice(OBJECT_SURFACES))
        for kind in kinds:
            fw, fd, fh = FURNITURE[kind]
            for _ in range(30):
                side = int(rng.integers(4))
                w, d = (fw, fd) if side in (0, 1) else (fd, fw)
                if w > (x1 - x0) - 0.3 or d > (y1 - y0) - 0.3:
                    continue
                gap = t / 2 + 0.02
                if side == 0:  # against the bottom wall
                    fx, fy = float(rng.uniform(x0 + gap, x1 - gap - w)), y0 + gap
                elif side == 1:
                    fx, fy = float(rng.uniform(x0 + gap, x1 - gap - w)), y1 - gap - d
                elif side == 2:
                    fx, fy = x0 + gap, float(rng.uniform(y0 + gap, y1 - gap - d))
                else:
                    fx, fy = x1 - gap - w, float(rng.uniform(y0 + gap, y1 - gap - d))
                rect = (fx, fy, fx + w, fy + d)
                # Keep 0.5 m clear of other furniture and 1.1 m of doorway centres so rooms stay connected.
                if any(_overlap(rect, p, 0.5) for p in placed) or _blocks_door(rect, walls_only):
                    continue
                placed.append(rect)
                blocks += _furniture_blocks(kind, rect, fh, furniture_colour[kind], ri)
                if kind in OBJECT_SURFACES:
                    surfaces.append({"rect": rect, "z": fh, "kind": kind, "room": ri})
                break

    layout = HomeLayout((W, D), rooms, blocks, surfaces)
    names = [n for n in AVDB_INSTANCES if n != "background"]
    chosen = rng.choice(names, size=min(n_objects, len(names)), replace=False)
    place_objects(layout, [str(c) for c in chosen], rng)
    return layout


def _overlap(a: tuple[float, ...], b: tuple[float, ...], margin: float) -> bool:
    return not (a[2] + margin <= b[0] or b[2] + margin <= a[0] or a[3] + margin <= b[1] or b[3] + margin <= a[1])


def _blocks_door(rect: tuple[float, float, float, float], walls: list[Block]) -> bool:
    # A doorway shows up as a lintel (a wall block that starts above the floor).
    for w in walls:
        if w.lo[2] > 0:
            cx, cy = (w.lo[0] + w.hi[0]) / 2, (w.lo[1] + w.hi[1]) / 2
            if _overlap(rect, (cx - 0.55, cy - 0.55, cx + 0.55, cy + 0.55), 0.35):
                return True
    return False


def _furniture_blocks(kind: str, rect: tuple[float, float, float, float], h: float, colour: tuple, room: int) -> list[Block]:
    x0, y0, x1, y1 = rect
    if kind in ("table", "side_table"):
        leg = 0.05
        top = [Block((x0, y0, h - 0.04), (x1, y1, h), kind, room, colour=colour)]
        legs = [
            Block((lx, ly, 0.0), (lx + leg, ly + leg, h - 0.04), kind, room, colour=colour)
            for lx in (x0 + 0.02, x1 - 0.02 - leg)
            for ly in (y0 + 0.02, y1 - 0.02 - leg)
        ]
        return top + legs
    if kind == "shelf":
        # An open shelf: two boards with a back panel, so objects on the lower board can hide.
        return [
            Block((x0, y0, 0.0), (x1, y1, 0.1), kind, room, colour=colour),
            Block((x0, y0, h - 0.03), (x1, y1, h), kind, room, colour=colour),
            Block((x0, y0, 0.0), (x0 + 0.03, y1, h), kind, room, colour=colour),
            Block((x1 - 0.03, y0, 0.0), (x1, y1, h), kind, room, colour=colour),
        ]
    return [Block((x0, y0, 0.0), (x1, y1, h), kind, room, colour=colour)]


def place_objects(layout: HomeLayout, names: list[str], rng: np.random.Generator) -> None:
    """Put each named instance on a random surface, clear of the objects already there."""
    taken = [o.footprint for o in layout.objects]
    for name in names:
        w, d, h = object_size(name)
        for _ in range(50):
            s = layout.surfaces[int(rng.integers(len(layout.surfaces)))]
            x0, y0, x1, y1 = s["rect"]
            if w + 0.1 > x1 - x0 or d + 0.1 > y1 - y0:
                continue
            ox, oy = float(rng.uniform(x0 + 0.05, x1 - 0.05 - w)), float(rng.uniform(y0 + 0.05, y1 - 0.05 - d))
            rect = (ox, oy, ox + w, oy + d)
            if any(_overlap(rect, o, 0.08) for o in taken):
                continue
            taken.append(rect)
            iid = AVDB_INSTANCES[name]
            layout.blocks.append(Block((ox, oy, s["z"]), (ox + w, oy + d, s["z"] + h), "object", s["room"], iid, tuple(instance_colours(iid)[0])))
            break


def rearrange(layout: HomeLayout, rng: np.random.Generator, move_fraction: float = 0.6) -> HomeLayout:
    """Scan 2 of the same home: a share of the objects moved to other surfaces, two others swapped."""
    new = HomeLayout.from_json(layout.to_json())
    objs = new.objects
    n_move = max(1, int(round(move_fraction * len(objs))))
    moved = set(rng.choice(len(objs), size=n_move, replace=False).tolist())
    keep = [o for i, o in enumerate(objs) if i not in moved]
    if len(keep) >= 2:
        _swap_places(keep[0], keep[1])
    moved_names = [_name_of(objs[i].instance_id) for i in sorted(moved)]
    new.blocks = [b for b in new.blocks if b.kind != "object"] + keep
    place_objects(new, moved_names, rng)
    return new


def _swap_places(a: Block, b: Block) -> None:
    """Exchange two objects' places: each takes the other's base centre and surface height."""
    ca = ((a.lo[0] + a.hi[0]) / 2, (a.lo[1] + a.hi[1]) / 2, a.lo[2])
    cb = ((b.lo[0] + b.hi[0]) / 2, (b.lo[1] + b.hi[1]) / 2, b.lo[2])
    for blk, (cx, cy, z) in ((a, cb), (b, ca)):
        w, d, h = (blk.hi[0] - blk.lo[0], blk.hi[1] - blk.lo[1], blk.hi[2] - blk.lo[2])
        blk.lo = (cx - w / 2, cy - d / 2, z)
        blk.hi = (cx + w / 2, cy + d / 2, z + h)


def _name_of(instance_id: int) -> str:
    for k, v in AVDB_INSTANCES.items():
        if v == instance_id:
            return k
    raise KeyError(instance_id)
