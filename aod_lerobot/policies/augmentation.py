"""Training augmentations of the policies' inputs, each of which keeps the label right.

`random_shift` moves each image by a few pixels, as DrQ and lerobot's diffusion policy augment.

`mirror` shows a batch in a mirror. A home reflected left to right is a home as well, and the reflection
of an optimal path in it is an optimal path there. So a reflected sample is a correct sample of a home no
scan holds: the image flipped horizontally, the target's box reflected (x -> 1 - x), the feasibility of
`left`/`right` and of `rotate_ccw`/`rotate_cw` swapped, the label relabelled the same way. This needs no
property of a home or of a generator, only a camera that looks straight ahead (AVDB's convention), and it
holds for every heading step and move set. The distance and the target's identity are the same in the
mirror. The scan-frame pose is not reflected, since each scan has its own frame, and neither is a CMG
feature, a graph of the unreflected home. So policies that read those refuse `mirror`.
"""

from __future__ import annotations

import torch
from lerobot.utils.constants import ACTION, OBS_IMAGE, OBS_STATE
from torch import Tensor, nn

from aod_lerobot.avdb.scene import ACTION_INDEX, ACTIONS, MOVES
from aod_lerobot.avdb.state import BOX, OBS_MOVE_OUTCOMES, OBS_OPTIMAL, STATE_NAMES

_REFLECTED = {"left": "right", "right": "left", "rotate_ccw": "rotate_cw", "rotate_cw": "rotate_ccw"}
# action index -> the index of its reflection
ACTION_MIRROR: tuple[int, ...] = tuple(ACTION_INDEX[_REFLECTED.get(a, a)] for a in ACTIONS)
# observation.state column -> the column its reflection reads from: the feasibility bits of reflected
# moves swap (the box is reflected in `mirror_state`)
STATE_MIRROR: tuple[int, ...] = tuple(STATE_NAMES.index(f"can_{_REFLECTED.get(n[4:], n[4:])}") if n.startswith("can_") else c
                                      for c, n in enumerate(STATE_NAMES))  # fmt: skip


def random_shift(images: Tensor, pad: int, generator: torch.Generator | None = None) -> Tensor:
    """(B, 3, H, W) images, each moved by up to `pad` pixels in x and y (edge pixels repeated): the same
    scene a little off-centre, so that features keyed to exact pixel positions of one home stop paying.
    Training only; evaluation sees the images as they are."""
    if pad <= 0:
        return images
    b, _, h, w = images.shape
    padded = nn.functional.pad(images, (pad, pad, pad, pad), mode="replicate")
    dy, dx = torch.randint(0, 2 * pad + 1, (2, b), generator=generator).tolist()
    return torch.stack([padded[i, :, y : y + h, x : x + w] for i, (y, x) in enumerate(zip(dy, dx, strict=True))])


def mirror_state(state: Tensor) -> Tensor:
    """(..., STATE_DIM) `observation.state` rows as `avdb.state` writes them (not normalised), reflected.
    A box of zeros (the target out of view) stays zeros."""
    out = state[..., list(STATE_MIRROR)].clone()
    x1, y1, x2, y2 = state[..., BOX].unbind(-1)
    reflected = torch.stack([1 - x2, y1, 1 - x1, y2], dim=-1)
    out[..., BOX] = torch.where((x2 > x1)[..., None], reflected, state[..., BOX])
    return out


def mirror(batch: dict[str, Tensor], which: Tensor, state_mean: Tensor, state_std: Tensor) -> dict[str, Tensor]:
    """The batch with the samples where `which` (B,) is true reflected; B is `observation.state`'s first axis,
    and a sample's whole window is reflected when the batch holds windows (B, T, ...). `observation.state`
    arrives as lerobot's processor normalised it, (x - mean) / (std + eps), with `state_mean` and `state_std`
    (STATE_DIM,) those statistics: it is reflected in the units the env wrote, then normalised again."""
    out = dict(batch)

    def pick(x: Tensor, reflected: Tensor) -> Tensor:
        return torch.where(which.reshape(-1, *[1] * (x.ndim - 1)), reflected, x)

    if OBS_IMAGE in batch:
        out[OBS_IMAGE] = pick(batch[OBS_IMAGE], batch[OBS_IMAGE].flip(-1))
    state = batch[OBS_STATE]
    raw = state * state_std + state_mean
    out[OBS_STATE] = pick(state, (mirror_state(raw) - state_mean) / state_std)
    table = torch.tensor(ACTION_MIRROR, device=which.device)
    action = batch[ACTION]
    # Read as the policies read it: lerobot's processor may hand scalar labels over as (1, B).
    rows = action.reshape(which.shape[0], -1)
    out[ACTION] = pick(rows, table[rows.long()].to(action.dtype)).reshape(action.shape)
    if OBS_OPTIMAL in batch:
        out[OBS_OPTIMAL] = pick(batch[OBS_OPTIMAL], batch[OBS_OPTIMAL][..., list(ACTION_MIRROR)])
    if OBS_MOVE_OUTCOMES in batch:  # one flag per move: the moves' own reflection
        out[OBS_MOVE_OUTCOMES] = pick(batch[OBS_MOVE_OUTCOMES], batch[OBS_MOVE_OUTCOMES][..., list(ACTION_MIRROR[: len(MOVES)])])
    return out
