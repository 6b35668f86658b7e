"""How this project's policies load from a saved folder: lerobot's convention, that weights named for
initialisation (`pretrained_backbone_weights`: an encoder file, a BC checkpoint, a classifier folder) are
read only when a policy is built fresh, never by `from_pretrained`. A saved policy's folder holds every
weight in its own `model.safetensors`, so it loads from that folder alone: copied elsewhere, pushed to
the Hub, evaluated from another directory, after the run that named those weights was deleted."""

from __future__ import annotations

import json
from pathlib import Path

from lerobot.configs.policies import PreTrainedConfig

# `PreTrainedPolicy.from_pretrained`'s own download options, which the config is read with too.
HUB_OPTIONS = ("force_download", "resume_download", "proxies", "token", "cache_dir", "local_files_only", "revision")


class LoadsFromOwnFolder:
    """Mixin for a `PreTrainedPolicy` whose `__init__` takes `from_saved`: `from_pretrained` builds the
    architecture its config records (`from_saved=True`: no initial weights read) and loads every weight,
    strictly, from the folder."""

    @classmethod
    def from_pretrained(cls, pretrained_name_or_path: str | Path, *, config: PreTrainedConfig | None = None, **kwargs: object) -> object:
        if config is None:
            hub = {k: kwargs[k] for k in HUB_OPTIONS if k in kwargs}
            config = PreTrainedConfig.from_pretrained(pretrained_name_or_path=pretrained_name_or_path, **hub)
        _as_saved(config, pretrained_name_or_path, {k: kwargs[k] for k in HUB_OPTIONS if k in kwargs})
        # The dataset checks compare the encoder's weights with the dataset's per-image features: they
        # run once the folder's weights are in, not on the freshly built architecture.
        meta = kwargs.pop("dataset_meta", None)
        policy = super().from_pretrained(pretrained_name_or_path, config=config, from_saved=True, **kwargs)
        if meta is not None:
            from aod_lerobot.policies.checks import check_dataset

            check_dataset(policy, meta)
        return policy

    @classmethod
    def _load_as_safetensor(cls, model: object, model_file: str, map_location: str, strict: bool) -> object:
        # A checkpoint that does not fit the architecture is an error, never a half-random policy.
        return super()._load_as_safetensor(model, model_file, map_location, True)


def _as_saved(config: PreTrainedConfig, pretrained_name_or_path: str | Path, hub: dict[str, object]) -> None:
    """Set each field of `config.SAVED_BEFORE` that the folder's `config.json` lacks to the value such a
    folder behaved as: a default that changed after the folder was saved must not build an architecture
    its weights do not have."""
    legacy = getattr(config, "SAVED_BEFORE", {})
    if not legacy:
        return
    folder = Path(pretrained_name_or_path)
    if folder.is_dir():
        path = folder / "config.json"
    else:
        from huggingface_hub import hf_hub_download

        path = Path(hf_hub_download(repo_id=str(pretrained_name_or_path), filename="config.json", **hub))
    saved = json.loads(path.read_text())
    for key, value in legacy.items():
        if key not in saved:
            setattr(config, key, value)
