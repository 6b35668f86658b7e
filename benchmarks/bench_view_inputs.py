"""What a view input adds or costs in a home never trained on, per decision (issue 26): on every state of the
main job's scans where a task can be (each target in view, a goal reachable), the exact expert's optimal
actions are the label; a small MLP is trained on the train scans' states with the optimal-set loss, reading
the geometry (the target's box, the feasible moves, the target's distance) alone or with a coarse view of
the frame (its depth image, its RGB image, or both, area-averaged to 16x9 cells), 3 seeds; trained `aod_bc`
checkpoints given with `--policies` are measured on the same states. Each decision is sorted by what it does:
optimal, a detour (a move that keeps the target, not optimal), the target lost (the move's next state lacks
it), a collision (a move the scan does not have), `done` away from a goal, or a move at a goal.

    .venv/bin/python benchmarks/bench_view_inputs.py [--demo runs/main1] [--out docs/generalisation/view_inputs.json]
        [--policies NAME=CHECKPOINT ...] [--seeds 0 1 2] [--steps 4000]

The states are those of the information bound (`benchmarks/bench_information_bound.py`): a controlled
comparison of inputs on identical states and labels, not a task-level SR (a detour costs a step, a lost
target or a wrong `done` costs the task).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np
import torch
from common import demo_scans, keep_json, mean_std
from tqdm.auto import tqdm

from aod_lerobot.avdb.scene import ACTIONS, load_scene
from aod_lerobot.avdb.state import state_inputs, state_vector
from aod_lerobot.avdb.tasks import SceneTasks
from aod_lerobot.expert.information import optimal_actions
from aod_lerobot.expert.strategies import ExpertPlanner

CELLS = (16, 9)  # (W, H) of the coarse views: the input an MLP can read, too coarse to show texture
INPUTS = ("geometry", "geometry + depth map", "geometry + RGB", "geometry + depth map + RGB")
KINDS = ("optimal", "detour", "target_lost", "collision", "done_away", "move_at_goal")
DONE = ACTIONS.index("done")


def depth_map(scene: object, name: str) -> np.ndarray:
    """(2 * cells,) the mean valid depth per cell in units of 5 m, and each cell's share of valid readings."""
    d = scene.depth(name).astype(np.float32) / 1000.0
    valid = (d > 0).astype(np.float32)
    total = cv2.resize(d, CELLS, interpolation=cv2.INTER_AREA)
    share = cv2.resize(valid, CELLS, interpolation=cv2.INTER_AREA)
    return np.concatenate([np.where(share > 0, total / np.maximum(share, 1e-6), 0.0).ravel() / 5.0, share.ravel()])


class ScanStates:
    """Every state of a scan where a task can be, per target: the geometry, the coarse views, the optimal
    actions, and what each action leads to (for sorting a decision)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        tasks = self.tasks = SceneTasks(load_scene(path), 1.0)
        scene = self.scene = tasks.scene
        planner = ExpertPlanner(tasks)
        index = state_inputs(False, True)
        depth = np.stack([depth_map(scene, n) for n in scene.image_names])
        rgb = np.stack([scene.rgb_resized(n, CELLS).astype(np.float32).ravel() / 255.0 for n in scene.image_names])
        geo, opt, image, target, in_view_next, goal = [], [], [], [], [], []
        P = scene.pointers
        for t, info in tasks.targets.items():
            best = optimal_actions(planner, t)
            goals = tasks.goals(t)
            for i in np.nonzero(info.in_view & best.any(1))[0]:
                geo.append(state_vector(tasks, int(i), t)[index])
                opt.append(best[i])
                image.append(i)
                target.append(t)
                in_view_next.append([bool(P[i, k] >= 0 and info.in_view[P[i, k]]) for k in range(P.shape[1])])
                goal.append(bool(goals[i]))
        self.image = np.array(image)
        self.target = np.array(target)
        self.geometry = np.array(geo, np.float32)
        self.optimal = np.array(opt)
        self.feasible = P[self.image] >= 0
        self.keeps_target = np.array(in_view_next)
        self.goal = np.array(goal)
        self.views = {"depth map": depth[self.image], "RGB": rgb[self.image]}

    def inputs(self, kind: str) -> np.ndarray:
        parts = [self.geometry] + [self.views[v] for v in ("depth map", "RGB") if v in kind]
        return np.concatenate(parts, axis=1)

    def sort(self, actions: np.ndarray) -> dict[str, float]:
        """The share of this scan's states where the chosen action is of each kind."""
        n = len(actions)
        rows = np.arange(n)
        move = actions < self.feasible.shape[1]
        safe = np.minimum(actions, self.feasible.shape[1] - 1)
        kind = np.full(n, "detour", dtype=object)
        kind[move & ~self.feasible[rows, safe]] = "collision"
        kind[move & self.feasible[rows, safe] & ~self.keeps_target[rows, safe]] = "target_lost"
        kind[~move & ~self.goal] = "done_away"
        kind[move & self.goal] = "move_at_goal"
        kind[self.optimal[rows, actions]] = "optimal"
        return {k: float(np.mean(kind == k)) for k in KINDS}


def train_mlp(train: list[ScanStates], kind: str, steps: int, seed: int) -> tuple[torch.nn.Module, np.ndarray, np.ndarray]:
    torch.manual_seed(seed)
    x = np.concatenate([s.inputs(kind) for s in train])
    y = torch.from_numpy(np.concatenate([s.optimal for s in train]))
    mu, sd = x.mean(0), x.std(0) + 1e-3
    xt = torch.from_numpy((x - mu) / sd)
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[1], 256), torch.nn.ReLU(), torch.nn.Linear(256, 256), torch.nn.ReLU(), torch.nn.Linear(256, len(ACTIONS)))
    opt = torch.optim.AdamW(net.parameters(), 1e-3, weight_decay=1e-4)
    gen = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        b = torch.randint(0, len(x), (64,), generator=gen)
        log_p = net(xt[b]).log_softmax(-1)
        loss = -torch.logsumexp(log_p.masked_fill(~y[b], float("-inf")), -1).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    return net.eval(), mu, sd


def policy_actions(agent: object, s: ScanStates, resolution: tuple[int, int]) -> np.ndarray:
    """A saved lerobot policy's greedy action at each of the scan's states (its image at its resolution)."""
    pixels = np.stack([s.scene.rgb_resized(n, resolution) for n in s.scene.image_names])
    tasks = s.tasks
    out = []
    for a in range(0, len(s.image), 512):
        img, tgt = s.image[a : a + 512], s.target[a : a + 512]
        states = np.stack([state_vector(tasks, int(i), int(t)) for i, t in zip(img, tgt, strict=True)])
        texts = [tasks.targets[int(t)].name for t in tgt]  # the task string: the target's instance name, as the env gives it
        with torch.inference_mode():
            out.append(agent.policy.action_scores(agent.stacked(pixels[img], states, texts)).argmax(-1).numpy())
    return np.concatenate(out)


def summarise(per_scan: dict[str, dict[str, float]], parts: dict[str, list[str]]) -> dict:
    return {part: {k: float(np.mean([per_scan[n][k] for n in names])) for k in KINDS} for part, names in parts.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/main1"))
    ap.add_argument("--out", type=Path, default=Path("docs/generalisation/view_inputs.json"))
    ap.add_argument("--policies", nargs="*", default=[], metavar="NAME=CHECKPOINT", help="aod_bc checkpoints measured on the same states")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--steps", type=int, default=4000)
    args = ap.parse_args()
    torch.set_num_threads(1)
    ke, ue, train_json = demo_scans(args.demo)
    paths = {"train": [Path(p) for p in json.loads(train_json)], "ke": ke, "ue": ue}
    parts = {part: [p.name for p in ps] for part, ps in paths.items()}
    t0 = time.perf_counter()
    states = {p.name: ScanStates(p) for ps in tqdm(list(paths.values()), desc="scans") for p in ps}
    results: dict = json.loads(args.out.read_text()) if args.out.is_file() else {}
    results["states"] = {n: len(s.image) for n, s in states.items()}
    results["cells"] = list(CELLS)
    rows = results.setdefault("rows", {})
    train = [states[n] for n in parts["train"]]
    for kind in INPUTS:
        for seed in args.seeds:
            if str(seed) in rows.get(kind, {}):
                continue
            t = time.perf_counter()
            net, mu, sd = train_mlp(train, kind, args.steps, seed)
            with torch.inference_mode():
                per_scan = {n: s.sort(net(torch.from_numpy((s.inputs(kind) - mu) / sd)).argmax(-1).numpy()) for n, s in states.items()}
            rows.setdefault(kind, {})[str(seed)] = {**summarise(per_scan, parts), "train_seconds": time.perf_counter() - t, "steps": args.steps}
            keep_json(args.out, results, indent=1)
    if args.policies:
        from aod_lerobot.eval.agents import make_eval_agent

        for spec in args.policies:
            name, _, ckpt = spec.partition("=")
            agent, res = make_eval_agent(ckpt, 0)
            per_scan = {n: s.sort(policy_actions(agent, s, res)) for n, s in tqdm(states.items(), desc=name)}
            rows.setdefault(name, {})[ckpt] = summarise(per_scan, parts)
            keep_json(args.out, results, indent=1)
    results["seconds"] = time.perf_counter() - t0
    keep_json(args.out, results, indent=1)
    print(table(results))


def table(results: dict) -> str:
    lines = [
        "| inputs | runs | optimal: train | KE | UE | UE detour | UE target lost | UE collision | UE done away | UE move at goal |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for name, runs in results["rows"].items():
        vals = list(runs.values())

        def m(part: str, k: str, vals: list = vals) -> str:
            return mean_std([v[part][k] for v in vals])

        lines.append(
            f"| {name} | {len(vals)} | {m('train', 'optimal')} | {m('ke', 'optimal')} | {m('ue', 'optimal')} | {m('ue', 'detour')} | "
            f"{m('ue', 'target_lost')} | {m('ue', 'collision')} | {m('ue', 'done_away')} | {m('ue', 'move_at_goal')} |"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
