"""A vectorised ray caster for box worlds: RGB with shading and texture, z-depth, instance masks.

The camera never pitches or rolls (AVDB's robot turns in place), so a pixel column shares one
horizontal ray direction. Each box is first intersected in 2-D per column (a (boxes x columns) slab
test), then only the columns it covers are intersected with its vertical extent per pixel. Tall
walls bound what lies behind them per column, which culls most boxes in other rooms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from aod_lerobot.avdb.camera import AVDB_CX, AVDB_CY, AVDB_FX, AVDB_FY, AVDB_HEIGHT, AVDB_WIDTH
from aod_lerobot.avdb.synth.layout import CAMERA_HEIGHT, WALL_HEIGHT, HomeLayout, instance_colours

MIN_DEPTH_M = 0.4  # closer than this the depth sensor gives no reading (0), like AVDB's Kinect
_LIGHT = np.array([0.35, 0.55, 0.76])


@dataclass(frozen=True)
class Camera:
    """AVDB's intrinsics (`avdb.camera`), scaled to a resized copy's resolution."""

    width: int
    height: int

    @property
    def fx(self) -> float:
        return AVDB_FX * self.width / AVDB_WIDTH

    @property
    def fy(self) -> float:
        return AVDB_FY * self.height / AVDB_HEIGHT

    @property
    def cx(self) -> float:
        return AVDB_CX * self.width / AVDB_WIDTH

    @property
    def cy(self) -> float:
        return AVDB_CY * self.height / AVDB_HEIGHT


@dataclass
class Render:
    rgb: np.ndarray  # HxWx3 uint8
    depth_m: np.ndarray  # HxW float32 z-depth, metres
    instance: np.ndarray  # HxW int16 AVDB instance id, 0 for background


class Renderer:
    def __init__(self, layout: HomeLayout, camera: Camera, camera_height: float = CAMERA_HEIGHT, *, textured: bool = True) -> None:
        self.layout = layout
        self.textured = textured
        self.camera = camera
        self.zc = camera_height
        blocks = layout.blocks
        self.lo = np.array([b.lo for b in blocks], dtype=np.float64)
        self.hi = np.array([b.hi for b in blocks], dtype=np.float64)
        self.kind = [b.kind for b in blocks]
        self.instance_ids = np.array([b.instance_id for b in blocks], dtype=np.int16)
        self.colour = np.array([b.colour for b in blocks], dtype=np.float32)
        self.is_wall = np.array([k == "wall" for k in self.kind])
        # Full-height wall pieces occlude everything behind them in a column.
        self.is_full_wall = self.is_wall & (self.lo[:, 2] <= 0) & (self.hi[:, 2] >= WALL_HEIGHT)
        pats = np.zeros((len(blocks), 3), dtype=np.float32)
        sec = np.zeros((len(blocks), 3), dtype=np.float32)
        for i, b in enumerate(blocks):
            if b.kind == "object":
                p, s, pattern = instance_colours(b.instance_id)
                self.colour[i] = p
                sec[i] = s
                pats[i] = (pattern, 3 + (b.instance_id % 5) * 2, 0)
        self.secondary = sec
        self.pattern = pats
        W, H = camera.width, camera.height
        self.xu = ((np.arange(W) + 0.5 - camera.cx) / camera.fx).astype(np.float64)  # right per unit forward
        self.mv = (-(np.arange(H) + 0.5 - camera.cy) / camera.fy).astype(np.float64)  # up per unit forward

    def _wall_colour(self, px: np.ndarray, py: np.ndarray) -> np.ndarray:
        out = np.full(px.shape + (3,), 0.85, dtype=np.float32)
        if not self.textured:
            return out
        for r in self.layout.rooms:
            m = (px >= r.lo[0] - 0.06) & (px <= r.hi[0] + 0.06) & (py >= r.lo[1] - 0.06) & (py <= r.hi[1] + 0.06)
            out[m] = r.wall_colour
        return out

    def render(self, x: float, y: float, beta: float) -> Render:
        W, H = self.camera.width, self.camera.height
        cb, sb = np.cos(beta), np.sin(beta)
        # Horizontal ray per column, unnormalised so that t is the camera z-depth.
        hx = cb + self.xu * sb
        hy = sb - self.xu * cb
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_x = 1.0 / hx
            inv_y = 1.0 / hy
            tx0 = (self.lo[:, 0:1] - x) * inv_x
            tx1 = (self.hi[:, 0:1] - x) * inv_x
            ty0 = (self.lo[:, 1:2] - y) * inv_y
            ty1 = (self.hi[:, 1:2] - y) * inv_y
        txn, txf = np.minimum(tx0, tx1), np.maximum(tx0, tx1)
        tyn, tyf = np.minimum(ty0, ty1), np.maximum(ty0, ty1)
        t_in = np.maximum(txn, tyn)  # (B, W)
        t_out = np.minimum(txf, tyf)
        axis_in = np.where(txn >= tyn, 0, 1).astype(np.int8)
        hit2d = (t_out >= np.maximum(t_in, 1e-6)) & np.isfinite(t_in)

        wall_bound = np.where(hit2d[self.is_full_wall], t_in[self.is_full_wall], np.inf).min(axis=0)  # (W,)
        cols_alive = hit2d & (t_in <= wall_bound[None, :] + 1e-6)

        depth = np.full((H, W), np.inf)
        block = np.full((H, W), -1, dtype=np.int32)
        axis = np.full((H, W), 2, dtype=np.int8)
        mv = self.mv[:, None]
        for b in np.nonzero(cols_alive.any(axis=1))[0]:
            cols = np.nonzero(cols_alive[b])[0]
            c0, c1 = cols[0], cols[-1] + 1
            ti = t_in[b, c0:c1][None, :]
            to = t_out[b, c0:c1][None, :]
            with np.errstate(divide="ignore", invalid="ignore"):
                tz0 = (self.lo[b, 2] - self.zc) / mv
                tz1 = (self.hi[b, 2] - self.zc) / mv
            tzn = np.where(mv == 0, np.where((self.lo[b, 2] <= self.zc) & (self.zc <= self.hi[b, 2]), -np.inf, np.inf), np.minimum(tz0, tz1))
            tzf = np.where(mv == 0, np.where((self.lo[b, 2] <= self.zc) & (self.zc <= self.hi[b, 2]), np.inf, -np.inf), np.maximum(tz0, tz1))
            enter = np.maximum(ti, tzn)
            leave = np.minimum(to, tzf)
            ok = (leave >= enter) & (enter > 1e-6) & cols_alive[b, c0:c1][None, :]
            sub = depth[:, c0:c1]
            closer = ok & (enter < sub)
            if not closer.any():
                continue
            sub[closer] = enter[closer]
            block[:, c0:c1][closer] = b
            ax = np.where(tzn >= ti, 2, axis_in[b, c0:c1][None, :])
            axis[:, c0:c1][closer] = np.broadcast_to(ax, closer.shape)[closer]

        # Floor and ceiling where no box was hit first.
        with np.errstate(divide="ignore"):
            t_floor = np.where(mv < 0, -self.zc / mv, np.inf)
            t_ceil = np.where(mv > 0, (WALL_HEIGHT - self.zc) / mv, np.inf)
        t_plane = np.broadcast_to(np.minimum(t_floor, t_ceil), (H, W))
        plane = t_plane < depth
        depth = np.where(plane, t_plane, depth)
        block[plane] = -1
        is_floor = plane & np.broadcast_to(mv < 0, (H, W))
        is_ceil = plane & ~is_floor

        px = x + depth * hx[None, :]
        py = y + depth * hy[None, :]
        pz = self.zc + depth * mv

        rgb = self._shade(block, axis, px, py, pz, is_floor, is_ceil, hx, hy, depth)
        inst = np.where(block >= 0, self.instance_ids[np.maximum(block, 0)], 0).astype(np.int16)
        return Render(rgb=rgb, depth_m=depth.astype(np.float32), instance=inst)

    def _shade(self, block, axis, px, py, pz, is_floor, is_ceil, hx, hy, depth) -> np.ndarray:  # noqa: ANN001
        H, W = block.shape
        bi = np.maximum(block, 0)
        base = self.colour[bi].copy()
        walls = (block >= 0) & self.is_wall[bi]
        if walls.any():
            base[walls] = self._wall_colour(px[walls], py[walls])
        # Object appearance: a pattern in face coordinates, its kind and frequency set by the id.
        objs = (block >= 0) & (self.instance_ids[bi] > 0)
        if objs.any():
            b = bi[objs]
            u = np.where(axis[objs] == 0, py[objs] - self.lo[b, 1], px[objs] - self.lo[b, 0])
            v = pz[objs] - self.lo[b, 2]
            size_u = np.where(axis[objs] == 0, self.hi[b, 1] - self.lo[b, 1], self.hi[b, 0] - self.lo[b, 0])
            size_v = self.hi[b, 2] - self.lo[b, 2]
            un, vn = u / np.maximum(size_u, 1e-6), v / np.maximum(size_v, 1e-6)
            kind, freq = self.pattern[b, 0], self.pattern[b, 1]
            bands = np.floor(vn * freq) % 2
            stripes = np.floor(un * freq) % 2
            checks = (np.floor(un * freq / 2) + np.floor(vn * freq / 2)) % 2
            label = ((vn > 0.3) & (vn < 0.7)).astype(np.float64)
            mix = np.select([kind == 0, kind == 1, kind == 2], [bands, stripes, checks], label)
            top = axis[objs] == 2
            mix = np.where(top, 0.0, mix)
            base[objs] = np.where(mix[:, None] > 0.5, self.secondary[b], self.colour[b])
        if is_floor.any() and not self.textured:
            base[is_floor] = (0.6, 0.5, 0.4)
        elif is_floor.any():
            plank = np.floor(px[is_floor] / 0.18) + 7 * np.floor(py[is_floor] / 1.2)
            grain = 0.85 + 0.15 * np.sin(plank * 12.9898) ** 2
            seam = (np.abs(px[is_floor] / 0.18 - np.round(px[is_floor] / 0.18)) < 0.04).astype(np.float32)
            base[is_floor] = np.array([0.62, 0.47, 0.32])[None, :] * (grain * (1 - 0.35 * seam))[:, None]
        base[is_ceil] = (0.95, 0.95, 0.93)

        normal = np.zeros((H, W, 3), dtype=np.float32)
        dx = np.broadcast_to(hx[None, :], (H, W))
        dy = np.broadcast_to(hy[None, :], (H, W))
        normal[..., 0] = np.where(axis == 0, -np.sign(dx), 0)
        normal[..., 1] = np.where(axis == 1, -np.sign(dy), 0)
        normal[..., 2] = np.where(axis == 2, 1.0, 0)
        normal[is_floor] = (0, 0, 1)
        normal[is_ceil] = (0, 0, -1)
        lambert = np.clip(normal @ _LIGHT.astype(np.float32), 0, None)
        light = (0.55 + 0.45 * lambert) / (1 + 0.05 * np.minimum(depth, 30))
        rgb = np.clip(base * light[..., None] * 255.0, 0, 255)
        return rgb.astype(np.uint8)


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> AVDB's uint16 millimetres, 0 where the sensor gives no reading."""
    mm = np.round(depth_m * 1000.0)
    mm[(depth_m < MIN_DEPTH_M) | ~np.isfinite(depth_m) | (mm > 65535)] = 0
    return mm.astype(np.uint16)


def boxes_from_instances(instance: np.ndarray, min_pixels: int = 4) -> dict[int, tuple[int, int, int, int, int]]:
    """Per visible instance: (xmin, ymin, xmax, ymax, pixel count) of its visible pixels.

    xmax and ymax are exclusive (one past the last pixel), so a box is never empty and fits
    0 <= x1 < x2 <= width.
    """
    out = {}
    for iid in np.unique(instance):
        if iid == 0:
            continue
        ys, xs = np.nonzero(instance == iid)
        if ys.size < min_pixels:
            continue
        out[int(iid)] = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1, int(ys.size))
    return out
