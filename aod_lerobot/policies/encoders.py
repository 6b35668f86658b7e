"""Image encoders every policy of the project shares: `cnn` (a small CNN trained from scratch; works
offline), `torchvision:<name>` and `timm:<name>` (e.g. `timm:seresnet50`, the paper's SE-ResNet50),
optionally with the user's own weights and frozen, and `classifier` (the convolutional trunk of the
project's instance classifier, `aod train classifier`, trained on instance labels of box crops: the
counterpart here of an ImageNet-pretrained backbone, read from its folder in
`pretrained_backbone_weights`).

Weights are never downloaded by this module: `pretrained_backbone_weights` is a local file (.pt,
.pth, .bin, .safetensors), a saved lerobot policy folder of this project (its encoder is taken: "a
policy's own encoder", e.g. an `aod_bc` checkpoint), or for torchvision a weights enum name
(`DEFAULT`, `IMAGENET1K_V1`) that torchvision resolves from the user's torch hub cache. Weights must
fit the backbone exactly (the classification head aside, which the encoder drops): a missing or
unexpected key is an error, never a silently random backbone.

`ImageEncoder` puts the ImageNet normalisation inside the module, so that every path (lerobot's
processors, torchrl rollouts, per-image feature caches) feeds the backbone the same numbers.
`fingerprint` names an encoder's weights and input resolution, the key of per-image feature caches.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import torch
import torch.nn.functional as F  # noqa: N812
from torch import Tensor, nn

from aod_lerobot.avdb.instances import AVDB_INSTANCES
from aod_lerobot.errors import AODInputError

OBS_TARGET_ID = "observation.target_id"
NUM_INSTANCE_IDS = max(AVDB_INSTANCES.values()) + 1

ENCODER_KINDS = ("cnn", "torchvision", "timm", "classifier")
WEIGHT_SUFFIXES = (".pt", ".pth", ".safetensors", ".bin")
# Where this project's policies keep their image encoder in their state dicts.
POLICY_ENCODER_PREFIXES = (
    "backbone.backbone.module.", "backbone.backbone.", "backbone.module.", "backbone.", "encoder.backbone.module.", "encoder.backbone.",
)  # fmt: skip
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


CNN_WIDTH = 32  # SmallCNN's first layer's channels: `cnn` is `cnn:32`


def check_encoder_name(encoder: str) -> None:
    kind, _, name = encoder.partition(":")
    if kind not in ENCODER_KINDS or (kind not in ("cnn", "classifier") and not name) or (kind == "classifier" and name):
        raise AODInputError(f"encoder must be 'cnn', 'cnn:<width>', 'classifier', 'torchvision:<name>' or 'timm:<name>', got {encoder!r}")
    if kind == "cnn" and name and not (name.isdigit() and int(name) >= 1):
        raise AODInputError(f"encoder {encoder!r}: the width of 'cnn:<width>' is its first layer's channels, an integer >= 1 (default {CNN_WIDTH})")


class SmallCNN(nn.Module):
    """A compact encoder that trains from scratch on a CPU in minutes; `width` channels in its first layer,
    doubling twice (32: 32, 64, 64, 128), the lever of how much of the train homes' views it can hold."""

    def __init__(self, out_dim: int, width: int = CNN_WIDTH, in_channels: int = 3) -> None:
        super().__init__()
        w = width
        self.net = nn.Sequential(
            nn.Conv2d(in_channels, w, 5, stride=2, padding=2), nn.ReLU(),
            nn.Conv2d(w, 2 * w, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(2 * w, 2 * w, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(2 * w, 4 * w, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d((2, 4)), nn.Flatten(),
        )  # fmt: skip
        self.proj = nn.Linear(4 * w * 8, out_dim)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(self.net(x))


def _read_state_dict(path: str) -> dict[str, Tensor]:
    if Path(path).is_dir():
        return _policy_encoder_state(Path(path))
    if not Path(path).is_file():
        raise AODInputError(f"backbone weights file {path} does not exist")
    if path.endswith(".safetensors"):
        from safetensors.torch import load_file

        return load_file(path)
    state = torch.load(path, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and "state_dict" in state and isinstance(state["state_dict"], dict):
        state = state["state_dict"]  # a training checkpoint around the weights
    if not isinstance(state, dict):
        raise AODInputError(f"backbone weights file {path}: expected a state dict, got {type(state).__name__}")
    return state


def _policy_encoder_state(folder: Path) -> dict[str, Tensor]:
    """The image encoder's weights inside a saved policy folder (`pretrained_model/`)."""
    from safetensors.torch import load_file

    model_file = folder / "model.safetensors"
    if not model_file.is_file():
        raise AODInputError(f"backbone weights {folder}: a folder must be a saved policy (no model.safetensors in it)")
    state = load_file(str(model_file))
    for prefix in POLICY_ENCODER_PREFIXES:
        picked = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
        if picked:
            return picked
    raise AODInputError(f"backbone weights {model_file}: no image encoder in it (no keys under {', '.join(POLICY_ENCODER_PREFIXES)})")


def load_backbone_weights(model: nn.Module, path: str, head_prefixes: tuple[str, ...] = ()) -> None:
    """Load `path` into `model` strictly; keys of the dropped classification head are ignored."""
    state = {k: v for k, v in _read_state_dict(path).items() if not k.startswith(head_prefixes)}
    try:
        result = model.load_state_dict(state, strict=False)
    except RuntimeError as exc:  # shapes that do not fit
        raise AODInputError(f"backbone weights {path} do not fit {type(model).__name__}: {exc}") from exc
    problems = []
    if result.missing_keys:
        problems.append(f"missing keys {result.missing_keys[:5]}{' ...' if len(result.missing_keys) > 5 else ''} ({len(result.missing_keys)})")
    if result.unexpected_keys:
        n = len(result.unexpected_keys)
        problems.append(f"unexpected keys {result.unexpected_keys[:5]}{' ...' if n > 5 else ''} ({n})")
    if problems:
        raise AODInputError(f"backbone weights file {path} does not fit {type(model).__name__}: {'; '.join(problems)}")


def build_encoder(encoder: str, out_dim: int, weights: str | None = None, freeze: bool = False, *, architecture_only: bool = False) -> tuple[nn.Module, int]:
    """(module mapping (B, 3, H, W) in [0, 1] to (B, D), D). `architecture_only`: the module a saved policy's
    weights are loaded into (no weights read; the classifier trunk's width from `out_dim`)."""
    check_encoder_name(encoder)
    if weights and (Path(weights) / "config.json").is_file():
        # A saved policy: its encoder's own settings decide the architecture the weights fit.
        import json

        saved = json.loads((Path(weights) / "config.json").read_text())
        if saved.get("box_channel"):
            raise AODInputError(f"backbone weights {weights}: that policy's encoder reads the target's box as a fourth image channel "
                                "(box_channel), so it has no features of an image alone to give")  # fmt: skip
        if saved.get("encoder", encoder) != encoder:
            raise AODInputError(f"backbone weights {weights}: that policy's encoder is {saved['encoder']!r}, not {encoder!r}")
        out_dim = int(saved.get("image_feature_dim", out_dim))
    kind, _, name = encoder.partition(":")
    if kind == "classifier":
        model, dim = classifier_trunk(None, out_dim) if architecture_only else classifier_trunk(weights)
    elif kind == "cnn":
        model: nn.Module = SmallCNN(out_dim, int(name) if name else CNN_WIDTH)
        dim = out_dim
        if weights:
            load_backbone_weights(model, weights)
    elif kind == "torchvision":
        import torchvision

        is_file = weights is not None and (weights.endswith(WEIGHT_SUFFIXES) or Path(weights).is_dir())
        model = torchvision.models.get_model(name, weights=None if (weights is None or is_file) else weights)
        if hasattr(model, "fc"):
            dim, head = model.fc.in_features, ("fc.",)
            model.fc = nn.Identity()
        else:
            dim, head = model.classifier[-1].in_features, ("classifier.",)
            model.classifier = nn.Identity()
        if is_file:
            load_backbone_weights(model, weights, head)
    else:
        try:
            import timm
        except ImportError as exc:
            raise AODInputError(f"encoder {encoder!r} needs timm (pip install timm)") from exc
        model = timm.create_model(name, pretrained=False, num_classes=0)
        dim = model.num_features
        if weights:
            classifier = model.default_cfg.get("classifier", "fc")
            load_backbone_weights(model, weights, (f"{classifier}.",))
    if freeze:
        model = Frozen(model)
    return model, dim


def build_policy_encoder(config: object, freeze: bool, from_saved: bool) -> ImageEncoder:
    """The image encoder a policy config names (`encoder`, `pretrained_backbone_weights`, `image_feature_dim`).
    Built fresh, it reads the weights and records in the config the width they gave, so that the saved
    config alone rebuilds the architecture; `from_saved` (a policy's own folder, `saved.LoadsFromOwnFolder`)
    reads no weights: every weight is in the folder's model.safetensors."""
    weights = None if from_saved else config.pretrained_backbone_weights
    if getattr(config, "box_channel", False):
        kind, _, width = config.encoder.partition(":")
        if kind != "cnn" or weights:
            raise AODInputError(f"--policy.box_channel=true gives the encoder a fourth input channel: it needs --policy.encoder=cnn[:width] "
                                f"trained from scratch, not {config.encoder!r}{' with weights' if weights else ''}")  # fmt: skip
        return ImageEncoder(SmallCNN(config.image_feature_dim, int(width) if width else CNN_WIDTH, in_channels=4), config.image_feature_dim)
    backbone, dim = build_encoder(config.encoder, config.image_feature_dim, weights, freeze, architecture_only=from_saved)
    config.image_feature_dim = dim
    return ImageEncoder(backbone, dim)


class ClassifierTrunk(nn.Module):
    """The instance classifier's convolutional trunk and global pooling (its last layer dropped), on whole
    images: the input arrives ImageNet-normalised (`ImageEncoder`) and is brought to the classifier's own
    scaling, (x - 0.5) / 0.25, first."""

    def __init__(self, net: nn.Sequential) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(3, 1, 1), persistent=False)

    def forward(self, x: Tensor) -> Tensor:
        return self.net((x * self.std + self.mean - 0.5) / 0.25)


def classifier_trunk(weights: str | None, width: int | None = None) -> tuple[nn.Module, int]:
    """The trunk of a saved `InstanceClassifier` (`aod train classifier`'s folder), and its feature width;
    with no weights and a `width`, the untrained trunk of that width (what a saved policy loads into)."""
    from aod_lerobot.envs.classifier import InstanceClassifier

    if not weights and width:
        clf = InstanceClassifier(width=width // 4)  # the trunk ends in 4 x width channels
        return ClassifierTrunk(nn.Sequential(*list(clf.net)[:-1])), clf.net[-1].in_features
    if not weights:
        raise AODInputError("encoder 'classifier' needs --policy.pretrained_backbone_weights: a folder of `aod train classifier`")
    folder = Path(weights)
    cfg_file = folder / "config.json"
    if not cfg_file.is_file():
        raise AODInputError(f"encoder 'classifier': {folder} is not a saved classifier (no config.json)")
    import json

    if "n_classes" not in json.loads(cfg_file.read_text()):
        raise AODInputError(f"encoder 'classifier': {folder} is not a folder of `aod train classifier` (its config.json has no n_classes)")
    clf = InstanceClassifier.from_pretrained(folder)
    width = clf.net[-1].in_features
    return ClassifierTrunk(nn.Sequential(*list(clf.net)[:-1])), width


class Frozen(nn.Module):
    """A backbone whose weights never change: no gradients, and batch-norm statistics stay those of its
    weights (the module stays in eval mode when the policy around it trains)."""

    def __init__(self, module: nn.Module) -> None:
        super().__init__()
        self.module = module
        for p in module.parameters():
            p.requires_grad_(False)
        module.eval()

    def train(self, mode: bool = True) -> Frozen:
        super().train(mode)
        self.module.eval()
        return self

    def forward(self, x: Tensor) -> Tensor:
        return self.module(x)


class ImageEncoder(nn.Module):
    """(..., 3, H, W) images in [0, 1] -> (..., D) features: ImageNet normalisation, then the backbone.
    `extra` (..., C, H, W) channels, when given, join the normalised image (`box_mask`'s target channel)."""

    def __init__(self, backbone: nn.Module, dim: int) -> None:
        super().__init__()
        self.backbone = backbone
        self.dim = dim
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(3, 1, 1), persistent=False)

    def forward(self, image: Tensor, extra: Tensor | None = None) -> Tensor:
        lead = image.shape[:-3]
        x = (image - self.mean) / self.std
        if extra is not None:
            x = torch.cat([x, extra], dim=-3)
        return self.backbone(x.reshape(-1, *x.shape[-3:])).reshape(*lead, -1)


def box_mask(box: Tensor, height: int, width: int) -> Tensor:
    """(B, 4) target boxes (x1, y1, x2, y2 over the image's width and height) -> (B, 1, H, W): 1 at the pixels
    whose centre lies inside the box, 0 elsewhere and everywhere for a box of zeros (the target out of view).
    As a fourth image channel (`box_channel`), it lets the encoder's filters see what stands where relative to
    the target (a wall beside it, the image's edge), the relation that holds in any home."""
    xs = (torch.arange(width, dtype=box.dtype, device=box.device) + 0.5) / width
    ys = (torch.arange(height, dtype=box.dtype, device=box.device) + 0.5) / height
    inside_x = (xs[None] >= box[:, 0:1]) & (xs[None] <= box[:, 2:3])
    inside_y = (ys[None] >= box[:, 1:2]) & (ys[None] <= box[:, 3:4])
    return (inside_y[:, :, None] & inside_x[:, None, :]).to(box.dtype)[:, None]


def fingerprint(module: nn.Module, resolution: tuple[int, int]) -> str:
    """A short stable name of an encoder's weights and input resolution (W, H)."""
    h = hashlib.sha256(f"{type(module).__name__}:{resolution[0]}x{resolution[1]}".encode())
    for key, value in sorted(module.state_dict().items()):
        h.update(key.encode())
        h.update(value.detach().to("cpu", torch.float32).contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


class TargetCrop(nn.Module):
    """(B, 3, H, W) images in [0, 1] and (B, 4) target boxes (x1, y1, x2, y2 over the image's width and
    height, `observation.state[0:4]`) -> (B, dim) features of the pixels around the box, resampled to a
    `size` x `size` square (`torchvision.ops.roi_align`) and encoded by a small CNN.

    A target-centred view (issue 26): what the object looks like and what stands right beside it, at the
    same scale whatever its distance, and never the room's layout that a whole-image encoder learns as the
    homes it trained on. The square's side is the box's longer side times (1 + 2 `context`), at least 4
    pixels; a box not in view (all zeros) gives zero features."""

    def __init__(self, size: int, dim: int, context: float = 0.5) -> None:
        super().__init__()
        self.size, self.dim, self.context = size, dim, context
        self.net = nn.Sequential(
            nn.Conv2d(3, 32, 3, stride=2, padding=1), nn.ReLU(),
            nn.Conv2d(32, 64, 3, stride=2, padding=1), nn.ReLU(),
            nn.AdaptiveAvgPool2d(1), nn.Flatten(), nn.Linear(64, dim),
        )  # fmt: skip
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(3, 1, 1), persistent=False)

    def crops(self, image: Tensor, box: Tensor) -> Tensor:
        """(B, 3, size, size) normalised crops, the network's input."""
        from torchvision.ops import roi_align

        b, _, h, w = image.shape
        x1, y1, x2, y2 = (box[:, i] * s for i, s in enumerate((w, h, w, h)))
        side = (torch.maximum(x2 - x1, y2 - y1) * (1 + 2 * self.context)).clamp(min=4.0)
        cx, cy = (x1 + x2) / 2, (y1 + y2) / 2
        rois = torch.stack([torch.arange(b, dtype=image.dtype, device=image.device), cx - side / 2, cy - side / 2, cx + side / 2, cy + side / 2], 1)
        return roi_align((image - self.mean) / self.std, rois, output_size=self.size, spatial_scale=1.0, sampling_ratio=2, aligned=True)

    def forward(self, image: Tensor, box: Tensor) -> Tensor:
        seen = ((box[:, 2] > box[:, 0]) & (box[:, 3] > box[:, 1])).to(image.dtype)
        return self.net(self.crops(image, box)) * seen[:, None]


class ObservationFusion(nn.Module):
    """Image features, an embedding of the state entries the policy reads (`state_index`: the target box
    and the feasible-action mask, and the pose or the target's distance when asked) and, with
    `identity_dim`, an embedding of the target's identity, concatenated: the observation stream every
    policy builds on (gail_aod feeds it to its LSTM, the deep-RL baselines to their heads)."""

    def __init__(self, state_index: list[int], embed_dim: int, identity_dim: int = 0) -> None:
        super().__init__()
        self.register_buffer("state_index", torch.tensor(state_index, dtype=torch.long), persistent=False)
        self.embed = nn.Sequential(nn.Linear(len(state_index), embed_dim), nn.ReLU())
        self.identity = TargetIdentity(identity_dim) if identity_dim else None

    def forward(self, image_features: Tensor, state: Tensor, target_id: Tensor | None = None) -> Tensor:
        parts = [image_features, self.embed(state.index_select(-1, self.state_index))]
        if self.identity is not None:
            parts.append(self.identity(target_id))
        return torch.cat(parts, dim=-1)


class TargetIdentity(nn.Module):
    """An embedding of the target's identity over AVDB's instance vocabulary (the task string names the
    instance; `target_ids` turns batches of task strings into ids)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.embedding = nn.Embedding(NUM_INSTANCE_IDS, dim)

    def forward(self, target_id: Tensor) -> Tensor:
        """(..., 1) instance ids, the env's `target_id` layout -> (..., dim)."""
        return self.embedding(target_id.long()[..., 0])


def target_ids(batch: dict, shape: tuple[int, ...]) -> Tensor:
    """(*shape, 1) instance ids of a batch's targets: `observation.target_id` (torchrl rollouts), else
    the task strings (lerobot datasets, aod eval, lerobot-eval), broadcast over a time axis."""
    if OBS_TARGET_ID in batch:
        return batch[OBS_TARGET_ID].long().reshape(*shape, 1)
    tasks = batch.get("task")
    if tasks is None:
        raise AODInputError(f"the policy takes the target's identity: the batch has neither a task string nor {OBS_TARGET_ID}")
    names = [tasks] if isinstance(tasks, str) else list(tasks)
    unknown = sorted({t for t in names if t not in AVDB_INSTANCES})
    if unknown:
        raise AODInputError(f"task string(s) {unknown} name no AVDB instance: the identity input needs the target's instance name")
    ids = torch.tensor([AVDB_INSTANCES[t] for t in names], dtype=torch.long)
    return ids.view(len(names), *([1] * len(shape))).expand(*shape, 1)


def select_from_logits(logits: Tensor, selection: str) -> Tensor:
    """(B, 1) the action a policy's `select_action` takes from its logits: sampled (`sample`) or greedy."""
    if selection == "sample":
        return torch.distributions.Categorical(logits=logits).sample().unsqueeze(-1)
    return logits.argmax(-1, keepdim=True)


def mlp(n_in: int, hidden: int, n_out: int) -> nn.Sequential:
    """Two hidden ReLU layers: the heads of the policies."""
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, n_out))


def outcome_head(n_in: int, hidden: int, n_moves: int) -> nn.Sequential:
    """Per move, the logit that it keeps the target in view (`observation.move_outcomes`): `aod_bc`'s second
    head, which `gail_aod` takes over from the BC it starts as."""
    return nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU(), nn.Linear(hidden, n_moves))


class DoneFromDistance(nn.Module):
    """Whether to stop, from the target's distance and its flag alone (`observation.state[DISTANCE]` in metres,
    the task's own measure): the logit s (tau - d), a learned threshold tau and sharpness s, and no stop while
    the distance is unknown. A task ends within the goal distance whatever the home looks like, so nothing of
    the train homes' appearance can move where the policy stops; one threshold, because the expert's labels
    are one (done exactly where d <= the goal distance)."""

    UNKNOWN = 20.0  # the logit while the distance is unknown (its flag 0): never a stop, however sharp the threshold

    def __init__(self, tau: float = 1.0, sharpness: float = 10.0) -> None:
        super().__init__()
        self.tau = nn.Parameter(torch.tensor(float(tau)))
        self.log_sharpness = nn.Parameter(torch.tensor(math.log(sharpness)))

    def forward(self, distance: Tensor) -> Tensor:
        """(..., 2) distance in metres and its flag -> (..., 1) logit that the task is done."""
        d, known = distance[..., :1], distance[..., 1:2]
        return known * self.log_sharpness.exp() * (self.tau - d) - self.UNKNOWN * (1.0 - known)


def with_done_gate(logits: Tensor, done: Tensor, done_index: int) -> Tensor:
    """The log-probabilities of a policy that first decides `done` (probability sigmoid(done)) and otherwise
    picks a move from `logits`' moves: log sigmoid(done) for done, log(1 - sigmoid(done)) + log softmax over
    the moves for each move. Their cross-entropy is the gate's binary cross-entropy plus the moves' own on
    the frames where the label is a move. Their argmax stops where sigmoid(done) outweighs the best move's
    share of the rest: off a sharp threshold's few centimetres that is the gate's answer alone, so the moves'
    scale, which an unseen home changes, does not decide whether to stop."""
    moves = torch.cat([logits[..., :done_index], logits[..., done_index + 1 :]], dim=-1).log_softmax(-1) + F.logsigmoid(-done)
    return torch.cat([moves[..., :done_index], F.logsigmoid(done), moves[..., done_index:]], dim=-1)


def gated_scores_without(scores: Tensor, vetoed: Tensor, done_index: int) -> Tensor:
    """`with_done_gate`'s log-probabilities given that the moves `vetoed` (a bool mask over the actions) are not
    taken: the stop keeps its own probability, the moves left share what the vetoed ones had. A memory that
    vetoes a move a two-stage policy chose ranks the rest by these: ranked by the unconditioned scores, the
    vetoed move's share goes to the stop, which then wins near the threshold (done too far). Nothing changes
    where every move is vetoed."""
    moves = torch.ones_like(vetoed)
    moves[..., done_index] = False
    kept = moves & ~vetoed
    # Both shares summed over their own moves in log space: the moves left's share taken as the rest minus
    # the vetoed ones' cancels to 0 in float32 where the vetoed move held nearly all of it, and the stop won.
    rest = torch.logsumexp(scores.masked_fill(~moves, -torch.inf), -1, keepdim=True)
    left = torch.logsumexp(scores.masked_fill(~kept, -torch.inf), -1, keepdim=True)
    lift = torch.where(torch.isfinite(left), rest - left, torch.zeros_like(left))  # no move left: nothing changes
    return scores + lift * kept


# Below any logit a head gives, as the feasible-action mask's fill: a vetoed move is never the argmax, and
# its probability under a categorical is 0 without the infinities that break log-probabilities.
VETOED = -1e9


def veto_losing_moves(scores: Tensor, keep_logits: Tensor, threshold: float) -> Tensor:
    """`scores` (..., n_actions) with each move whose keep-the-target probability (`keep_logits`, one per
    move: the first actions are the moves) is below `threshold` set to `VETOED`, unless that holds for
    every move: then no move is better than another and the policy's own ranking stands."""
    lose = torch.sigmoid(keep_logits) < threshold
    lose &= ~lose.all(-1, keepdim=True)
    n = lose.shape[-1]
    return torch.cat([scores[..., :n].masked_fill(lose, VETOED), scores[..., n:]], dim=-1)
