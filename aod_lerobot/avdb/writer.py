"""Writing a scan folder in the AVDB layout, atomically (a temporary folder renamed into place)."""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from aod_lerobot.avdb.instances import AVDB_INSTANCES, INSTANCE_MAP_FILE, write_instance_map
from aod_lerobot.avdb.names import depth_name
from aod_lerobot.avdb.scene import (
    ANNOTATIONS_FILE,
    DEPTH_DIR,
    MOVES,
    PRESENT_FILE,
    RGB_DIR,
    STRUCT_FIELDS,
    STRUCTS_FILE,
)  # fmt: skip

# image_structs' own names for the translation pointers, in the order of MOVES' translations.
_STRUCT_POINTER = {
    "rotate_cw": "rotate_cw", "rotate_ccw": "rotate_ccw", "forward": "translate_forward",
    "backward": "translate_backward", "right": "translate_right", "left": "translate_left",
}  # fmt: skip


@dataclass
class ImageRecord:
    name: str
    x: float  # floor position, metres
    y: float
    beta: float  # heading, radians, counter-clockwise
    height: float  # camera height above the floor, metres
    boxes: list[list[int | float]]
    pointers: dict[str, str]  # move -> image name ("" where impossible)


def camera_extrinsics(x: float, y: float, beta: float, height: float, unit_mm: float) -> dict[str, np.ndarray]:
    """COLMAP-style pose of a level camera, in a right-handed reconstruction frame with y down.

    Floor (X, Y) maps to reconstruction (x, z) = (X, Y) with y = -height, so the floor plane is x-z
    as in AVDB; positions are divided by `unit_mm` / 1000 so that `scale` restores millimetres.
    """
    k = 1000.0 / unit_mm
    centre = np.array([x, -height, y]) * k
    fwd = np.array([math.cos(beta), 0.0, math.sin(beta)])
    right = np.array([math.sin(beta), 0.0, -math.cos(beta)])
    down = np.array([0.0, 1.0, 0.0])
    R = np.stack([right, down, fwd])  # world -> camera
    t = -R @ centre
    w = math.sqrt(max(1e-12, 1 + R[0, 0] + R[1, 1] + R[2, 2])) / 2
    quat = np.array([w, (R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w)])
    return {"t": t.reshape(3, 1), "R": R, "world_pos": centre.reshape(3, 1), "direction": fwd.reshape(3, 1), "quat": quat.reshape(4, 1)}


class ScanWriter:
    """Collects images of one scan and writes the scan folder on `close()`.

    Pixels go straight into a hidden temporary folder beside the destination; the folder is renamed
    into place only after the metadata files are complete, so an interrupted run leaves no folder
    that looks like a finished scan.
    """

    def __init__(self, root: str | Path, scan_name: str, *, overwrite: bool = False, unit_mm: float = 10.0) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        self.dest = self.root / scan_name
        if self.dest.exists() and not overwrite:
            raise FileExistsError(f"{self.dest} exists (pass overwrite=True to replace it)")
        self.overwrite = overwrite
        self.unit_mm = unit_mm
        # What a killed writer of this scan left behind (its half-written folder, an old copy mid-swap) goes first.
        for stale in [*self.root.glob(f".{scan_name}.*.tmp"), self.root / f".{scan_name}.old"]:
            shutil.rmtree(stale, ignore_errors=True)
        self.tmp = Path(tempfile.mkdtemp(prefix=f".{scan_name}.", suffix=".tmp", dir=self.root))
        (self.tmp / RGB_DIR).mkdir()
        (self.tmp / DEPTH_DIR).mkdir()
        self.records: list[ImageRecord] = []

    @property
    def rgb_dir(self) -> Path:
        return self.tmp / RGB_DIR

    @property
    def depth_dir(self) -> Path:
        return self.tmp / DEPTH_DIR

    def write_pixels(self, name: str, rgb: np.ndarray, depth_mm: np.ndarray, jpeg_quality: int = 92) -> None:
        write_pixels(self.tmp, name, rgb, depth_mm, jpeg_quality)

    def add(self, record: ImageRecord) -> None:
        self.records.append(record)

    def close(self, present_instances: list[str], extra_files: dict[str, str] | None = None) -> Path:
        annotations = {}
        for r in self.records:
            entry: dict[str, object] = {"bounding_boxes": r.boxes}
            entry.update({m: r.pointers.get(m, "") for m in MOVES})
            annotations[r.name] = entry
        (self.tmp / ANNOTATIONS_FILE).write_text(json.dumps(annotations))
        self._write_structs()
        (self.tmp / PRESENT_FILE).write_text("".join(f"{n}\n" for n in present_instances))
        for fname, text in (extra_files or {}).items():
            (self.tmp / fname).write_text(text)
        map_path = self.root / INSTANCE_MAP_FILE
        if not map_path.exists():
            write_instance_map(map_path, AVDB_INSTANCES)
        if self.dest.exists() and self.overwrite:
            old = self.dest.with_name(f".{self.dest.name}.old")
            self.dest.rename(old)
            self.tmp.rename(self.dest)
            shutil.rmtree(old)
        else:
            self.tmp.rename(self.dest)
        return self.dest

    def abort(self) -> None:
        shutil.rmtree(self.tmp, ignore_errors=True)

    def __enter__(self) -> ScanWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:  # noqa: ANN001
        if exc_type is not None:
            self.abort()

    def _write_structs(self) -> None:
        import scipy.io as sio

        n = len(self.records)
        arr = np.zeros((1, n), dtype=[(f, object) for f in STRUCT_FIELDS])
        for i, r in enumerate(self.records):
            ext = camera_extrinsics(r.x, r.y, r.beta, r.height, self.unit_mm)
            rec = arr[0, i]
            rec["image_name"] = r.name
            for key in ("t", "R", "world_pos", "direction", "quat"):
                rec[key] = ext[key]
            rec["scaled_world_pos"] = ext["world_pos"] * self.unit_mm
            rec["image_id"] = r.name[:-4]
            rec["camera_id"] = np.array([[1.0]])
            rec["cluster_id"] = np.array([[float(int(r.name[5:11]))]])
            for move, fld in _STRUCT_POINTER.items():
                rec[fld] = r.pointers.get(move, "")
        sio.savemat(str(self.tmp / STRUCTS_FILE), {"image_structs": arr, "scale": np.array([[self.unit_mm]])})


def write_pixels(scan_dir: Path, name: str, rgb: np.ndarray, depth_mm: np.ndarray, jpeg_quality: int = 92) -> None:
    """RGB as JPEG and depth as 16-bit PNG under a scan folder (workers call this directly)."""
    if not cv2.imwrite(str(scan_dir / RGB_DIR / name), rgb[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality]):
        raise OSError(f"cannot write {scan_dir / RGB_DIR / name}")
    if not cv2.imwrite(str(scan_dir / DEPTH_DIR / depth_name(name)), depth_mm):
        raise OSError(f"cannot write {scan_dir / DEPTH_DIR / depth_name(name)}")
