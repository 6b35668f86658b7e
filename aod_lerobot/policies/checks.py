"""Checks a policy makes of the dataset it is built on (lerobot hands `dataset_meta` to a policy's
constructor): every input the policy takes is there, per-image features come from the policy's own
encoder, and the CMG feature was built with the policy's settings. Each failure names the feature."""

from __future__ import annotations

import json
from pathlib import Path

from aod_lerobot.avdb.state import STATE_NAMES, state_inputs
from aod_lerobot.errors import AODInputError
from aod_lerobot.policies.encoders import fingerprint

AOD_META_FILE = "meta/aod_lerobot.json"
OBS_IMAGE_FEATURES = "observation.view_features"
OBS_CMG = "observation.cmg"
OBS_STATE = "observation.state"


def check_dataset(policy: object, meta: object) -> None:
    """Raise `AODInputError` when `meta` (a LeRobotDatasetMetadata) cannot feed `policy`; on success,
    record the per-image features' fingerprint and resolution in the policy's config."""
    config = policy.config
    features = getattr(meta, "features", {})
    root = getattr(meta, "root", None)
    missing = [k for k in config.input_features if k not in features]
    if missing:
        raise AODInputError(f"{policy.name}: the dataset at {root} lacks the input feature(s) {', '.join(missing)} this policy was trained with")
    _check_state(policy, features.get(OBS_STATE), root)
    path = Path(root) / AOD_META_FILE if root is not None else None
    aod = json.loads(path.read_text()) if path is not None and path.is_file() else {}
    if OBS_IMAGE_FEATURES in config.input_features:
        expected = (aod.get("image_features") or {}).get("fingerprint")
        actual = fingerprint(policy.encoder, tuple(aod.get("resolution", (0, 0))))
        if expected != actual:
            raise AODInputError(
                f"{policy.name}: {OBS_IMAGE_FEATURES} of the dataset at {root} were computed by encoder {expected!r}, but this policy's "
                f"encoder (pretrained_backbone_weights={config.pretrained_backbone_weights!r}) is {actual!r}: build the policy with the "
                f"weights the dataset names ({(aod.get('image_features') or {}).get('weights')!r})"
            )
        config.image_features_fingerprint = actual
        config.image_resolution = list(aod["resolution"])
    elif not getattr(config, "image_features", None) and aod.get("resolution"):
        config.image_resolution = list(aod["resolution"])  # a policy that reads no image still runs at a resolution
    gfe = getattr(config, "gfe_config", None)
    if OBS_CMG in config.input_features and aod.get("gfe") and gfe is not None:
        own = gfe().to_json()
        if aod["gfe"] != own:
            raise AODInputError(f"{policy.name}: the dataset's {OBS_CMG} was built with GFE settings {aod['gfe']}, the policy's are {own} (set --policy.gfe_*)")


def _check_state(policy: object, state: dict | None, root: object) -> None:
    """The state entries the policy reads must be in the dataset, at the same places: an export from
    before the distance entries has a shorter `observation.state`."""
    config = policy.config
    index = state_inputs(getattr(config, "use_pose", False), getattr(config, "use_distance", False))
    names = (state or {}).get("names")
    if not isinstance(names, list):
        return  # not one of our exports: nothing to compare
    wanted = [STATE_NAMES[i] for i in index]
    have = [names[i] if i < len(names) else None for i in index]
    if have != wanted:
        lacking = [w for w, h in zip(wanted, have, strict=True) if w != h]
        raise AODInputError(
            f"{policy.name}: {OBS_STATE} of the dataset at {root} has entries {names}; the policy reads {wanted} and finds "
            f"{lacking} missing or out of place: re-export the dataset with this version (aod dataset export)"
        )


def policy_resolution(policy_config: object) -> tuple[int, int]:
    """(W, H) of the images a policy was trained on: its image input, or the resolution its per-image
    features were computed at (recorded by the export in the dataset, read at training)."""
    images = getattr(policy_config, "image_features", {})
    if images:
        image = next(iter(images.values()))
        return int(image.shape[2]), int(image.shape[1])  # (W, H) from (C, H, W)
    res = getattr(policy_config, "image_resolution", None)
    if res:
        return int(res[0]), int(res[1])
    raise AODInputError(f"{policy_config.type}: cannot tell the image resolution the policy was trained on")
