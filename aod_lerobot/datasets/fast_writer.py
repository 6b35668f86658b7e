"""Writing a LeRobot v3 dataset in one pass over columns of all episodes (the export's fast path).

lerobot's own writer (`add_frame` / `save_episode`) builds a Hugging Face dataset, writes PNGs and
reads them back, and rewrites `info.json` and `stats.json` once per episode: about 100 frames/s here.
An AOD dataset's frames are all views of about a thousand distinct images per scan, known in
advance, so this writer encodes each distinct image once and writes every file of the v3 layout
directly, with lerobot's own schema helpers and constants:

    meta/info.json, meta/tasks.parquet, meta/stats.json, meta/episodes/chunk-XXX/file-YYY.parquet,
    data/chunk-XXX/file-YYY.parquet (one parquet row group per episode, files of at most
    `data_files_size_in_mb`, episodes never split across files)

The result loads with stock `LeRobotDataset` and trains with stock `lerobot-train`, frame for frame
equal to what lerobot's writer produces (a test compares both). Statistics: min, max, mean, std and
count are exact per episode; quantiles are exact per episode for numbers, and for images the mean
of each frame's per-channel quantiles (lerobot's writer estimates them from a sample of frames and
aggregates episodes the same averaging way).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)


@dataclass
class ImageColumn:
    """A column of images given as the distinct images (uint8 HxWx3 RGB) and, per frame, an index."""

    images: np.ndarray  # (M, H, W, 3) uint8
    index: np.ndarray  # (N,) int, into `images`


@dataclass
class EpisodeColumns:
    lengths: np.ndarray  # (E,) frames per episode, in order
    tasks: list[str]  # (E,) the task string of each episode
    values: dict[str, np.ndarray | list]  # feature -> (N, ...) numbers, or (N,) strings
    images: dict[str, ImageColumn]

    @property
    def num_frames(self) -> int:
        return int(self.lengths.sum())


def write_lerobot_dataset(root: Path, repo_id: str, fps: int, features: dict, cols: EpisodeColumns) -> None:
    """Write the whole dataset at `root` (which must not exist)."""
    from lerobot.datasets.compute_stats import aggregate_stats
    from lerobot.datasets.dataset_metadata import LeRobotDatasetMetadata
    from lerobot.datasets.feature_utils import get_hf_features_from_features
    from lerobot.datasets.io_utils import write_info, write_stats, write_table_one_row_group_per_episode, write_tasks
    from lerobot.datasets.utils import DEFAULT_DATA_PATH, DEFAULT_EPISODES_PATH, update_chunk_file_indices

    meta = LeRobotDatasetMetadata.create(repo_id, fps, features, root=root, use_videos=False)
    feats = meta.features  # with lerobot's default columns (timestamp, frame_index, ...)
    n, lengths = cols.num_frames, np.asarray(cols.lengths, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    episode_of_frame = np.repeat(np.arange(len(lengths)), lengths)
    frame_index = np.arange(n) - np.repeat(starts, lengths)

    task_names = list(dict.fromkeys(cols.tasks))
    task_of = {t: i for i, t in enumerate(task_names)}
    write_tasks(pd.DataFrame({"task_index": range(len(task_names))}, index=pd.Index(task_names, name="task")), root)

    values = dict(cols.values)
    values.update({
        "timestamp": (frame_index / fps).astype(np.float32), "frame_index": frame_index, "episode_index": episode_of_frame,
        "index": np.arange(n, dtype=np.int64), "task_index": np.repeat([task_of[t] for t in cols.tasks], lengths).astype(np.int64),
    })  # fmt: skip

    ep_stats = _episode_stats(feats, values, cols.images, starts, lengths)
    png = {k: [cv2.imencode(".png", img[:, :, ::-1])[1].tobytes() for img in col.images] for k, col in cols.images.items()}

    # Data files: whole episodes, at most data_files_size_in_mb each.
    hf = get_hf_features_from_features(feats)
    schema = hf.arrow_schema
    frame_bytes = np.zeros(n)
    for k, col in cols.images.items():
        frame_bytes += np.array([len(b) for b in png[k]])[col.index]
    frame_bytes += sum(np.asarray(v).reshape(n, -1).shape[1] * 8 for k, v in values.items() if feats[k]["dtype"] not in ("string", "image"))
    limit = meta.data_files_size_in_mb * 1024 * 1024
    chunk, file = 0, 0
    ep_rows = []
    a = 0
    while a < len(lengths):
        b, size = a, 0.0
        while b < len(lengths) and (b == a or size + frame_bytes[starts[b] : starts[b] + lengths[b]].sum() <= limit):
            size += frame_bytes[starts[b] : starts[b] + lengths[b]].sum()
            b += 1
        lo, hi = int(starts[a]), int(starts[b - 1] + lengths[b - 1])
        arrays = [_arrow_column(values, cols.images, png, key, feats[key], lo, hi, schema.field(key).type) for key in schema.names]
        path = root / DEFAULT_DATA_PATH.format(chunk_index=chunk, file_index=file)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_table_one_row_group_per_episode(pa.Table.from_arrays(arrays, schema=schema), path)
        ep_rows += [{"data/chunk_index": chunk, "data/file_index": file}] * (b - a)
        chunk, file = update_chunk_file_indices(chunk, file, meta.chunks_size)
        a = b

    # Episode metadata (one file: small next to the data).
    table = {
        "episode_index": list(range(len(lengths))), "tasks": [[t] for t in cols.tasks], "length": lengths.tolist(),
        "data/chunk_index": [r["data/chunk_index"] for r in ep_rows], "data/file_index": [r["data/file_index"] for r in ep_rows],
        "dataset_from_index": starts.tolist(), "dataset_to_index": (starts + lengths).tolist(),
    }  # fmt: skip
    for key in ep_stats[0]:
        for stat in ep_stats[0][key]:
            table[f"stats/{key}/{stat}"] = [s[key][stat].tolist() for s in ep_stats]
    table["meta/episodes/chunk_index"] = [0] * len(lengths)
    table["meta/episodes/file_index"] = [0] * len(lengths)
    path = root / DEFAULT_EPISODES_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pydict(table), path, compression="snappy")

    meta.info.total_episodes = len(lengths)
    meta.info.total_frames = n
    meta.info.total_tasks = len(task_names)
    meta.info.splits = {"train": f"0:{len(lengths)}"}
    write_info(meta.info, root)
    write_stats(aggregate_stats(ep_stats), root)


def _arrow_column(values: dict, images: dict, png: dict, key: str, ft: dict, lo: int, hi: int, typ: pa.DataType) -> pa.Array:
    if ft["dtype"] == "image":
        idx = images[key].index[lo:hi]
        return pa.array([{"bytes": png[key][i], "path": None} for i in idx], type=typ)
    v = values[key]
    if ft["dtype"] == "string":
        return pa.array(list(v[lo:hi]), type=typ)
    v = np.asarray(v[lo:hi], dtype=ft["dtype"])
    if tuple(ft["shape"]) == (1,):
        return pa.array(v.reshape(-1), type=typ)
    return pa.FixedSizeListArray.from_arrays(pa.array(v.reshape(-1)), int(np.prod(ft["shape"])))


def _episode_stats(feats: dict, values: dict, images: dict[str, ImageColumn], starts: np.ndarray, lengths: np.ndarray) -> list[dict]:
    """Per episode and feature: min, max, mean, std, count and the quantiles, as lerobot stores them."""
    out: list[dict] = [{} for _ in lengths]
    for key, ft in feats.items():
        if ft["dtype"] == "string":
            continue
        if ft["dtype"] == "image":
            per_image = _image_stats(images[key].images)
            for e, (s, m) in enumerate(zip(starts, lengths, strict=True)):
                rows = {k: v[images[key].index[s : s + m]] for k, v in per_image.items()}
                mean = rows["mean"].mean(0)
                std = np.sqrt(np.maximum(rows["sq"].mean(0) - mean**2, 0.0))
                st = {"min": rows["min"].min(0), "max": rows["max"].max(0), "mean": mean, "std": std, "count": np.array([m])}
                st.update({f"q{int(round(q * 100)):02d}": rows[f"q{int(round(q * 100)):02d}"].mean(0) for q in QUANTILES})
                out[e][key] = {k: (v if k == "count" else (v / 255.0).reshape(3, 1, 1)) for k, v in st.items()}
            continue
        x = np.asarray(values[key], dtype=np.float64).reshape(len(values[key]), -1)
        mins, maxs = np.minimum.reduceat(x, starts), np.maximum.reduceat(x, starts)
        means = np.add.reduceat(x, starts) / lengths[:, None]
        sq = np.add.reduceat(x * x, starts) / lengths[:, None]
        stds = np.sqrt(np.maximum(sq - means**2, 0.0))
        for e, (s, m) in enumerate(zip(starts, lengths, strict=True)):
            qs = np.quantile(x[s : s + m], QUANTILES, axis=0)
            st = {"min": mins[e], "max": maxs[e], "mean": means[e], "std": stds[e], "count": np.array([m])}
            st.update({f"q{int(round(q * 100)):02d}": qs[i] for i, q in enumerate(QUANTILES)})
            out[e][key] = st
    return out


def _image_stats(images: np.ndarray) -> dict[str, np.ndarray]:
    """Per distinct image and channel (0-255): min, max, mean, mean of squares, quantiles."""
    flat = images.reshape(len(images), -1, 3).astype(np.float64)
    st = {"min": flat.min(1), "max": flat.max(1), "mean": flat.mean(1), "sq": (flat * flat).mean(1)}
    qs = np.quantile(flat, QUANTILES, axis=1)  # (Q, M, 3)
    st.update({f"q{int(round(q * 100)):02d}": qs[i] for i, q in enumerate(QUANTILES)})
    return st
