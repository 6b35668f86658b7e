"""AVDB image names: 15 digits and an extension, e.g. `000120001620101.jpg`.

digit 1 scene type (0 home, 1 office), 2-4 scene number, 5 scan, 6-11 image index, 12-13 camera,
14-15 image type (01 RGB, 02 raw depth, 03 high-res depth).
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass

from aod_lerobot.errors import AODInputError

_NAME = re.compile(r"^(\d)(\d{3})(\d)(\d{6})(\d{2})(\d{2})\.(jpg|png)$")
SCAN_NAME = re.compile(r"^(Home|Office)_(\d{3})_(\d)$")


@dataclass(frozen=True)
class ImageName:
    scene_type: int
    scene_number: int
    scan: int
    index: int
    camera: int
    image_type: int

    def __str__(self) -> str:
        ext = "jpg" if self.image_type == 1 else "png"
        return f"{self.scene_type}{self.scene_number:03d}{self.scan}{self.index:06d}{self.camera:02d}{self.image_type:02d}.{ext}"


def parse_image_name(name: str) -> ImageName:
    m = _NAME.match(name)
    if m is None:
        raise AODInputError(f"not an AVDB image name: {name!r}")
    st, sn, scan, idx, cam, typ, _ = m.groups()
    return ImageName(int(st), int(sn), int(scan), int(idx), int(cam), int(typ))


def depth_name(rgb_name: str) -> str:
    """`000120001620101.jpg` -> `000120001620103.png` (the high-res depth registered to it)."""
    return rgb_name[:13] + "03.png"


def scan_folder_name(scene_type: int, scene_number: int, scan: int) -> str:
    return f"{'Home' if scene_type == 0 else 'Office'}_{scene_number:03d}_{scan}"


def parse_scan_folder(name: str) -> tuple[int, int, int] | None:
    m = SCAN_NAME.match(name)
    if m is None:
        return None
    return (0 if m.group(1) == "Home" else 1, int(m.group(2)), int(m.group(3)))


def first_scan_of(name: str) -> str | None:
    """The name of the first scan of the same home (`Home_001_2` -> `Home_001_1`); None for a first
    scan or a name that is not an AVDB scan folder."""
    parsed = parse_scan_folder(name)
    if parsed is None or parsed[2] == 1:
        return None
    return scan_folder_name(parsed[0], parsed[1], 1)


def scan_seed(name: str) -> int:
    """A stable 32-bit number of a scan name, for per-scan random streams (task sequences, random
    agents). A hash of the bytes: names that are anagrams or share a character sum stay apart
    (`sum(map(ord, ...))` made Home_001_2 and Home_002_1 collide)."""
    return zlib.crc32(name.encode("utf-8"))
