"""`aod reproduce --profile tiny`: every method, table and figure end to end, and a rerun that reuses
what is finished and redoes only what a changed setting touches."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from aod_lerobot.errors import AODInputError
from aod_lerobot.reproduce import load_profile
from aod_lerobot.reproduce.pipeline import DRL, build_plan, evaluations, run_reproduce
from aod_lerobot.reproduce.report import TABLE_III_ROWS


def test_tiny_profile_end_to_end_and_resumable(tmp_path: Path) -> None:
    out = tmp_path / "paper"
    profile = load_profile("tiny")
    report = run_reproduce(out, profile, progress=False, command="aod reproduce --profile tiny")
    text = report.read_text()
    for section in ("## Split `tiny`", "## Table III", "## Table IV", "## Table V", "## Table VI", "## Table VII", "## Fig. 7", "## Fig. 8",
                    "## Fig. 10", "## The paper's orderings", "## The project's goal", "## Fig. 9"):  # fmt: skip
        assert section in text, section
    table_iii = text.split("## Table III")[1].split("## Table IV")[0]
    for row in (*TABLE_III_ROWS, "Expert"):
        assert f"| {row} |" in table_iii, row
    assert "(0.907)" in table_iii  # the paper's column beside ours
    for fig in ("fig7_validation_sr.png", "fig8_path_lengths.png", "fig10_n_step.png", "episode_Ours.png", "episode_BC.png"):
        assert (out / "figures" / fig).is_file(), fig
    # Every row really ran: a results file per evaluation, a checkpoint per training.
    for label, row in evaluations(profile).items():
        for part in row["parts"]:
            marker = json.loads((out / "steps" / "seed0" / "eval" / label / f"{part}.json").read_text())
            assert marker["result"]["tasks"] == 6 * 1, (label, part)
    expert = json.loads((out / "steps" / "seed0" / "eval" / "Expert" / "ke.json").read_text())["result"]
    assert expert["sr"] == 1.0
    for method in DRL:
        assert (out / "seed0" / "drl" / method / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
    carried = json.loads((out / "seed0" / "eval" / "Ours_u_th=0.5__memory_from_scan_1" / "ke" / "results.json").read_text())
    assert carried["memory_from"]["Home_001_2"]["from"] == "Home_001_1"

    # A rerun reuses every finished step.
    plan = build_plan(out, profile, [0])
    plan.run(progress=False)
    assert len(plan.reused) == len(plan.steps)
    # A changed evaluation setting redoes the evaluations (and the report), never a training.
    changed = tmp_path / "tiny5.json"
    changed.write_text(json.dumps({**json.loads(Path(profile.source).read_text()), "tasks_per_scene": 5}))
    plan = build_plan(out, load_profile(changed), [0])
    plan.run(progress=False)
    redone = set(plan.steps) - set(plan.reused)
    assert redone and all("/eval/" in name for name in redone)


def test_profile_errors_name_the_file_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    data = json.loads((Path(load_profile("tiny").source)).read_text())
    bad.write_text(json.dumps({**data, "bc_stepz": 3}))
    with pytest.raises(AODInputError, match=r"bad.json: unknown field\(s\) \['bc_stepz'\]"):
        load_profile(bad)
    bad.write_text(json.dumps({**data, "gail_steps": 0}))
    with pytest.raises(AODInputError, match="bad.json: field 'gail_steps' must be a positive integer"):
        load_profile(bad)
    with pytest.raises(AODInputError, match="profiles: full, quick, tiny"):
        load_profile("huge")
