"""Training throughput on 2 CPU cores (issue 13): a resolution study and the per-image feature path.

    .venv/bin/python benchmarks/bench_throughput.py [--demo runs/demo] [--out runs/bench_throughput] [--steps 2000]

Needs the main job's scans and expert sample (`bash scripts/main.sh`). Side by side in one run:
1. export throughput of the fast writer and lerobot's own writer on the same 500 trajectories;
2. per resolution (160x90, 112x63, 80x45): the dataset, stock lerobot-train of `aod_bc` (samples/s,
   wall time), and its SR / ADT on the KE and UE test scans;
3. the frozen-feature path at each resolution: the dataset with that BC encoder's per-image features
   in place of the images, `aod_bc` trained on them for the same steps and for the image run's wall
   time; `gail_aod`'s warm start on images vs features (samples/s); `aod train gail` with the encoder
   running on every frame vs reading cached features (frames/s).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

from common import aod, evaluate, fmt, train_lerobot

from aod_lerobot.avdb.synth.generate import load_split
from aod_lerobot.datasets import export_dataset
from aod_lerobot.expert import read_trajectories, write_trajectories
from aod_lerobot.expert.trajectory import trajectory_meta_path

RESOLUTIONS = ((160, 90), (112, 63), (80, 45))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--demo", type=Path, default=Path("runs/demo"))
    ap.add_argument("--out", type=Path, default=Path("runs/bench_throughput"))
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--tasks-per-scene", type=int, default=50)
    args = ap.parse_args()
    out, demo = args.out, args.demo
    out.mkdir(parents=True, exist_ok=True)
    split = load_split("synthetic")
    ke = [demo / "scenes" / s for s in split["ke_test"]]
    ue = [demo / "scenes" / s for s in split["ue_test"]]
    sample = demo / "expert" / "optimal_train_sample.jsonl"
    results: dict = {}

    # 1. Export throughput, side by side.
    small = out / "sample500.jsonl"
    write_trajectories(small, list(read_trajectories(sample))[:500])
    shutil.copy(trajectory_meta_path(sample), trajectory_meta_path(small))
    print("## Export (500 trajectories, 160x90)\n\n| writer | frames | seconds | frames/s |\n|---|---|---|---|")
    for writer in ("lerobot", "fast"):
        r = export_dataset(small, f"local/w_{writer}", out / f"export_{writer}", resolution=(160, 90), overwrite=True, writer=writer, progress=False)
        results[f"export_{writer}"] = r
        print(f"| {writer} | {r['frames']} | {r['seconds']:.1f} | {r['frames'] / r['seconds']:.0f} |")
    fps = {w: results[f"export_{w}"]["frames"] / results[f"export_{w}"]["seconds"] for w in ("fast", "lerobot")}
    ratio = fps["fast"] / fps["lerobot"]
    print(f"\nfast / lerobot: {ratio:.1f}x")

    # 2 + 3. Resolutions, images and features.
    print(f"\n## aod_bc by resolution ({args.steps} steps, batch 64; {args.tasks_per_scene} tasks per test scan)\n")
    print("| resolution | input | export frames/s | train samples/s | train s | KE SR | UE SR | ADT (ms) |\n|---|---|---|---|---|---|---|---|")
    for w, h in RESOLUTIONS:
        tag = f"{w}x{h}"
        ds = out / f"ds_{tag}"
        r = export_dataset(sample, f"local/ds_{tag}", ds, resolution=(w, h), overwrite=True, progress=False)
        bc = train_lerobot("aod_bc", ds, f"local/ds_{tag}", out / f"bc_{tag}", args.steps, 64, 0)
        k, u = (evaluate(str(bc["ckpt"]), s, args.tasks_per_scene) for s in (ke, ue))
        results[f"bc_{tag}"] = {"export": r, "train": {**bc, "ckpt": str(bc["ckpt"])}, "ke": k, "ue": u}
        print(f"| {tag} | images | {r['frames'] / r['seconds']:.0f} | {bc['samples_per_s']} | {bc['seconds']:.0f} | {fmt(k['sr'])} | {fmt(u['sr'])} | "
              f"{1000 * (k['adt'] + u['adt']) / 2:.2f} |")  # fmt: skip
        fds = out / f"fds_{tag}"
        fr = export_dataset(sample, f"local/fds_{tag}", fds, resolution=(w, h), overwrite=True, image_features=str(bc["ckpt"]), images=False,
                            feature_cache_dir=out / "cache", progress=False)  # fmt: skip
        extra = [f"--policy.pretrained_backbone_weights={bc['ckpt']}"]
        fb = train_lerobot("aod_bc", fds, f"local/fds_{tag}", out / f"fbc_{tag}", args.steps, 64, 0, extra)
        k2, u2 = (evaluate(str(fb["ckpt"]), s, args.tasks_per_scene) for s in (ke, ue))
        # The same wall-clock budget as the image run: as many steps as fit in its time.
        budget_steps = max(1, min(20 * args.steps, int(args.steps * bc["seconds"] / max(fb["seconds"], 1e-6))))
        fb2 = train_lerobot("aod_bc", fds, f"local/fds_{tag}", out / f"fbc_budget_{tag}", budget_steps, 64, 0, extra)
        k3, u3 = (evaluate(str(fb2["ckpt"]), s, args.tasks_per_scene) for s in (ke, ue))
        results[f"fbc_{tag}"] = {"export": fr, "train": {**fb, "ckpt": str(fb["ckpt"])}, "ke": k2, "ue": u2}
        results[f"fbc_budget_{tag}"] = {"steps": budget_steps, "train": {**fb2, "ckpt": str(fb2["ckpt"])}, "ke": k3, "ue": u3}
        print(f"| {tag} | frozen BC features | {fr['frames'] / fr['seconds']:.0f} | {fb['samples_per_s']} | {fb['seconds']:.0f} | {fmt(k2['sr'])} | "
              f"{fmt(u2['sr'])} | {1000 * (k2['adt'] + u2['adt']) / 2:.2f} |")  # fmt: skip
        print(f"| {tag} | features, image run's wall time ({budget_steps} steps) | | {fb2['samples_per_s']} | {fb2['seconds']:.0f} | {fmt(k3['sr'])} | "
              f"{fmt(u3['sr'])} | |")  # fmt: skip

    # gail_aod and aod train gail at the smallest resolution, images vs features.
    tag = "80x45"
    bc_ckpt = results[f"bc_{tag}"]["train"]["ckpt"]
    cds = out / f"cds_{tag}"
    export_dataset(sample, "local/cds", cds, resolution=(80, 45), overwrite=True, cmg_feature=True, progress=False)
    cfds = out / f"cfds_{tag}"
    export_dataset(sample, "local/cfds", cfds, resolution=(80, 45), overwrite=True, cmg_feature=True, image_features=bc_ckpt, images=False,
                   feature_cache_dir=out / "cache", progress=False)  # fmt: skip
    print("\n## gail_aod (LSTM 256, window 8, 80x45)\n\n| what | input | samples/s or frames/s |\n|---|---|---|")
    common = [f"--policy.pretrained_backbone_weights={bc_ckpt}", "--policy.lstm_hidden_size=256"]
    gi = train_lerobot("gail_aod", cds, "local/cds", out / "gail_img", 100, 64, 0, [*common, "--policy.freeze_backbone=true"])
    gf = train_lerobot("gail_aod", cfds, "local/cfds", out / "gail_feat", 100, 64, 0, common)
    print(f"| lerobot-train warm start | images (frozen encoder on every frame) | {gi['samples_per_s']} samples/s |")
    print(f"| lerobot-train warm start | per-image features | {gf['samples_per_s']} samples/s |")
    scans = json.dumps([str(demo / "scenes" / s) for s in split["train"]])
    rates = {}
    for label, ds, flag in (("encoder on every frame", cds, "true"), ("cached per-image features", cfds, "false")):
        warm = gi["ckpt"] if flag == "true" else gf["ckpt"]
        run = out / f"gail_rl_{flag}"
        shutil.rmtree(run, ignore_errors=True)
        aod(["train", "gail", f"--policy.path={warm}", f"--dataset.repo_id=local/{ds.name}", f"--dataset.root={ds}", f"--env.scene_dirs={scans}",
             "--steps=10", "--env_eval_freq=0", f"--gail.train_encoder={flag}", f"--output_dir={run}", f"--feature_cache_dir={out / 'cache'}"])  # fmt: skip
        last = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()][-1]
        rates[flag] = last["frames"] / last["seconds"]
        print(f"| aod train gail | {label} | {rates[flag]:.0f} frames/s |")
    results["gail"] = {"warm_images": {**gi, "ckpt": str(gi["ckpt"])}, "warm_features": {**gf, "ckpt": str(gf["ckpt"])}, "rl_frames_per_s": rates}
    (out / "results.json").write_text(json.dumps(results, indent=2, default=str))
    print(f"\nresults: {out / 'results.json'}")


if __name__ == "__main__":
    main()
