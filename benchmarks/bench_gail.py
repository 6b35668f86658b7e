"""GAIL-AOD against BC and BC-G, with and without the CMG (issue 9), 3 training seeds.

    .venv/bin/python benchmarks/bench_gail.py [--demo runs/demo] [--out runs/bench_gail] [--seeds 0 1 2]

Needs the main job's output (`bash scripts/main.sh`: scans, the expert sample, its datasets; its
seed-0 trainings are reused). Per seed: BC (stock lerobot-train of aod_bc), BC-G (aod_bc on the CMG
feature), the BC encoder's feature dataset, GAIL-AOD's warm start (stock lerobot-train of gail_aod)
and adversarial phase (aod train gail). Then, side by side on the same task sequences:
1. Table III's rows BC, BC-G, GAIL-AOD (warm start only and after the adversarial phase), Ours
   (GAIL-AOD + CMG) on KE and UE at 50 tasks per scan (all seeds) and at every task (seed 0);
2. Fig. 7: validation SR against iterations of GAIL-AOD from its warm start, GAIL-AOD from scratch and
   the same A2C loop on the env's sparse reward from scratch (no expert data), the same budget;
3. the decision time of gail_aod with the small CNN and with SE-ResNet50 (timm, when installed).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

from common import aod, demo_scans, evaluate, mean_std, train_lerobot

from aod_lerobot.datasets import export_dataset
from aod_lerobot.demo import DemoConfig
from aod_lerobot.reproduce.rows import PAPER_INPUTS

METHODS = ("BC", "BC-G", "GAIL-AOD (warm start)", "GAIL-AOD", "Ours (GAIL-AOD + CMG)")


def train_seed(demo: Path, out: Path, seed: int, cfg: DemoConfig, cmg_ds: Path, scans_json: str) -> dict[str, Path]:
    """The checkpoints of one seed (seed 0: the main job's where it has them)."""
    ckpt = lambda run: run / "checkpoints" / "last" / "pretrained_model"  # noqa: E731
    if seed == 0 and (ckpt(demo / "gail") / "model.safetensors").is_file():
        bc, warm, gail = ckpt(demo / "bc"), ckpt(demo / "gail_warm"), ckpt(demo / "gail")
        feats = demo / "lerobot" / "aod_optimal_demo_features"
    else:
        d = out / f"seed{seed}"
        images = demo / "lerobot" / "aod_optimal_demo"
        bc = train_lerobot("aod_bc", images, "local/aod_optimal_demo", d / "bc", cfg.train_steps, 64, seed, ["--policy.use_cmg_feature=false"])["ckpt"]
        feats = d / "features"
        export_dataset(demo / "expert" / "optimal_train_sample.jsonl", "local/features", feats, resolution=cfg.resolution, overwrite=True, cmg_feature=True,
                       image_features=str(bc), images=False, feature_cache_dir=out / "cache", progress=False)  # fmt: skip
        extra = [f"--policy.pretrained_backbone_weights={bc}", f"--policy.lstm_hidden_size={cfg.gail_lstm}"]
        warm = train_lerobot("gail_aod", feats, "local/features", d / "gail_warm", cfg.gail_warm_steps, 64, seed, extra)["ckpt"]
        shutil.rmtree(d / "gail", ignore_errors=True)
        aod(["train", "gail", f"--policy.path={warm}", "--dataset.repo_id=local/features", f"--dataset.root={feats}", f"--env.scene_dirs={scans_json}",
             f"--steps={cfg.gail_steps}", f"--env_eval_freq={max(1, cfg.gail_steps // 4)}", f"--output_dir={d / 'gail'}", f"--seed={seed}",
             f"--feature_cache_dir={out / 'cache'}"])  # fmt: skip
        gail = ckpt(d / "gail")
    bcg = train_lerobot("aod_bc", cmg_ds, "local/cmg", out / f"seed{seed}" / "bcg", cfg.train_steps, 64, seed)["ckpt"]
    return {"BC": bc, "BC-G": bcg, "GAIL-AOD (warm start)": warm, "GAIL-AOD": gail, "Ours (GAIL-AOD + CMG)": gail, "features": feats}


def evaluate_all(models: dict, ke: list[Path], ue: list[Path], tasks: int | str) -> dict:
    out = {}
    for m in METHODS:
        memory = m in ("BC-G", "Ours (GAIL-AOD + CMG)")
        out[m] = {part: evaluate(str(models[m]), scans, tasks, cmg=memory) for part, scans in (("ke", ke), ("ue", ue))}
    return out


def table(rows: dict[str, list[dict]]) -> str:
    lines = ["| method | KE SR | KE SPL | KE APL | KE ADT (ms) | UE SR | UE SPL | UE APL | UE ADT (ms) | memory share KE/UE |", "|" + "---|" * 10]
    for m, runs in rows.items():
        cells = [m]
        for part in ("ke", "ue"):
            cells += [mean_std([r[part]["sr"] for r in runs]), mean_std([r[part]["spl"] for r in runs]), mean_std([r[part]["apl"] for r in runs], 2),
                      mean_std([1000 * r[part]["adt"] for r in runs], 2)]  # fmt: skip
        cells.append(f"{mean_std([r['ke']['memory_share'] for r in runs])} / {mean_std([r['ue']['memory_share'] for r in runs])}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def curves(demo: Path, out: Path, cfg: DemoConfig, scans_json: str, feats: Path, warm: Path, steps: int) -> dict:
    """Fig. 7: validation SR per iteration for three ways of training the same generator."""
    encoder = json.loads((feats / "meta" / "aod_lerobot.json").read_text())["image_features"]["weights"]
    scratch = [
        "--policy.type=gail_aod",
        "--policy.push_to_hub=false",
        f"--policy.lstm_hidden_size={cfg.gail_lstm}",
        f"--policy.pretrained_backbone_weights={encoder}",
        *PAPER_INPUTS,
    ]
    runs = {
        "warm": ("GAIL-AOD from its warm start", [f"--policy.path={warm}"]),
        "scratch": ("GAIL-AOD from scratch", scratch),
        "sparse": ("A2C on the sparse env reward, from scratch (no expert data)", [*scratch, "--gail.reward=env", "--gail.bc_weight=0"]),
    }
    result = {}
    for slug, (label, extra) in runs.items():
        run = out / "curves" / slug
        shutil.rmtree(run, ignore_errors=True)
        t0 = time.perf_counter()
        aod(["train", "gail", *extra, "--dataset.repo_id=local/features", f"--dataset.root={feats}", f"--env.scene_dirs={scans_json}", f"--steps={steps}",
             f"--env_eval_freq={max(1, steps // 10)}", "--eval_tasks_per_scene=15", f"--output_dir={run}", f"--feature_cache_dir={out / 'cache'}"])  # fmt: skip
        rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
        result[label] = {"val": [(r["step"], r["sr"], r["seconds"]) for r in rows if r["kind"] == "val"], "seconds": time.perf_counter() - t0}
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for label, r in result.items():
        ax.plot([s for s, _, _ in r["val"]], [v for _, v, _ in r["val"]], "-o", ms=3, label=label)
    ax.set_xlabel("iteration (128 frames each)")
    ax.set_ylabel("validation SR (train scans)")
    ax.set_ylim(0, 1)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "fig7_validation_sr.png", dpi=110)
    plt.close(fig)
    return result


def action_selection(ckpt: Path, ke: list[Path], ue: list[Path], tasks: int) -> dict:
    """GAIL-AOD evaluated with argmax and with sampled actions (the config field, set on the loaded policy)."""
    import torch

    from aod_lerobot.cmg import CMGAgent
    from aod_lerobot.eval import make_agent, run_long_term

    out = {}
    for mode in ("argmax", "sample"):
        torch.manual_seed(0)
        out[mode] = {}
        for part, scans in (("ke", ke), ("ue", ue)):
            agent = make_agent(str(ckpt))
            agent.policy.config.action_selection = mode
            runner = CMGAgent(agent, use_memory=False) if agent.uses_cmg_feature else agent
            out[mode][part], _ = run_long_term(runner, scans, tasks_per_scene=tasks, seed=0, resolution=agent.resolution, progress=False)
    return out


def decision_time(cfg: DemoConfig) -> dict:
    """Median seconds per select_action of gail_aod (LSTM 1024, the paper's) on the CPU."""
    import importlib.util

    import torch
    from lerobot.configs.types import FeatureType, PolicyFeature

    from aod_lerobot.avdb.state import STATE_DIM
    from aod_lerobot.policies.gail_aod.configuration_gail_aod import GAILAODConfig
    from aod_lerobot.policies.gail_aod.modeling_gail_aod import GAILAODPolicy

    w, h = cfg.resolution
    out = {}
    encoders = {"small CNN": ("cnn", (w, h))}
    if importlib.util.find_spec("timm") is not None:
        encoders["SE-ResNet50 (timm)"] = ("timm:seresnet50", (w, h))
    for label, (enc, (ww, hh)) in encoders.items():
        c = GAILAODConfig(device="cpu", encoder=enc)
        c.input_features = {"observation.image": PolicyFeature(FeatureType.VISUAL, (3, hh, ww)),
                            "observation.state": PolicyFeature(FeatureType.STATE, (STATE_DIM,)),
                            "observation.cmg": PolicyFeature(FeatureType.STATE, (150,))}  # fmt: skip
        c.output_features = {"action": PolicyFeature(FeatureType.ACTION, (1,))}
        p = GAILAODPolicy(c).eval()
        batch = {"observation.image": torch.rand(1, 3, hh, ww), "observation.state": torch.rand(1, STATE_DIM), "observation.cmg": torch.rand(1, 150)}
        times = []
        for i in range(60):
            t0 = time.perf_counter()
            p.select_action(batch)
            if i >= 10:
                times.append(time.perf_counter() - t0)
        out[label] = sorted(times)[len(times) // 2]
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"))
    ap.add_argument("--out", type=Path, default=Path("runs/bench_gail"))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--tasks-per-scene", type=int, default=50)
    ap.add_argument("--curve-steps", type=int, default=60)
    args = ap.parse_args()
    demo, out = args.demo, args.out
    out.mkdir(parents=True, exist_ok=True)
    cfg = DemoConfig()
    ke, ue, scans_json = demo_scans(demo)
    cmg_ds = out / "cmg_dataset"
    if not (cmg_ds / "meta" / "info.json").is_file():
        export_dataset(demo / "expert" / "optimal_train_sample.jsonl", "local/cmg", cmg_ds, resolution=cfg.resolution, cmg_feature=True, overwrite=True,
                       progress=False)  # fmt: skip
    results: dict = {"seeds": {}, "all_tasks": None}
    models0 = None
    for seed in args.seeds:
        models = train_seed(demo, out, seed, cfg, cmg_ds, scans_json)
        models0 = models0 or models
        results["seeds"][seed] = evaluate_all(models, ke, ue, args.tasks_per_scene)
        (out / "results.json").write_text(json.dumps(results, indent=2, default=str))
    print(f"## Table III rows, {args.tasks_per_scene} tasks per test scan, seeds {args.seeds} (mean ± std)\n")
    print(table({m: [results["seeds"][s][m] for s in args.seeds] for m in METHODS}))
    results["checkpoints"] = {m: str(models0[m]) for m in METHODS}
    results["action_selection"] = action_selection(models0["GAIL-AOD"], ke, ue, args.tasks_per_scene)
    print("\n## GAIL-AOD's action selection at evaluation (seed 0)\n\n| select_action | KE SR | UE SR |\n|---|---|---|")
    for mode, r in results["action_selection"].items():
        print(f"| {mode} | {r['ke']['sr']:.3f} | {r['ue']['sr']:.3f} |")
    results["all_tasks"] = evaluate_all(models0, ke, ue, "all")
    print("\n## The same at every task of each test scan (seed 0)\n")
    print(table({m: [results["all_tasks"][m]] for m in METHODS}))
    results["curves"] = curves(demo, out, cfg, scans_json, models0["features"], models0["GAIL-AOD (warm start)"], args.curve_steps)
    print(
        "\n## Fig. 7: validation SR (train scans) by iteration\n\n"
        "| run | SR per validation (iteration: SR) | first iteration with SR >= 0.8 | wall time (s) |\n|---|---|---|---|"
    )
    for label, r in results["curves"].items():
        reach = next((f"{s} ({t:.0f} s)" for s, v, t in r["val"] if v >= 0.8), "not reached")
        print(f"| {label} | {', '.join(f'{s}: {v:.2f}' for s, v, _ in r['val'])} | {reach} | {r['seconds']:.0f} |")
    results["decision_time"] = decision_time(cfg)
    print("\n## gail_aod decision time (LSTM 1024, one frame, CPU)\n\n" + "\n".join(f"- {k}: {v * 1000:.2f} ms" for k, v in results["decision_time"].items()))
    (out / "results.json").write_text(json.dumps(results, indent=2, default=str))
    print(f"\nresults: {out / 'results.json'}; plot: {out / 'fig7_validation_sr.png'}")


if __name__ == "__main__":
    main()
