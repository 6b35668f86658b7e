from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from aod_lerobot.demo import DemoConfig, dataloader_start_method, lerobot_train_command, run_demo


@pytest.mark.slow
def test_main_job_end_to_end_on_a_tiny_split(tmp_path: Path) -> None:
    split = tmp_path / "tiny.json"
    split.write_text(json.dumps({
        "name": "tiny", "generator": {"seed": 2, "size": [3.6, 3.0], "rotations": 8, "resolution": [96, 54], "n_objects": 8},
        "train": ["Home_001_1"], "ke_test": ["Home_001_2"], "ue_test": ["Home_002_1"],
    }))  # fmt: skip
    cfg = DemoConfig(out=tmp_path / "demo", split=str(split), workers=1, dataset_episodes=40, resolution=(64, 36), train_steps=20, batch_size=16,
                     gail_warm_steps=10, gail_steps=4, gail_lstm=32, tasks_per_scene=6)  # fmt: skip
    rows = run_demo(cfg)
    by = {r["method"]: r for r in rows}
    assert set(by) == {"Random", "Forward", "Expert", "BC", "GAIL-AOD (warm start)", "GAIL-AOD", "Ours (GAIL-AOD + CMG)", "Ours + in-task loop vetoes"}
    assert by["Expert"]["KE SR"] == 1.0 and by["Expert"]["UE SR"] == 1.0
    out = cfg.out
    assert (out / "results.md").read_text().startswith("| method | KE SR |")
    for name in ("random_ke", "forward_ue", "expert_ke", "bc_ue", "gail_aod_warm_ke", "gail_aod_ke", "ours_ue"):
        assert (out / "eval" / name / "results.json").is_file() and (out / "eval" / name / "path_lengths.png").is_file()
    assert json.loads((out / "eval" / "ours_ke" / "results.json").read_text())["policy"].endswith("+cmg")
    assert json.loads((out / "eval" / "ours_loops_ue" / "results.json").read_text())["policy"].endswith("+cmg-loops")
    for run in ("bc", "gail_warm", "gail"):
        assert (out / run / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
        # The default inputs read the target's distance; GAIL-AOD, started as the BC, takes the BC's.
        assert json.loads((out / run / "checkpoints" / "last" / "pretrained_model" / "config.json").read_text())["use_distance"] is True
    assert json.loads((out / "bc.recipe.json").read_text())["use_distance"] is True
    # An image dataset: lerobot-train's data workers fork instead of spawning fresh interpreters.
    assert json.loads((out / "bc" / "checkpoints" / "last" / "pretrained_model" / "train_config.json").read_text())[
        "dataloader_multiprocessing_context"] == "fork"  # fmt: skip
    assert (out / "gail" / "val_sr.png").is_file() and (out / "gail" / "gauges.png").is_file()
    warm = [json.loads(x) for x in (out / "gail_warm" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in warm if r["kind"] == "warm"][-1] == cfg.gail_warm_steps and [r["kind"] for r in warm][-1] == "val"
    meta = json.loads((out / "lerobot" / "aod_optimal_demo_features" / "meta" / "aod_lerobot.json").read_text())
    assert meta["image_features"]["weights"] == str(out / "bc" / "checkpoints" / "last" / "pretrained_model") and meta["cmg_feature"]
    assert set(json.loads((out / "stage_times.json").read_text())) >= {"scenes", "BC (lerobot-train)", "evaluation"}
    assert (out / "pictures" / "expert_longest_path.png").is_file()
    # Each artefact's recipe holds the recipes of what it was made from, so a change upstream retrains downstream
    # (the reuse itself: test_a_training_reruns_only_when_its_recipe_changes).
    recipe = {name: json.loads((out / path).read_text()) for name, path in (("data", "lerobot/aod_optimal_demo.recipe.json"), ("bc", "bc.recipe.json"),
              ("features", "lerobot/aod_optimal_demo_features.recipe.json"), ("gail", "gail.recipe.json"))}  # fmt: skip
    assert recipe["bc"]["dataset"] == recipe["data"] and recipe["features"] == {**recipe["features"], "dataset": recipe["data"], "bc": recipe["bc"]}
    assert recipe["gail"]["features"] == recipe["features"] and recipe["gail"]["gail_steps"] == cfg.gail_steps


def test_data_workers_fork_only_for_a_dataset_without_videos(tmp_path: Path) -> None:
    meta = tmp_path / "meta"
    meta.mkdir()
    assert dataloader_start_method(tmp_path) == "spawn"  # no info.json: lerobot's default
    for dtype, method in (("image", "fork"), ("video", "spawn")):
        (meta / "info.json").write_text(json.dumps({"features": {"observation.image": {"dtype": dtype}, "action": {"dtype": "int64"}}}))
        assert dataloader_start_method(tmp_path) == method, dtype
        assert f"--dataloader_multiprocessing_context={method}" in lerobot_train_command("aod_bc", tmp_path, "local/x", tmp_path / "run", 2, 4, 0)
    (meta / "info.json").write_text("{not json")
    assert dataloader_start_method(tmp_path) == "spawn"


def test_a_training_reruns_only_when_its_recipe_changes(tmp_path: Path) -> None:
    """The main job's rule for every dataset and checkpoint: a second run with the same recipe reuses it, a
    changed one makes it again from a clean folder."""
    from aod_lerobot.demo import _trained

    run, calls = tmp_path / "run", tmp_path / "calls"
    write = (f"import pathlib; p = pathlib.Path({str(run)!r}) / 'checkpoints/last/pretrained_model'; p.mkdir(parents=True); "
             f"(p / 'model.safetensors').write_bytes(b'w'); open({str(calls)!r}, 'a').write('x')")  # fmt: skip
    cmd = [sys.executable, "-c", write]  # the trainer refuses an existing folder, as this one does (mkdir)
    ckpt = _trained(run, {"steps": 2}, cmd, tmp_path / "log", "train")
    assert ckpt == run / "checkpoints" / "last" / "pretrained_model" and calls.read_text() == "x"
    assert _trained(run, {"steps": 2}, cmd, tmp_path / "log", "train") == ckpt and calls.read_text() == "x"
    _trained(run, {"steps": 3}, cmd, tmp_path / "log", "train")
    assert calls.read_text() == "xx" and json.loads((tmp_path / "run.recipe.json").read_text()) == {"steps": 3}
