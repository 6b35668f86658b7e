"""DAgger with the exact expert, `aod train dagger` (Ross et al. 2011):

    collector batch (the beta-mixture of the policy and the expert on the batched env; every visited
    state labelled with the optimal action for its target, the batched env's `expert_action`)
    -> the aggregate (the policy's own episodes, a `FrameStore`) -> cross-entropy steps on windows of
    the aggregate and of the expert dataset -> next iteration.

What makes it possible is the all-states expert (`expert/strategies.py`, `optimal_tables`): one reverse
Dijkstra per target labels every image, including the states the policy reaches after its own
mistakes, which no expert trajectory visits. States from which no goal is reachable have no label
(they are counted and never trained on); states from which the goal is reachable only by losing the
target are labelled by the same lexicographic cost (fewest states without the target, then fewest
steps), and counted. A step is one iteration.

The policy (`aod_bc`, with its history option, or `gail_aod` with its LSTM) reads its frozen encoder's
per-image features; the windows it trains on are the ones its delta indices ask for, as stock
`lerobot-train` cuts them from the exported aggregate (`--dagger.export_root`).
"""

from __future__ import annotations

import logging
import math
import time
from pathlib import Path

import numpy as np
import torch
from lerobot.datasets.lerobot_dataset import LeRobotDataset
from lerobot.policies.factory import make_policy, make_pre_post_processors
from lerobot.utils.random_utils import set_seed
from tensordict import TensorDict
from tqdm.auto import tqdm

from aod_lerobot.avdb.instances import AVDB_INSTANCES
from aod_lerobot.datasets.windows import FrameStore, delta_indices
from aod_lerobot.envs.batched import FAILURES
from aod_lerobot.errors import AODInputError
from aod_lerobot.rl.checkpoint import load_checkpoint
from aod_lerobot.rl.common import (
    IterationLog,
    collector_for,
    env_factory,
    episode_metrics,
    iteration_seed,
    policy_image_features,
    resolve_sizes,
    setup_run,
)
from aod_lerobot.rl.configs import DAggerTrainConfig
from aod_lerobot.rl.expert import BC_TERM, ExpertData, step_generator
from aod_lerobot.rl.logging import plot_learning_curves
from aod_lerobot.rl.modules import dagger_actor

OBS_STATE = "observation.state"
OBS_VIEW_FEATURES = "observation.view_features"
OBS_CMG = "observation.cmg"
POLICY_ACTION = "observation.policy_action"
AGGREGATE_FILE = "dagger_aggregate.pt"
POLICY_TYPES = ("aod_bc", "gail_aod")
TASK_NAMES = [name for name, _ in sorted(AVDB_INSTANCES.items(), key=lambda kv: kv[1])]
TASK_OF_ID = {iid: k for k, (_, iid) in enumerate(sorted(AVDB_INSTANCES.items(), key=lambda kv: kv[1]))}


class Aggregate:
    """The policy's own episodes with the expert's labels (`action`) and its own actions
    (`observation.policy_action`), and the counts of how they were labelled."""

    def __init__(self, keys: list[str]) -> None:
        self.keys = keys  # the observation keys the policy reads
        self.store: FrameStore | None = None
        self.counts = {"labelled": 0, "unlabelled": 0, "reachable_only_out_of_view": 0}

    def __len__(self) -> int:
        return 0 if self.store is None else len(self.store)

    def add(self, data: TensorDict) -> dict:
        """Append a collected batch [envs, time], cut into episodes where a task starts."""
        flat = data.reshape(-1)
        init = flat["is_init"].reshape(-1).clone()
        init[0] = True
        starts = init.nonzero().squeeze(-1)
        lengths = torch.diff(torch.cat([starts, torch.tensor([len(flat)])]))
        label = flat["expert_action"].reshape(-1)
        cols = {k: flat[k] for k in self.keys}
        cols.update({"action": label[:, None], POLICY_ACTION: flat["policy_action"].reshape(-1, 1), "image_index": flat["image_index"].reshape(-1)})
        tasks = [TASK_OF_ID[int(t)] for t in flat["observation.target_id"].reshape(-1)[starts]]
        if self.store is None:
            self.store = FrameStore(cols, lengths.tolist(), tasks, TASK_NAMES)
        else:
            self.store.append(cols, lengths.tolist(), tasks)
        known = label >= 0
        new = {"labelled": int(known.sum()), "unlabelled": int((~known).sum()), "reachable_only_out_of_view": int(flat["expert_loses_view"].sum())}
        for k, v in new.items():
            self.counts[k] += v
        return new

    def labelled_rows(self) -> torch.Tensor:
        return (self.store.columns["action"].reshape(-1) >= 0).nonzero().squeeze(-1)

    def state_dict(self) -> dict:
        s = self.store
        return {"keys": self.keys, "counts": self.counts, "columns": {k: s.columns[k] for k in [*s.keys, "episode_index", "task_index"]},
                "lengths": torch.bincount(s.columns["episode_index"]).tolist()}  # fmt: skip

    @classmethod
    def from_state_dict(cls, state: dict) -> Aggregate:
        agg = cls(state["keys"])
        agg.counts = dict(state["counts"])
        cols = dict(state["columns"])
        ep = cols.pop("episode_index")
        task = cols.pop("task_index")
        starts = torch.cat([torch.tensor([0]), torch.cumsum(torch.tensor(state["lengths"]), 0)[:-1]])
        agg.store = FrameStore(cols, state["lengths"], task[starts].tolist() if len(ep) else [], TASK_NAMES)
        return agg


def _make_policy(cfg: DAggerTrainConfig, dataset: LeRobotDataset | None) -> tuple[object, object, object]:
    if cfg.policy.type not in POLICY_TYPES:
        raise AODInputError(f"aod train dagger trains an aod_bc or gail_aod policy, got {cfg.policy.type!r} (pass --policy.path or --policy.type)")
    if dataset is not None:
        policy = make_policy(cfg.policy, ds_meta=dataset.meta)
    else:
        policy = make_policy(cfg.policy, env_cfg=cfg.env)
    stats = dataset.meta.stats if dataset is not None else None
    pre, post = make_pre_post_processors(cfg.policy, pretrained_path=cfg.policy.pretrained_path, dataset_stats=stats)
    return policy, pre, post


def train_dagger(cfg: DAggerTrainConfig) -> Path:
    """Run `cfg.steps` DAgger iterations (from the checkpoint when resuming); returns the last checkpoint."""
    cfg.validate()
    set_seed(cfg.seed)
    dataset = LeRobotDataset(cfg.dataset.repo_id, root=cfg.dataset.root, revision=cfg.dataset.revision) if cfg.dataset is not None else None
    policy, preprocessor, postprocessor = _make_policy(cfg, dataset)
    run = setup_run(cfg, policy)
    policy.train()
    for p in policy.encoder.parameters():  # DAgger trains on the frozen encoder's per-image features
        p.requires_grad_(False)
    if resolve_sizes(cfg, True) != "batched":
        raise AODInputError("aod train dagger labels states with the batched env's oracle: --env.backend=batched")
    features = policy_image_features(policy, run.scans, run.resolution, cfg.feature_cache_dir)
    keys = [OBS_VIEW_FEATURES, OBS_STATE] + ([OBS_CMG] if policy.config.uses_cmg else [])
    expert = ExpertData(dataset, policy, preprocessor) if dataset is not None and cfg.dagger.use_expert_data else None
    env = env_factory(cfg, policy, features, pixels=False, oracle=True)()
    actor, mixture, primers = dagger_actor(policy, preprocessor, from_features=True)
    for primer in primers:
        env.append_transform(primer)
    params = policy.get_optim_params()
    optimizers = {"policy": torch.optim.Adam(params, lr=cfg.dagger.lr or policy.config.optimizer_lr)}
    start, aggregate = 0, Aggregate(keys)
    if cfg.resume:
        start = load_checkpoint(cfg.checkpoint_path, optimizers)
        path = Path(cfg.checkpoint_path) / "training_state" / AGGREGATE_FILE
        if path.is_file():
            aggregate = Aggregate.from_state_dict(torch.load(path, weights_only=True))
    deltas = delta_indices(policy.config, [*keys, "action", POLICY_ACTION])
    collector = collector_for(cfg, env, actor)
    book = IterationLog(cfg, policy, (preprocessor, postprocessor), run.scans, optimizers, start, features,
                        extra_state={AGGREGATE_FILE: lambda path: torch.save(aggregate.state_dict(), path)})  # fmt: skip
    it = iter(collector)
    bar = tqdm(range(start + 1, cfg.steps + 1), desc=f"dagger {cfg.job_name}", unit="it", initial=start, total=cfg.steps)
    t0 = time.perf_counter() - book.log.seconds_before  # a resumed run's clock goes on
    try:
        for step in bar:
            iteration_seed(cfg.seed, step, collector)
            mixture.beta = cfg.dagger.beta(step)
            t_collect = time.perf_counter()
            data = next(it)
            t_update = time.perf_counter()
            labels = aggregate.add(data)
            losses = fit(policy, aggregate, expert, deltas, preprocessor, optimizers["policy"], params, cfg, step)
            collector.update_policy_weights_()
            now = time.perf_counter()
            metrics = {
                "kind": "train", "step": step, "frames": step * cfg.collector.frames_per_batch, "seconds": now - t0, "collect_s": t_update - t_collect,
                "update_s": now - t_update, "beta": mixture.beta, "aggregate_frames": len(aggregate), "oracle_labels": aggregate.counts["labelled"],
                **{f"batch_{k}": v for k, v in labels.items()}, **losses, **rollout_gauges(data), **episode_metrics(data),
            }  # fmt: skip
            bar.set_postfix(agree=f"{metrics['agreement']:.2f}", succ=f"{metrics['rollout_success']:.2f}", beta=f"{mixture.beta:.2f}")
            book.end_iteration(step, metrics)
    finally:
        collector.shutdown()
        plot_learning_curves(cfg.output_dir, title=f"DAgger ({cfg.job_name})")
    if cfg.dagger.export_root is not None:
        export_aggregate(cfg, policy, env, aggregate, run.resolution, book.last / "pretrained_model")
    logging.info("last checkpoint %s", book.last)
    return book.last


def fit(policy: object, aggregate: Aggregate, expert: ExpertData | None, deltas: dict | None, preprocessor: object, opt: torch.optim.Optimizer,
        params: list, cfg: DAggerTrainConfig, step: int) -> dict:  # fmt: skip
    """`updates_per_iteration` cross-entropy steps; each batch splits between the aggregate and the
    expert data by their sizes."""
    d = cfg.dagger
    rows = aggregate.labelled_rows()
    n_expert = len(expert) if expert is not None else 0
    out = {"loss": math.nan, "accuracy": math.nan}
    if not len(rows) and not n_expert:
        return out
    g = step_generator(cfg.seed, step, BC_TERM)
    total, acc = [], []
    for _ in range(d.updates_per_iteration):
        k_exp = round(d.batch_size * n_expert / (n_expert + len(rows)))
        parts = []
        if d.batch_size - k_exp > 0 and len(rows):
            pick = rows[torch.randint(len(rows), (d.batch_size - k_exp,), generator=g)]
            parts.append(preprocessor(aggregate.store.batch(pick, deltas)))
        if k_exp:
            parts.append(expert.windows(torch.randint(n_expert, (k_exp,), generator=g)))
        loss = 0.0
        for batch in parts:
            part_loss, info = policy.forward(batch)
            n = len(batch[OBS_STATE])
            loss = loss + part_loss * n / d.batch_size
            acc.append(info["accuracy"])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(params, d.max_grad_norm)
        opt.step()
        total.append(float(loss.detach()))
    return {"loss": float(np.mean(total)), "accuracy": float(np.mean(acc))} if total else out


def rollout_gauges(data: TensorDict) -> dict:
    """The policy's agreement with the expert on the states it visited (its own greedy action), and why
    the episodes that ended failed."""
    opt = data["expert_action"].reshape(-1)
    own = data["policy_action"].reshape(-1)
    known = opt >= 0
    done = data["next", "done"].reshape(-1)
    fails = data["next", "failure"].reshape(-1)[done]
    out = {"agreement": (own[known] == opt[known]).float().mean().item() if known.any() else math.nan}
    out.update({f"fail_{FAILURES[k]}": int((fails == k).sum()) for k in range(1, len(FAILURES))})
    return out


def export_aggregate(cfg: DAggerTrainConfig, policy: object, env: object, aggregate: Aggregate, resolution: tuple[int, int], checkpoint: Path) -> Path:
    """The aggregate as a LeRobot dataset: one episode per rollout episode (episodes with a state no goal
    is reachable from are left out: they have no label), the expert's labels as `action`, the policy's
    own as `observation.policy_action`, its frozen encoder's features as `observation.view_features`,
    recorded as coming from `checkpoint`'s encoder (pass it as --policy.pretrained_backbone_weights)."""
    from aod_lerobot import __version__
    from aod_lerobot.avdb.scene import ACTIONS
    from aod_lerobot.avdb.state import STATE_NAMES
    from aod_lerobot.datasets.export import features as dataset_features
    from aod_lerobot.datasets.export import write_dataset
    from aod_lerobot.datasets.fast_writer import EpisodeColumns
    from aod_lerobot.policies.encoders import fingerprint
    from aod_lerobot.policies.image_features import frozen_encoder

    s = aggregate.store
    if s is None:
        raise AODInputError("dagger: no rollouts to export (--steps=0?)")
    ep = s.columns["episode_index"]
    bad = torch.unique(ep[s.columns["action"].reshape(-1) < 0])
    keep = ~torch.isin(ep, bad)
    rows = keep.nonzero().squeeze(-1)
    lengths = torch.bincount(ep[rows] - 0, minlength=int(ep.max()) + 1)
    lengths = lengths[lengths > 0]
    firsts = rows[torch.cat([torch.tensor([0]), torch.cumsum(lengths, 0)[:-1]])]
    names = [env.base_env.image_name(int(i)) for i in s.columns["image_index"][rows]]
    values = {k: s.columns[k][rows].numpy() for k in aggregate.keys}
    values.update({"action": s.columns["action"][rows].numpy(), POLICY_ACTION: s.columns[POLICY_ACTION][rows].numpy(),
                   "scene": [n[0] for n in names], "image_name": [n[1] for n in names]})  # fmt: skip
    cols = EpisodeColumns(lengths.numpy(), [TASK_NAMES[int(s.columns["task_index"][r])] for r in firsts], values, {})
    uses_cmg = OBS_CMG in aggregate.keys
    feats = dataset_features(resolution, uses_cmg, policy.encoder.dim, images=False)
    feats[POLICY_ACTION] = {"dtype": "int64", "shape": (1,), "names": ["action_index"]}
    # The fingerprint a policy built on this dataset computes: its encoder loaded, frozen, from the checkpoint.
    encoder = frozen_encoder(policy.config.encoder, str(checkpoint), policy.config.image_feature_dim)
    meta = {
        "aod_lerobot_version": __version__, "actions": list(ACTIONS), "state_names": STATE_NAMES, "strategy": "dagger (the policy's own rollouts, "
        "labelled by the optimal expert)", "scans": sorted({n[0] for n in names}), "resolution": list(resolution), "episodes": len(lengths),
        "frames": len(rows), "cmg_feature": uses_cmg, "gfe": policy.config.gfe_config().to_json() if uses_cmg else None,
        "image_features": {"fingerprint": fingerprint(encoder, resolution), "encoder": policy.config.encoder, "weights": str(checkpoint),
                           "dim": encoder.dim},
        "images": False, "writer": "fast", "labels": aggregate.counts, "left_out_episodes": int(len(bad)),
    }  # fmt: skip
    root = write_dataset(Path(cfg.dagger.export_root), cfg.dagger.export_repo_id, feats, cols, meta)
    logging.info("DAgger aggregate written as a LeRobot dataset: %d episodes, %d frames at %s", len(lengths), len(rows), root)
    return root
