"""Per-image encoder features: a frozen encoder's output, computed once per distinct image of a scan.

A scan has about a thousand distinct images and every frame of every trajectory, rollout and
evaluation is one of them, so a frozen encoder (a torchvision/timm backbone with the user's weights,
or a policy's own encoder frozen after its warm start) need run once per image, not once per frame.

A cache file is `CACHE/<scan>/<fingerprint>.npz`: the (images, D) float32 features in the scan's
image order, with the fingerprint (encoder weights + resolution), the resolution and the image names
recorded inside. The fingerprint names the file, so other weights or another resolution never find
it; a file whose recorded fingerprint, resolution or images differ from what is asked is refused.
"""

from __future__ import annotations

import hashlib
import logging
import os
import zipfile
from pathlib import Path

import numpy as np
import torch

from aod_lerobot.atomic import atomic_path
from aod_lerobot.avdb.scene import Scene
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.encoders import ImageEncoder, build_encoder, fingerprint

DEFAULT_CACHE = Path(os.environ.get("AOD_FEATURE_CACHE", Path.home() / ".cache" / "aod_lerobot" / "image_features"))


class FeatureCacheError(AODInputError):
    pass


class UnreadableCacheError(FeatureCacheError):
    """A cache file that cannot be read at all (torn by a kill, empty): recomputed, not trusted."""


def frozen_encoder(encoder: str, weights: str | None, image_feature_dim: int = 128) -> ImageEncoder:
    """An encoder from its spec (the policies' `encoder` and `pretrained_backbone_weights`), frozen."""
    backbone, dim = build_encoder(encoder, image_feature_dim, weights, freeze=True)
    return ImageEncoder(backbone, dim).eval()


@torch.no_grad()
def encode_pixels(encoder: ImageEncoder, pixels: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """(N, H, W, 3) uint8 -> (N, D) float32 through `encoder` (images scaled to [0, 1] as lerobot does)."""
    out = []
    for a in range(0, len(pixels), batch_size):
        x = torch.from_numpy(np.ascontiguousarray(pixels[a : a + batch_size])).permute(0, 3, 1, 2).float() / 255.0
        out.append(encoder(x).float().numpy())
    return np.concatenate(out) if out else np.zeros((0, encoder.dim), np.float32)


def _images_digest(scene: Scene) -> str:
    return hashlib.sha256("\n".join(scene.image_names).encode()).hexdigest()[:16]


def cache_path(cache_dir: str | Path, scene: Scene, key: str) -> Path:
    return Path(cache_dir) / scene.name / f"{key}.npz"


def load_features(path: str | Path, scene: Scene, key: str, resolution: tuple[int, int]) -> np.ndarray:
    """A cache file's features, refused unless it was made for this scan, encoder and resolution."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            got = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile) as exc:
        raise UnreadableCacheError(f"{path}: not a readable feature cache ({type(exc).__name__}: {exc})") from exc
    for field, want in (("fingerprint", key), ("resolution", f"{resolution[0]}x{resolution[1]}"), ("images", _images_digest(scene))):
        have = str(got.get(field, np.array("")).item()) if field in got else None
        if have != want:
            raise FeatureCacheError(f"{path}: field {field!r} is {have!r}, this scan, encoder and resolution need {want!r}")
    feats = got.get("features")
    if feats is None or feats.ndim != 2 or len(feats) != len(scene):
        raise FeatureCacheError(f"{path}: field 'features' must hold one row per image of {scene.name} ({len(scene)})")
    return feats.astype(np.float32, copy=False)


def scan_features(
    scene: Scene, encoder: ImageEncoder, resolution: tuple[int, int], cache_dir: str | Path | None = DEFAULT_CACHE, pixels: np.ndarray | None = None,
) -> np.ndarray:  # fmt: skip
    """(images, D) features of every image of `scene` at `resolution`, from the cache or computed (and
    cached) once. `pixels`: the scan's resized images when the caller has them already."""
    key = fingerprint(encoder, resolution)
    path = cache_path(cache_dir, scene, key) if cache_dir is not None else None
    if path is not None and path.is_file():
        try:
            return load_features(path, scene, key, resolution)
        except UnreadableCacheError as exc:
            logging.getLogger(__name__).warning("%s; computing the features again", exc)
            path.unlink(missing_ok=True)
    if pixels is None:
        pixels = np.stack([scene.rgb_resized(n, resolution) for n in scene.image_names])
    feats = encode_pixels(encoder, pixels)
    if path is not None:
        with atomic_path(path, keep_suffix=True) as tmp:
            np.savez(tmp, features=feats, fingerprint=np.array(key), resolution=np.array(f"{resolution[0]}x{resolution[1]}"),
                     images=np.array(_images_digest(scene)))  # fmt: skip
    return feats
