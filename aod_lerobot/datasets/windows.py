"""A LeRobot dataset's columns read once into tensors, and the windows a policy's delta indices ask for,
cut from them: the same windows, padding masks and task strings as `LeRobotDataset.__getitem__` gives
under stock `lerobot-train` (tested equal), at the speed of a few tensor gathers instead of one
Arrow query per frame and key.

lerobot's rule (`DatasetReader._get_query_indices`): for the frame at absolute index i of an episode
[start, end) and a delta d, the value is the frame clamp(i + d, start, end - 1), and `<key>_is_pad` is
True where i + d falls outside the episode.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from aod_lerobot.errors import AODInputError

FPS = 10  # the export's frame rate: a rollout's timestamps are its frame indices over it

# Columns every window carries as lerobot's items do (the current frame's).
BOOKKEEPING = ("index", "episode_index", "frame_index", "timestamp", "task_index")


class FrameStore:
    """Frames of whole episodes as columns (tensors, or lists of strings), with each frame's episode
    bounds: what `batch` cuts windows from. `append` adds episodes (DAgger's aggregate grows so)."""

    def __init__(self, columns: dict[str, torch.Tensor | list], lengths: Sequence[int], task_index: Sequence[int], task_names: Sequence[str],
                 images: Sequence[str] = (), strings: Sequence[str] = ()) -> None:  # fmt: skip
        self.keys = [k for k in columns if k not in BOOKKEEPING]
        self.images, self.strings = list(images), list(strings)
        self.task_names = list(task_names)
        self.columns: dict = {k: (list(v) if k in self.strings else v) for k, v in columns.items() if k not in BOOKKEEPING}
        self.n = 0
        self.columns.update({k: torch.zeros(0, dtype=torch.float32 if k == "timestamp" else torch.long) for k in BOOKKEEPING})
        self.absolute = self.start = self.end = torch.zeros(0, dtype=torch.long)
        for k in self.keys:
            self.columns[k] = self.columns[k][:0]
        self.append(columns, lengths, task_index)

    def append(self, columns: dict[str, torch.Tensor | list], lengths: Sequence[int], task_index: Sequence[int]) -> None:
        """Add episodes of `lengths` frames (`columns` holds their frames in order), one task each."""
        lengths = torch.as_tensor(list(lengths), dtype=torch.long)
        m = int(lengths.sum())
        for k in self.keys:
            v = columns[k]
            if len(v) != m:
                raise AODInputError(f"frame store: column {k!r} has {len(v)} frames for episodes of {m}")
            self.columns[k] = self.columns[k] + list(v) if k in self.strings else torch.cat([self.columns[k], torch.as_tensor(v)])
        first_episode = int(self.columns["episode_index"].max()) + 1 if self.n else 0
        episode = torch.repeat_interleave(torch.arange(len(lengths)), lengths)
        starts = self.n + torch.cumsum(lengths, 0) - lengths
        frame = torch.arange(m) - starts[episode] + self.n
        new = {"index": torch.arange(self.n, self.n + m), "episode_index": first_episode + episode, "frame_index": frame,
               "timestamp": frame.float() / FPS, "task_index": torch.as_tensor(list(task_index), dtype=torch.long)[episode]}  # fmt: skip
        for k, v in new.items():
            self.columns[k] = torch.cat([self.columns[k], v])
        self.absolute = torch.cat([self.absolute, new["index"]])
        self.start = torch.cat([self.start, starts[episode]])
        self.end = torch.cat([self.end, (starts + lengths)[episode]])
        self.n += m
        self.row_of = torch.arange(self.n)

    def __len__(self) -> int:
        return self.n

    def value(self, key: str, rows: torch.Tensor) -> torch.Tensor | list[str]:
        if key in self.strings:
            col = self.columns[key]
            return [col[int(r)] for r in rows.reshape(-1)] if rows.ndim == 1 else [[col[int(r)] for r in row] for row in rows]
        v = self.columns[key][rows]
        return v.float() / 255.0 if key in self.images and v.dtype == torch.uint8 else v

    def batch(self, rows: torch.Tensor | Sequence[int], delta_indices: dict[str, Sequence[int]] | None = None) -> dict:
        """The collated batch of frames `rows`, with windows for the keys of `delta_indices` (as
        `default_collate([dataset[i] for i in rows])` under those delta indices)."""
        rows = torch.as_tensor(rows, dtype=torch.long)
        out: dict = {k: self.value(k, rows) for k in self.keys if not delta_indices or k not in delta_indices}
        if delta_indices:
            a, lo, hi = self.absolute[rows, None], self.start[rows, None], self.end[rows, None]
            for key, deltas in delta_indices.items():
                if key not in self.columns:
                    raise AODInputError(f"the policy asks for a window of {key!r}, which the in-memory frames do not hold")
                q = a + torch.as_tensor(list(deltas), dtype=torch.long)[None]
                out[key] = self.value(key, self.row_of[torch.minimum(torch.maximum(q, lo), hi - 1)])
                out[f"{key}_is_pad"] = (q < lo) | (q >= hi)
        for k in BOOKKEEPING:
            out[k] = self.columns[k][rows]
        out["task"] = [self.task_names[int(t)] for t in out["task_index"]]
        return out


class InMemoryFrames(FrameStore):
    """Every frame of `dataset` for `keys` (its non-image features by default), in memory.

    Image features are kept as uint8 (C, H, W) and turned into lerobot's float [0, 1] on the way out;
    string features (the frame's scan and image name) as lists.
    """

    def __init__(self, dataset: LeRobotDataset, keys: Sequence[str] | None = None) -> None:
        meta = dataset.meta
        features = meta.features
        if keys is None:
            keys = [k for k, ft in features.items() if ft["dtype"] not in ("image", "video") and k not in BOOKKEEPING]
        unknown = [k for k in keys if k not in features]
        if unknown:
            raise AODInputError(f"dataset {dataset.root}: no feature {', '.join(unknown)} (it has {', '.join(features)})")
        self.keys = [k for k in keys if k not in BOOKKEEPING]
        self.images = [k for k in self.keys if features[k]["dtype"] in ("image", "video")]
        self.strings = [k for k in self.keys if features[k]["dtype"] == "string"]
        hf = dataset.hf_dataset
        cols = hf.select_columns([*self.keys, *BOOKKEEPING]).with_format("torch")[:]
        self.columns: dict[str, torch.Tensor] = {}
        for k in self.keys:
            v = cols[k]
            if k in self.images:
                # with_format("torch") gives (H, W, C) uint8; lerobot's items are (C, H, W) floats in [0, 1].
                v = torch.stack(list(v)) if isinstance(v, list) else v
                v = v.permute(0, 3, 1, 2).contiguous() if v.shape[-1] in (1, 3, 4) and v.ndim == 4 else v
            self.columns[k] = v
        for k in BOOKKEEPING:
            self.columns[k] = cols[k]
        self.n = len(self.columns["index"])
        absolute = self.columns["index"].long()
        # Rows are absolute indices unless the dataset selected some episodes.
        self.row_of = torch.full((int(absolute.max()) + 1 if self.n else 0,), -1, dtype=torch.long)
        self.row_of[absolute] = torch.arange(self.n)
        episodes = meta.episodes
        ep = self.columns["episode_index"].long()
        starts = torch.tensor([int(episodes[int(e)]["dataset_from_index"]) for e in range(len(episodes))], dtype=torch.long)
        ends = torch.tensor([int(episodes[int(e)]["dataset_to_index"]) for e in range(len(episodes))], dtype=torch.long)
        self.start, self.end, self.absolute = starts[ep], ends[ep], absolute
        self.task_names = [str(name) for name in meta.tasks.index]
        self.fps = meta.fps

    def append(self, columns: dict, lengths: Sequence[int], task_index: Sequence[int]) -> None:
        raise AODInputError("a LeRobot dataset's frames are read as they are: add episodes to a FrameStore")


def delta_indices(policy_config: object, dataset_features: Sequence[str]) -> dict[str, list[int]] | None:
    """The delta indices a policy asks of each dataset feature, by lerobot's own rule
    (`resolve_delta_timestamps`: `action` takes the action deltas, every `observation.*` the observation deltas)."""
    out = {}
    for key in dataset_features:
        if key == "action" and policy_config.action_delta_indices is not None:
            out[key] = list(policy_config.action_delta_indices)
        if key.startswith("observation.") and policy_config.observation_delta_indices is not None:
            out[key] = list(policy_config.observation_delta_indices)
    return out or None
