"""`aod reproduce --profile tiny`: every method, table and figure end to end, and a rerun that reuses
what is finished and redoes only what a changed setting touches."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest
import torch

from aod_lerobot.avdb.synth.generate import load_split
from aod_lerobot.errors import AODInputError
from aod_lerobot.reproduce import load_profile
from aod_lerobot.reproduce.pipeline import build_plan
from aod_lerobot.reproduce.plan import Plan
from aod_lerobot.reproduce.rows import BEYOND_ROWS, DRL, TABLE_III_ROWS, evaluations
from aod_lerobot.reproduce.run import kept_seeds, load_plan_file, plan_builder, run_reproduce
from aod_lerobot.reproduce.steps import slug
from aod_lerobot.reproduce.study import build_study_plan


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one local Ray cluster at a time on the machine
def test_tiny_profile_end_to_end_on_a_local_ray_cluster_and_resumable(tmp_path: Path) -> None:
    out, keep = tmp_path / "work", tmp_path / "paper"
    profile = load_profile("tiny")
    report = run_reproduce(out, profile, keep=keep, ray="local", ray_cpus=2, progress=False, command="aod reproduce --profile tiny")
    assert report == keep / "REPORT.md"
    text = report.read_text()
    maps = sorted(x.name for x in (keep / "pictures").glob("*_map.png"))  # next to the report: it links `pictures/`
    assert maps == ["Home_001_1_map.png", "Home_001_2_map.png", "Home_002_1_map.png"] and f"`pictures/` ({len(maps)} maps)" in text
    assert text.splitlines()[0] == "# Reproduction report: profile `tiny`" and text.split("\n## ")[1].startswith("Summary")
    for section in ("## Split `tiny`", "## Table III", "## Table III on every task", "## Table IV", "## Table V", "## Table VI", "## Table VII",
                    "## Fig. 7", "## Fig. 8", "## Fig. 10", "## The paper's orderings", "## The project's goal", "## Why tasks failed",
                    "## Fig. 9"):  # fmt: skip
        assert section in text, section
    table_iii = text.split("## Table III: every method")[1].split("## Table III on every task")[0]
    for row in (*TABLE_III_ROWS, *BEYOND_ROWS, "Expert"):
        assert f"| {row} |" in table_iii, row
    assert str(tmp_path) not in text and "/root/" not in text and "commit " in text  # no machine's absolute path; the code it ran
    assert "- seed 0: " in text and "- shared steps: " in text  # which commit and machine made each seed
    assert "(0.907)" in table_iii  # the paper's column beside ours
    for fig in ("fig7_validation_sr.png", "fig8_path_lengths.png", "fig10_n_step.png", "episode_Ours.png", "episode_BC.png"):
        assert (keep / "figures" / fig).is_file(), fig
    # Every row really ran: a results file per evaluation, a checkpoint per training.
    for label, row in evaluations(profile, 0).items():
        for part in row["parts"]:
            marker = json.loads((keep / "steps" / "seed0" / "eval" / label / f"{part}.json").read_text())
            tasks = marker["result"]["tasks"]
            assert (tasks == 6) if not part.endswith("_all") else tasks > 6, (label, part)
    expert = json.loads((keep / "steps" / "seed0" / "eval" / "Expert" / "ke.json").read_text())["result"]
    assert expert["sr"] == 1.0 and expert["evaluated"] == "batched" and expert["adt"] == expert["adt"]  # ADT from the harness's sample
    sampled = json.loads((out / "seed0" / "eval" / "Expert" / "ke" / "results.json").read_text())["adt_tasks"]
    assert sampled == len(load_split("tiny")["ke_test"]) * profile.adt_tasks_per_scene == 1  # tiny's ADT sample: one task a scan
    assert json.loads((keep / "steps" / "seed0" / "eval" / "Ours" / "ke.json").read_text())["result"]["evaluated"] == "harness"
    assert json.loads((keep / "steps" / "seed0" / "bc.json").read_text())["commit"]
    for method in DRL:
        assert (out / "seed0" / "drl" / method / "checkpoints" / "last" / "pretrained_model" / "model.safetensors").is_file()
    carried = json.loads((out / "seed0" / "eval" / "Ours_u_th=0.5__memory_from_scan_1" / "ke" / "results.json").read_text())
    assert carried["memory_from"]["Home_001_2"]["from"] == "Home_001_1"

    # A rerun reuses every finished step.
    plan = build_plan(out, profile, [0], keep=keep)
    plan.run(progress=False)
    assert len(plan.reused) == len(plan.steps)
    # A clone with the kept records and no work folder runs nothing, and its report keeps the figures drawn from files it lacks.
    kept_fig9 = (keep / "figures" / "episode_Ours.png").read_bytes()
    again = run_reproduce(tmp_path / "clone_work", profile, [0], keep=keep, progress=False, command="aod reproduce --profile tiny")
    assert not (tmp_path / "clone_work" / "scenes").exists() and "## Fig. 9" in again.read_text()
    assert (keep / "figures" / "episode_Ours.png").read_bytes() == kept_fig9
    # A changed evaluation setting runs the evaluations it names, never a training (which fields move which
    # keys: test_step_keys_move_with_every_setting_that_changes_a_steps_output).
    changed = tmp_path / "tiny_expert_all.json"
    changed.write_text(json.dumps({**json.loads(Path(profile.source).read_text()), "all_tasks_rows": ["BC", "Expert"]}))
    plan = build_plan(out, load_profile(changed), [0], keep=keep)
    plan.run(progress=False)
    assert set(plan.steps) - set(plan.reused) == {"seed0/eval/Expert/ke_all", "seed0/eval/Expert/ue_all"}


def test_profile_errors_name_the_file_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    data = json.loads((Path(load_profile("tiny").source)).read_text())
    bad.write_text(json.dumps({**data, "bc_stepz": 3}))
    with pytest.raises(AODInputError, match=r"bad.json: unknown field\(s\) \['bc_stepz'\]"):
        load_profile(bad)
    for field, value, message in (("gail_frames", 0, "must be an integer >= 1, got 0"), ("resolution", "64x36", "must be \\[width, height\\]"),
                                  ("strategies", ["optimal", "greedy"], "must be a list of paper"),
                                  ("split", "nowhere", "must name a split"), ("all_tasks_rows", ["Bogus"], "must be a list of rows"),
                                  ("variant_seeds", 5, "must be at most 'seeds'")):  # fmt: skip
        bad.write_text(json.dumps({**data, field: value}))
        with pytest.raises(AODInputError, match=f"bad.json: field '{field}' {message}"):
            load_profile(bad)
    bad.write_text(json.dumps({**data, "u_th": [0.5, 7.0]}))
    with pytest.raises(AODInputError, match=r"bad.json: field 'u_th'\[1\] must be a number in \[0, 1\], got 7.0"):  # the element named
        load_profile(bad)
    with pytest.raises(AODInputError, match="profiles: full, quick, tiny"):
        load_profile("huge")
    for shipped in ("tiny", "quick", "full"):  # every profile the repo ships passes the same check
        assert load_profile(shipped).profile == shipped


def test_step_keys_move_with_every_setting_that_changes_a_steps_output(tmp_path: Path) -> None:
    """Each profile field, changed alone: the steps it acts on get new keys, and so does everything that reads
    them, and nothing else."""
    base = json.loads(Path(load_profile("tiny").source).read_text())

    def plan_of(data: dict):  # noqa: ANN202
        path = tmp_path / f"{len(list(tmp_path.iterdir()))}.json"
        path.write_text(json.dumps(data))
        return build_plan(tmp_path / "out", load_profile(path), [0])

    ref_plan = plan_of(base)
    ref = {name: ref_plan.key(name) for name in ref_plan.steps}

    def downstream(direct: set[str]) -> set[str]:
        out, grew = set(direct), True
        while grew:
            more = {n for n, st in ref_plan.steps.items() if n not in out and any(d in out for d in st.deps)}
            out |= more
            grew = bool(more)
        return out

    def named(*parts: str, not_: tuple[str, ...] = ()) -> set[str]:
        return {n for n in ref if any(p in n for p in parts) and not any(x in n for x in not_)}

    trainings = ("/gail_warm/", "/gail/", "/dagger/", "/drl/")
    direct = {
        "resolution": ({"dataset/images"} | named("/features/", "/drl/"), [48, 27]),
        "dataset_episodes": (named("expert/"), 30),
        "bc_steps": (named("seed0/bc"), 21),
        "batch_size": (named("seed0/bc"), 8),
        "gail_warm_steps": ({"seed0/gail_warm/paper"}, 11),  # the others start as the BC
        "gail_lstm": (named("/gail_warm/"), 16),
        "gail_frames": ({"seed0/gail/optimal", "seed0/gail/dagger"}, 4096 * 3),
        "variant_frames": (named("/gail/", not_=("/gail/optimal", "/gail/dagger")), 4096 * 2),
        "dagger_iterations": (named("/dagger/"), 3),
        "dagger_updates": (named("/dagger/"), 7),
        "classifier_steps": ({"classifier"}, 21),
        "drl_frames": (named("/drl/"), 4096 * 3),
        "val_tasks_per_scene": (named(*trainings), 4),
        "tasks_per_scene": ({n for n in ref if "/eval/" in n and not n.endswith("_all")}, 5),
        "adt_tasks_per_scene": ({n for n in ref if "/eval/" in n and not ref_plan.steps[n].settings["memory"]}, 2),
        "profile": (set(), "tiny2"),
        "description": (set(), "other"),
    }
    assert set(direct) | {"split", "strategies", "all_tasks_rows", "n_steps", "u_th", "seeds", "variant_seeds"} == set(base)  # every field
    for field, (acted_on, value) in direct.items():
        new = plan_of({**base, field: value})
        moved = {n for n in ref if new.key(n) != ref[n]}
        assert moved == downstream(acted_on), (field, sorted(moved ^ downstream(acted_on))[:8])
    # ADT's sample at its default is no setting: a profile that names 5 plans the keys of one kept before the field existed.
    unnamed, five = plan_of({k: v for k, v in base.items() if k != "adt_tasks_per_scene"}), plan_of({**base, "adt_tasks_per_scene": 5})
    assert {n: unnamed.key(n) for n in ref} == {n: five.key(n) for n in ref} and unnamed.steps["seed0/eval/BC/ke"].settings.keys() == {
        "tasks", "memory", "u_th", "carried", "seed"}  # fmt: skip
    # The fields left out above change which steps there are, not their keys: a split or seed count plans other steps.
    assert set(plan_of({**base, "n_steps": [3]}).steps) < set(ref_plan.steps)


def test_plan_keeps_records_apart_from_files_and_rebuilds_only_what_a_new_step_reads(tmp_path: Path) -> None:
    """Records under KEEP, products under OUT: on another machine (a fresh OUT) a finished step runs again
    only when a step that must run reads its files; `rerun` patterns force a step; a torn record reruns it."""
    calls: list[str] = []

    def step(name: str, out: Path, product: bool) -> Callable[[], dict]:
        def fn() -> dict:
            calls.append(name)
            if product:
                (out / name).write_text(name)
            return {"value": name}

        return fn

    def plan_of(out: Path, names: list[str]) -> Plan:
        out.mkdir(exist_ok=True)
        plan = Plan(out, tmp_path / "keep", {"commit": "abc"})
        deps = {"scan": [], "data": ["scan"], "seed0/eval": ["data"], "seed1/eval": ["data"]}
        for n in names:
            plan.add(n, {"n": n}, deps[n], step(n, out, n in ("scan", "data")), [out / n] if n in ("scan", "data") else [])
        return plan

    plan_of(tmp_path / "a", ["scan", "data", "seed0/eval"]).run(progress=False)
    assert calls == ["scan", "data", "seed0/eval"] and not (tmp_path / "a" / "steps").exists()
    assert json.loads((tmp_path / "keep" / "steps" / "seed0" / "eval.json").read_text())["commit"] == "abc"
    calls.clear()
    same = plan_of(tmp_path / "b", ["scan", "data", "seed0/eval"])  # another machine, same seed: nothing to do
    same.run(progress=False)
    assert calls == [] and same.results["seed0/eval"] == {"value": "seed0/eval"}
    more = plan_of(tmp_path / "b", ["scan", "data", "seed0/eval", "seed1/eval"])  # seed 1 there: its inputs' files rebuilt first
    more.run(progress=False)
    assert calls == ["scan", "data", "seed1/eval"] and sorted(more.rebuilt) == ["data", "scan"] and more.reused == ["seed0/eval"]
    calls.clear()
    forced = plan_of(tmp_path / "b", ["scan", "data", "seed0/eval", "seed1/eval"])
    forced.run(progress=False, rerun=["seed*/eval"])
    assert calls == ["seed0/eval", "seed1/eval"]  # the files are here now: no rebuild
    calls.clear()
    plan_of(tmp_path / "b", ["scan", "data", "seed0/eval", "seed1/eval"]).run(progress=False, rerun=["data"])
    assert calls == ["data", "seed0/eval", "seed1/eval"]  # what reads a forced step reruns with it
    calls.clear()
    (tmp_path / "keep" / "steps" / "data.json").write_text("{torn")
    torn = plan_of(tmp_path / "b", ["scan", "data", "seed0/eval", "seed1/eval"])
    torn.run(progress=False)
    assert calls == ["data"]  # same key again: its readers' records stay current
    assert kept_seeds(tmp_path / "keep") == [0, 1]


def test_only_runs_the_matching_steps_and_what_they_read_and_leaves_the_rest(tmp_path: Path) -> None:
    """`only` patterns: the matching steps without a record, and the unrecorded steps they read, run; every
    other unrecorded step is left (not run, not counted as reused) for a later run, which runs it alone."""
    calls: list[str] = []
    deps = {"scan": [], "data": ["scan"], "seed0/bc": ["data"], "seed0/eval/bc": ["seed0/bc"], "seed0/gail": ["seed0/bc"], "seed0/eval/gail": ["seed0/gail"]}

    def plan_of() -> Plan:
        plan = Plan(tmp_path / "out", tmp_path / "keep")
        for n, d in deps.items():
            plan.add(n, {"n": n}, d, lambda n=n: calls.append(n) or {"value": n})
        return plan

    (tmp_path / "out").mkdir()
    first = plan_of()
    first.run(progress=False, only=["seed*/eval/bc"])
    assert calls == ["scan", "data", "seed0/bc", "seed0/eval/bc"]
    assert first.left == ["seed0/gail", "seed0/eval/gail"] and first.ran == calls and first.reused == []
    calls.clear()
    rest = plan_of()
    rest.run(progress=False)
    assert calls == ["seed0/gail", "seed0/eval/gail"] and rest.left == [] and rest.reused == ["scan", "data", "seed0/bc", "seed0/eval/bc"]
    calls.clear()
    plan_of().run(progress=False, only=["seed0/gail"])
    assert calls == []  # matched, but current: nothing to do
    with pytest.raises(AODInputError, match=r"--only 'seed0/dqn\*'.*no step"):
        plan_of().run(progress=False, only=["seed0/eval/*", "seed0/dqn*"])


def test_a_training_rebuilt_into_other_weights_reruns_the_kept_steps_that_read_the_old_ones(tmp_path: Path) -> None:
    """A finished step rebuilt on another machine for a new step's sake: when its products' digest equals its
    record's, its readers' records stand; when it differs, or a training's record has none (one kept before
    digests), every kept step downstream of it runs again in this run, with any file it needs; a step of
    seeded data rebuilt without a digest to compare is trusted."""
    calls: list[str] = []
    weights = {"value": b"w1"}

    def plan_of(out: Path, new_reader: bool = False, keep: str = "keep") -> Plan:
        out.mkdir(exist_ok=True)
        plan = Plan(out, tmp_path / keep)

        def fn(name: str, product: Path | None, data: bytes = b"") -> Callable[[], dict]:
            def run() -> dict:
                calls.append(name)
                if product is not None:
                    product.write_bytes(data or weights["value"])
                return {}

            return run

        plan.add("data", {}, [], fn("data", out / "data", b"d"), [out / "data"])
        plan.add("train", {}, ["data"], fn("train", out / "w"), [out / "w"], reproducible=False)
        plan.add("feats", {}, ["train"], fn("feats", out / "f", b"f"), [out / "f"])
        plan.add("eval", {}, ["feats"], fn("eval", None))
        plan.add("eval_data", {}, ["data"], fn("eval_data", None))
        if new_reader:
            plan.add("eval2", {}, ["train"], fn("eval2", None))
        return plan

    plan_of(tmp_path / "a").run(progress=False)
    assert json.loads((tmp_path / "keep" / "steps" / "train.json").read_text())["products_sha256"]
    calls.clear()
    same = plan_of(tmp_path / "b", new_reader=True)  # another machine: the training makes the same weights
    same.run(progress=False)
    assert calls == ["data", "train", "eval2"] and same.diverged == [] and "eval" in same.reused
    calls.clear()
    weights["value"] = b"w2"  # a third machine: the training does not reproduce
    other = plan_of(tmp_path / "c", new_reader=True)
    other.run(progress=False, rerun=["eval2"])
    assert calls == ["data", "train", "feats", "eval", "eval2"] and other.diverged == ["train"]
    assert other.reused == ["eval_data"]  # what read only the seeded data stands
    calls.clear()
    record = tmp_path / "keep" / "steps" / "train.json"
    record.write_text(json.dumps({k: v for k, v in json.loads(record.read_text()).items() if k != "products_sha256"}))
    legacy = plan_of(tmp_path / "d", new_reader=True)  # a record kept before digests: a training cannot be trusted
    legacy.run(progress=False, rerun=["eval2"])
    assert calls == ["data", "train", "feats", "eval", "eval2"] and legacy.diverged == ["train"]
    calls.clear()
    record.write_text(json.dumps({k: v for k, v in json.loads(record.read_text()).items() if k != "products_sha256"}))
    trusted = plan_of(tmp_path / "d2", new_reader=True)  # the user's call: keep what read the old weights
    trusted.trust_rebuilt = True
    trusted.run(progress=False, rerun=["eval2"])
    assert calls == ["data", "train", "eval2"] and trusted.diverged == ["train"] and "eval" in trusted.reused
    for name in ("data", "train"):
        path = tmp_path / "keep" / "steps" / f"{name}.json"
        path.write_text(json.dumps({k: v for k, v in json.loads(path.read_text()).items() if k != "products_sha256"}))
    calls.clear()
    seeded = plan_of(tmp_path / "e")  # only the data is rebuilt (for eval_data, forced): seeded code is trusted
    seeded.run(progress=False, rerun=["eval_data"])
    assert calls == ["data", "eval_data"] and seeded.diverged == []
    # A work folder whose weights are another build's (a run killed after it rebuilt the training, its record put
    # back): a new reader does not take them for the kept ones; the training is built again and checked.
    weights["value"] = b"w1"
    plan_of(tmp_path / "f", keep="keep2").run(progress=False)
    (tmp_path / "f" / "w").write_bytes(b"killed run's")
    calls.clear()
    stray = plan_of(tmp_path / "f", new_reader=True, keep="keep2")
    stray.run(progress=False)
    assert calls == ["train", "eval2"] and stray.rebuilt == ["train"] and stray.diverged == [] and (tmp_path / "f" / "w").read_bytes() == b"w1"


@pytest.mark.slow
def test_tiny_study_every_kind_of_row_kept_and_extended(tmp_path: Path) -> None:
    """A study plan (`configs/reproduce/tiny_study.json`): bc, gail from a bc row, dagger and an eval row with
    the lifelong memory, each evaluated on train, KE and UE; adding a row runs only that row's steps."""
    out, keep = tmp_path / "work", tmp_path / "kept"
    study = load_plan_file("tiny_study")
    report = run_reproduce(out, study, keep=keep, progress=False, command="aod reproduce --profile tiny_study")
    text = report.read_text()
    assert text.startswith("# Study `tiny_study`") and "- seed 0: " in text and (keep / "figures" / "validation_sr.png").is_file()
    assert "(figures/sr_by_row.png)" in text and (keep / "figures" / "sr_by_row.png").is_file()
    gauges = text.split("The training rows' gauges")[1].split("\n\n")[1]  # the gail row's D and agreement at the end of its run
    assert any(line.startswith("| ") and " | 1 | " in line and "D AUC" not in line for line in gauges.splitlines()), gauges
    for row in study.rows:
        line = next(x for x in text.splitlines() if x.startswith(f"| {row.row} | "))
        assert line.split(" | ")[1] == "1", line  # one seed, every part evaluated
    # Behind the memory: a second table against the policy each row wraps; the carried row evaluates KE alone.
    table = text.split("Behind the memory")[1].split("The training rows' gauges")[0]
    behind = {x.split(" | ")[0][2:]: x.split(" | ") for x in table.splitlines() if x.startswith("| BC + ")}
    assert set(behind) == {"BC + lifelong memory", "BC + vetoes alone", "BC + lifelong memory of scan 1"}
    assert behind["BC + lifelong memory of scan 1"][1:5] == ["BC", "1", behind["BC + lifelong memory of scan 1"][3], "-"]
    assert not (keep / "steps" / "seed0" / "eval" / "BC___lifelong_memory_of_scan_1" / "ue.json").exists()
    carried = json.loads((keep / "steps" / "seed0" / "eval" / "BC___lifelong_memory_of_scan_1" / "ke.json").read_text())["result"]
    assert carried["memory_from"]["Home_001_2"]["from"] == "Home_001_1"
    vetoes = json.loads((keep / "steps" / "seed0" / "eval" / "BC___vetoes_alone" / "ke.json").read_text())["result"]
    assert vetoes["branch_share"]["map"] == 0.0 and len(vetoes["sequence"]["Home_001_2"]["success"]) == 6
    drl = json.loads((keep / "steps" / "seed0" / "D3QN-C.json").read_text())["result"]
    assert drl["frames"] >= 8192 and drl["val_sr"] and (out / "seed0" / "D3QN-C" / "checkpoints" / "last" / "pretrained_model").is_dir()
    gail = json.loads((keep / "steps" / "seed0" / "GAIL-AOD_from_BC.json").read_text())["result"]
    assert gail["frames"] >= 4096 and (out / "seed0" / "GAIL-AOD_from_BC" / "phase" / "checkpoints" / "last" / "pretrained_model").is_dir()
    lifelong = json.loads((keep / "steps" / "seed0" / "eval" / "BC___lifelong_memory" / "ke.json").read_text())["result"]
    bc = json.loads((keep / "steps" / "seed0" / "eval" / "BC" / "ke.json").read_text())["result"]
    assert lifelong["evaluated"] == "harness" and bc["evaluated"] == "batched" and bc["tasks"] == lifelong["tasks"] == 6  # one KE scan
    # The policy measures: each bc row's decisions against the exact expert, in the report beside where the failures lost the target.
    measures = json.loads((keep / "steps" / "seed0" / "measures" / "BC.json").read_text())["result"]
    assert set(measures["decisions"]) == {"train", "ke", "ue"} and set(measures["box_sensitivity"]) == {"train", "ue"}
    assert 0 < measures["decisions"]["ke"]["move"]["states"] <= 5 and 0.0 <= measures["decisions"]["ke"]["move"]["accuracy"] <= 1.0
    assert not (keep / "steps" / "seed0" / "measures" / "GAIL-AOD_from_BC.json").exists()  # measured: aod_bc rows alone
    assert (
        set(bc["geometry"]) == {"target_lost", "start_box", "optimal_length", "by_length", "move_hazard", "done_hazard"}
        and sum(v["tasks"] for v in bc["geometry"]["start_box"].values()) == 6
    )
    train = json.loads((keep / "steps" / "seed0" / "eval" / "BC" / "train.json").read_text())["result"]
    assert sum(n for n, _ in train["geometry"]["by_length"].values()) == train["tasks"]  # the train scans too: the gap's other end
    assert sum(ok for _, ok in train["geometry"]["by_length"].values()) == train["successes"]
    assert (
        "Per-decision reliability" in text
        and "| BC | 1 | " in text.split("Per-decision reliability")[1]
        and "| BC | UE | 1 | " in text.split("Where the fatal decisions")[1]
        and (keep / "figures" / "sr_by_length.png").exists()
    )
    accuracy = text.split("Per-decision accuracy against the exact expert")[1]
    assert "| BC | 1 | " in accuracy and "| BC + depth + optimal set | 1 | " in accuracy and "| BC | ue | " in accuracy.split("P(forward)")[1]

    data = json.loads(Path(study.source).read_text())
    data["rows"].append({"row": "BC + CMG", "train": "eval", "start": "BC", "memory": True})
    more = tmp_path / "more.json"
    more.write_text(json.dumps(data))
    # Only the report, from the records: the new row is listed with no seed, nothing runs.
    text = run_reproduce(out, load_plan_file(more), keep=keep, progress=False, report_only=True).read_text()
    assert "this run ran 0 of" in text and not (keep / "steps" / "seed0" / "eval" / "BC___CMG").exists()
    plan = build_study_plan(out, load_plan_file(more), [0], keep=keep)
    plan.run(progress=False)
    assert set(plan.steps) - set(plan.reused) == {f"seed0/eval/BC___CMG/{p}" for p in ("train", "ke", "ue")}


def test_study_errors_name_the_file_the_row_and_the_field(tmp_path: Path) -> None:
    data = json.loads(Path(load_plan_file("tiny_study").source).read_text())
    bad = tmp_path / "bad.json"
    rows = data["rows"]
    for change, message in (
        ({"rows": [*rows, {"row": "x", "train": "gail", "start": "nowhere", "frames": 10}]}, r"row 'x': field 'start' must name a bc or average row above it"),
        ({"rows": [*rows, {"row": "x", "train": "dqn"}]}, r"row 'x': field 'train' must be one of bc, gail, dagger, average, drl, eval"),
        (
            {"rows": [*rows, {"row": "x", "train": "drl", "frames": 10, "flags": ["--policy.variant=dqn"]}]},
            r"row 'x': field 'flags' of a drl row must name --policy.type=aod_dqn or aod_reinforce",
        ),
        (
            {"rows": [*rows, {"row": "x", "train": "drl", "start": "BC", "frames": 10, "flags": ["--policy.type=aod_dqn"]}]},
            r"row 'x': field 'start' is not for a drl row",
        ),
        ({"rows": [*rows, {"row": "x", "train": "drl", "flags": ["--policy.type=aod_dqn"]}]}, r"row 'x': field 'frames' must be an integer >= 1, got None"),
        (
            {"classifier_steps": None},
            r"row 'D3QN-C' is a drl row \(its encoder and reward read the instance classifier\): the study needs field 'classifier_steps'",
        ),
        ({"rows": [*rows, {"row": "x", "train": "bc"}]}, r"row 'x': field 'steps' must be an integer >= 1, got None"),
        ({"rows": [*rows, {"row": "x", "train": "bc", "steps": 2, "lr": 1}]}, r"row 'x': unknown field\(s\) \['lr'\]"),
        ({"rows": [*rows, {"row": "B C", "train": "bc", "steps": 2}, {"row": "B+C", "train": "bc", "steps": 2}]}, r"row .B\+C.: planned twice"),
        ({"reference": "nobody"}, r"field 'reference' must name a row"),
        ({"tasks_per_scene": 0}, r"field 'tasks_per_scene' must be an integer >= 1"),
        ({"rows": [*rows, {"row": "x", "train": "bc", "steps": 2, "carried": True}]}, r"row 'x': field 'carried' is for an eval row behind the memory"),
        ({"rows": [*rows, {"row": "x", "train": "eval", "start": "BC", "memory": True, "map_plans": False}]}, r"row 'x': field 'map_plans' is the lifelong"),
        ({"rows": [*rows, {"row": "x", "train": "eval", "start": "BC", "memory": "yes"}]}, r"row 'x': field 'memory' must be true or false"),
        ({"rows": [*rows, {"row": "x", "train": "bc", "steps": 2, "view_veto": 0.25}]}, r"row 'x': field 'view_veto' is an eval row's"),
        ({"rows": [*rows, {"row": "x", "train": "eval", "start": "BC", "view_veto": 1.5}]}, r"row 'x': field 'view_veto' .* got 1.5"),
        ({"rows": [*rows, {"row": "x", "train": "eval", "start": "BC", "view_occlusion": True}]}, r"row 'x': field 'view_occlusion' .* beside 'view_veto'"),
    ):
        bad.write_text(json.dumps({**data, **change}))
        with pytest.raises(AODInputError, match="bad.json: " + message):
            load_plan_file(bad)


def test_a_drl_study_row_trains_the_reproductions_baseline_on_the_studys_classifier(tmp_path: Path) -> None:
    """A `drl` row is `aod train dqn` / `reinforce` (by its --policy.type) from scratch for its frames, on the
    study's instance classifier as the reproduction's deep-RL rows are (the same `drl_flags`), a Q-learner's key
    naming its dense reward's form; an eval row can start from it."""
    from aod_lerobot.reproduce.steps import drl_flags

    out = tmp_path / "out"
    plan = build_study_plan(out, load_plan_file("tiny_study"), [0])
    cache = f"--feature_cache_dir={out / 'feature_cache'}"
    for name, algo, frames in (("seed0/D3QN-C", "dqn", 8192), ("seed0/REINFORCE__the_plain_difference", "reinforce", 4096)):
        step = plan.steps[name]
        assert step.deps == ["scenes", "classifier"] and not step.reproducible
        assert step.fn.args[2] == algo and step.fn.keywords == {"frames": frames}
        assert step.fn.args[3][-5:] == drl_flags(out / "classifier", cache)
        assert step.settings.get("dense_reward") == ("potential" if algo == "dqn" else None)  # REINFORCE kept the plain form
        assert step.settings.get("entropy_coeff") == (None if algo == "dqn" else 0.2)  # REINFORCE's bonus: its records before it run again
    plain = plan.steps["seed0/REINFORCE__the_plain_difference"].fn.args[3][:3]
    assert plain == ["--policy.type=aod_reinforce", "--reward.kind=classification", "--reward.discount=1.0"]
    assert plan.steps["seed0/eval/D3QN-C/ke"].deps == ["seed0/D3QN-C"]
    assert plan.steps["classifier"].deps == ["scenes"]
    data = json.loads(Path(load_plan_file("tiny_study").source).read_text())
    data["rows"].append({"row": "D3QN-C + lifelong memory", "train": "eval", "start": "D3QN-C", "memory": True, "mode": "lifelong"})
    (tmp_path / "more.json").write_text(json.dumps(data))
    more = build_study_plan(out, load_plan_file(tmp_path / "more.json"), [0])
    assert more.steps["seed0/eval/D3QN-C___lifelong_memory/ke"].fn.args[2] == str(out / "seed0" / "D3QN-C" / "checkpoints" / "last" / "pretrained_model")


def test_a_scaling_study_trains_on_the_first_n_homes_and_shares_the_test_scans(tmp_path: Path) -> None:
    """`train_homes` (the many_homes_N studies): the scans step renders, the expert data reads and the train
    evaluations use the split's first N train scans; the test scans are the split's whatever N; and N is
    in the scans step's key, so another N is another plan's data."""
    from aod_lerobot.reproduce.steps import scans_of

    split = load_split("many_homes")
    plans = {n: build_study_plan(tmp_path, load_plan_file(f"many_homes_{n}"), [0]) for n in (4, 16)}
    for n, plan in plans.items():
        study = load_plan_file(f"many_homes_{n}")
        assert [p.name for p in scans_of(tmp_path, study, "train")] == split["train"][:n]
        assert [p.name for p in scans_of(tmp_path, study, "ue")] == split["ue_test"]
        assert sorted(p.name for p in plan.steps["scenes"].products) == sorted(split["train"][:n] + split["ke_test"] + split["ue_test"])
    assert plans[4].key("scenes") != plans[16].key("scenes")
    data = json.loads(Path(load_plan_file("many_homes_4").source).read_text())
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({**data, "train_homes": 65}))
    with pytest.raises(AODInputError, match="bad.json: field 'train_homes' must be at most the 64 train scans of split 'many_homes', got 65"):
        load_plan_file(bad)


def test_a_study_row_on_the_optimal_set_trains_on_the_dataset_that_has_it(tmp_path: Path) -> None:
    """`--policy.optimal_set_loss=true` needs `observation.optimal_actions`: such a bc row depends on the image
    dataset exported with it (its own step and folder); the other rows keep the plain one."""
    plan = build_study_plan(tmp_path, load_plan_file("tiny_study"), [0])
    sets = plan.steps["dataset/images_optimal_sets"]
    assert sets.deps == ["expert/optimal"] and sets.fn.keywords == {} and sets.fn.args[-1] is True
    assert plan.steps["seed0/BC___depth___optimal_set"].deps == ["dataset/images_optimal_sets"]
    assert plan.steps["seed0/BC___depth___optimal_set"].fn.args[1] == tmp_path / "lerobot" / "optimal_images_sets"
    assert plan.steps["seed0/BC"].deps == ["dataset/images"] and plan.steps["seed0/BC"].fn.args[1] == tmp_path / "lerobot" / "optimal_images"
    plain = load_plan_file("tiny_study")
    data = json.loads(Path(plain.source).read_text())
    data["rows"] = [r for r in data["rows"] if "--policy.optimal_set_loss=true" not in r.get("flags", [])]
    (tmp_path / "plain.json").write_text(json.dumps(data))
    assert "dataset/images_optimal_sets" not in build_study_plan(tmp_path, load_plan_file(tmp_path / "plain.json"), [0]).steps


def test_every_kept_plan_file_loads_and_builds_its_plan(tmp_path: Path) -> None:
    """Each profile and study of `configs/reproduce/` is checked whole and plans every seed it names (a study
    added for a later session fails here, not hours into its run); every training step names its seed."""
    files = sorted(Path(__file__).resolve().parents[1].joinpath("configs", "reproduce").glob("*.json"))
    assert {"quick", "full", "tiny", "gail_avdb_sized", "many_homes_4"} <= {f.stem for f in files}
    for f in files:
        p = load_plan_file(f.stem)
        seeds = list(range(p.seeds))
        plan = plan_builder(p)(tmp_path / f.stem, p, seeds)
        for seed in seeds:
            assert any(name.startswith(f"seed{seed}/") for name in plan.steps), f"{f.name}: no step of seed {seed}"


def _last(flags: list[str], name: str) -> str | None:
    values = [f.split("=", 1)[1] for f in flags if f.startswith(f"{name}=")]
    return values[-1] if values else None


def test_kept_rows_read_the_paper_inputs_unless_their_flags_say_otherwise(tmp_path: Path) -> None:
    """The policies' default reads the target's distance and decides done first from it (issue 26): every BC
    and GAIL-AOD of the reproduction pins the paper's inputs and head, so a seed kept before those defaults
    means what a seed kept after them does; a study row reads the distance, or gates done on it, only when its
    flags ask, and a generator started as a BC adds no flag of its own (it takes the BC's, `GAILAODConfig`)."""
    plan = build_plan(tmp_path / "tiny", load_profile("tiny"), [0])
    trained = {n: st.fn for n, st in plan.steps.items() if st.fn.func.__name__ in ("lerobot_train", "aod_train")}
    bcs = {n: fn.args[6] for n, fn in trained.items() if fn.func.__name__ == "lerobot_train"}
    gails = {n: fn.args[3] for n, fn in trained.items() if fn.func.__name__ == "aod_train" and "--policy.type=gail_aod" in fn.args[3]}
    assert set(bcs) == {"seed0/bc", "seed0/bcg"} and len(gails) >= 4
    for name, flags in {**bcs, **gails}.items():
        assert _last(flags, "--policy.use_distance") == "false", name
        assert _last(flags, "--policy.done_from_distance") == "false", name  # the paper's one head, not the done gate
    study = load_plan_file("tiny_study")
    plan = build_study_plan(tmp_path / "study", study, [0])
    for row in (r for r in study.rows if r.train in ("bc", "gail")):
        step = plan.steps[f"seed0/{slug(row.row)}" + ("/start" if row.train == "gail" else "")]
        asked = _last(list(row.flags), "--policy.use_distance")
        if row.train == "bc":
            assert _last(step.fn.args[6], "--policy.use_distance") == (asked or "false"), row.row
            assert _last(step.fn.args[6], "--policy.done_from_distance") == (_last(list(row.flags), "--policy.done_from_distance") or "false"), row.row
        elif row.train == "gail":
            assert _last(step.fn.args[3], "--policy.use_distance") == asked and _last(step.fn.args[3], "--policy.init_from_bc"), row.row
    assert any(r.train == "bc" and _last(list(r.flags), "--policy.use_distance") == "true" for r in study.rows)


def test_a_study_row_on_move_outcomes_trains_on_the_dataset_that_has_them(tmp_path: Path) -> None:
    """`--policy.move_outcome_loss=W` (W > 0) needs `observation.move_outcomes`: such a bc row depends on the
    image dataset exported with them (its own step and folder); a weight that is no number is refused."""
    data = json.loads(Path(load_plan_file("tiny_study").source).read_text())
    row = {"row": "BC + outcomes", "train": "bc", "steps": 5, "flags": ["--policy.move_outcome_loss=0.5"]}
    off = {"row": "BC + no outcomes", "train": "bc", "steps": 5, "flags": ["--policy.move_outcome_loss=0"]}
    path = tmp_path / "mo.json"
    path.write_text(json.dumps({**data, "rows": [data["rows"][0], row, off]}))
    plan = build_study_plan(tmp_path / "out", load_plan_file(path), [0])
    step = plan.steps["dataset/images_move_outcomes"]
    assert step.deps == ["expert/optimal"] and step.fn.args[2:] == (False, True)
    assert plan.steps["seed0/BC___outcomes"].deps == ["dataset/images_move_outcomes"]
    assert plan.steps["seed0/BC___outcomes"].fn.args[1] == tmp_path / "out" / "lerobot" / "optimal_images_outcomes"
    assert plan.steps["seed0/BC___no_outcomes"].deps == ["dataset/images"]
    path.write_text(json.dumps({**data, "rows": [data["rows"][0], {**row, "flags": ["--policy.move_outcome_loss=high"]}]}))
    with pytest.raises(AODInputError, match=r"mo.json: row 'BC \+ outcomes': field 'flags' has '--policy.move_outcome_loss=high'"):
        load_plan_file(path)
    assert "dataset/images_move_outcomes" not in build_study_plan(tmp_path / "o2", load_plan_file("tiny_study"), [0]).steps


def test_an_eval_rows_policy_config_changes_the_saved_policy_for_its_evaluation_alone(bc_checkpoint: Path, tmp_path: Path) -> None:
    """`policy_config` on an eval row: in that row's evaluation keys (and no other row's), set on the loaded
    policy (through the CMG wrapper too), range-checked, and refused on a field the config lacks or a row that trains."""
    from aod_lerobot.eval.agents import make_eval_agent
    from aod_lerobot.reproduce.steps import configure_policy
    from aod_lerobot.reproduce.study import policy_alone

    data = json.loads(Path(load_plan_file("tiny_study").source).read_text())
    veto = {"row": "BC, dropout 0.3", "train": "eval", "start": "BC", "policy_config": {"dropout": 0.3}}
    path = tmp_path / "pc.json"
    path.write_text(json.dumps({**data, "rows": [data["rows"][0], veto]}))
    plan = build_study_plan(tmp_path / "out", load_plan_file(path), [0])
    assert plan.steps["seed0/eval/BC__dropout_0.3/ue"].settings["policy_config"] == {"dropout": 0.3}
    assert "policy_config" not in plan.steps["seed0/eval/BC/ue"].settings
    loops = {"row": "BC + loops", "train": "eval", "start": "BC", "memory": True, "mode": "lifelong", "task_loops": True}
    behind = {**loops, "row": "BC, dropout 0.3, + loops", "policy_config": {"dropout": 0.3}}
    path.write_text(json.dumps({**data, "rows": [data["rows"][0], veto, loops, behind]}))
    study = load_plan_file(path)
    # The memory's gain is against the same policy alone: the row with the same config changes, where there is one.
    assert policy_alone(study, study.row(behind["row"])) == veto["row"] and policy_alone(study, study.row(loops["row"])) == "BC"
    path.write_text(json.dumps({**data, "rows": [data["rows"][0], loops]}))
    looped = build_study_plan(tmp_path / "out", load_plan_file(path), [0])
    assert looped.steps["seed0/eval/BC___loops/ue"].settings["task_loops"] is True and "task_loops" not in looped.steps["seed0/eval/BC/ue"].settings
    path.write_text(json.dumps({**data, "rows": [data["rows"][0], {**loops, "mode": "paper"}]}))  # Algorithm 1 as published + loop vetoes
    published = build_study_plan(tmp_path / "out", load_plan_file(path), [0]).steps["seed0/eval/BC___loops/ue"].settings
    assert published["task_loops"] is True and published["mode"] == "paper"
    for change, message in (({**loops, "mode": "paper", "map_plans": False}, "field 'map_plans' is the lifelong memory's"),
                            ({**loops, "memory": False, "mode": "paper"}, "field 'task_loops' is for an eval row behind the memory")):  # fmt: skip
        path.write_text(json.dumps({**data, "rows": [data["rows"][0], change]}))
        with pytest.raises(AODInputError, match="pc.json: row 'BC . loops': " + message):
            load_plan_file(path)
    path.write_text(json.dumps({**data, "rows": [data["rows"][0], {**veto, "series": "a line"}]}))
    named = build_study_plan(tmp_path / "out", load_plan_file(path), [0])
    assert {n: named.key(n) for n in named.steps} == {n: plan.key(n) for n in plan.steps}  # a figure's grouping, in no key
    for change, message in (({**veto, "train": "bc", "steps": 2, "start": None}, "field 'policy_config' is for an eval row"),
                            ({**veto, "policy_config": {"dropout": [0.3]}}, "field 'policy_config' must map config field names"),
                            ({**veto, "series": " "}, "field 'series' must be a non-empty name")):  # fmt: skip
        path.write_text(json.dumps({**data, "rows": [data["rows"][0], change]}))
        with pytest.raises(AODInputError, match="pc.json: row 'BC, dropout 0.3': " + message):
            load_plan_file(path)
    for memory in (False, True):
        agent, _ = make_eval_agent(str(bc_checkpoint), memory=memory)
        configure_policy(agent, {"dropout": 0.3}, "ckpt")
        assert getattr(agent, "inner", agent).policy.config.dropout == 0.3
    with pytest.raises(AODInputError, match="ckpt: policy_config field 'no_such' is not a field of aod_bc's config"):
        configure_policy(agent, {"no_such": 1}, "ckpt")
    with pytest.raises(AODInputError, match=r"ckpt: policy_config field dropout must be"):
        configure_policy(agent, {"dropout": 1.0}, "ckpt")


def test_an_average_row_averages_its_bc_rows_checkpoints_and_is_evaluated_like_a_policy(tmp_path: Path) -> None:
    """`train: average`: one step after the bc row's training that writes the mean of its checkpoints from
    `from_step` on (`policies.averaging`) as the row's saved policy; the row's evaluations read that folder,
    and rows may start from it as from a bc row."""
    data = json.loads(Path(load_plan_file("tiny_study").source).read_text())
    bc = {"row": "BC long", "train": "bc", "steps": 3000, "batch_size": 16}
    avg = {"row": "BC long, averaged", "train": "average", "start": "BC long", "from_step": 2000}
    behind = {"row": "averaged + memory", "train": "eval", "start": "BC long, averaged", "memory": True, "mode": "lifelong"}
    path = tmp_path / "avg.json"
    data["reference"] = "BC long"
    path.write_text(json.dumps({**data, "rows": [bc, avg, behind]}))
    plan = build_study_plan(tmp_path / "out", load_plan_file(path), [0])
    step = plan.steps["seed0/BC_long__averaged"]
    assert step.deps == ["seed0/BC_long"] and step.settings["from_step"] == 2000 and step.settings["every"] == 1000
    dest = tmp_path / "out" / "seed0" / "BC_long__averaged" / "pretrained_model"
    assert step.fn.args == (tmp_path / "out" / "seed0" / "BC_long", 2000, dest) and list(step.products) == [dest / "model.safetensors"]
    for part in ("train", "ke", "ue"):
        ev = plan.steps[f"seed0/eval/BC_long__averaged/{part}"]
        assert ev.deps == ["seed0/BC_long__averaged"] and ev.fn.args[2] == str(dest)
    assert plan.steps["seed0/eval/averaged___memory/ke"].deps == ["seed0/BC_long__averaged"]
    for change, message in (
        ({**avg, "from_step": 1500}, r"field 'from_step' must be a multiple of 1000 .* below the 3000 steps of row 'BC long', got 1500"),
        ({**avg, "from_step": 3000}, r"field 'from_step' must be a multiple of 1000"),
        ({**avg, "from_step": None}, r"field 'from_step' must be a multiple of 1000"),
        ({**avg, "start": "nowhere"}, r"field 'start' must name a bc row above it"),
        ({**bc, "row": "x", "from_step": 1000}, r"'x': field 'from_step' is for an average row"),
    ):
        path.write_text(json.dumps({**data, "rows": [bc, change]}))
        with pytest.raises(AODInputError, match="avg.json: row .*" + message):
            load_plan_file(path)


def test_average_weights_step_writes_the_mean_of_the_checkpoints_from_a_step(bc_checkpoint: Path, tmp_path: Path) -> None:
    from safetensors.torch import load_file, save_file

    from aod_lerobot.reproduce.steps import average_weights

    run = tmp_path / "run"
    for step, shift in ((1000, 0.0), (2000, 1.0), (3000, 3.0)):
        d = run / "checkpoints" / f"{step:06d}" / "pretrained_model"
        shutil.copytree(bc_checkpoint, d)
        state = load_file(str(d / "model.safetensors"))
        save_file({k: v + shift if v.is_floating_point() else v for k, v in state.items()}, str(d / "model.safetensors"), metadata={"format": "pt"})
    dest = tmp_path / "out" / "seed0" / "avg" / "pretrained_model"
    assert average_weights(run, 2000, dest) == {"checkpoints": [2000, 3000], "policy": "avg/pretrained_model"}
    base, got = load_file(str(bc_checkpoint / "model.safetensors")), load_file(str(dest / "model.safetensors"))
    assert all(torch.allclose(got[k], base[k] + 2.0) for k in base if base[k].is_floating_point())
    average_weights(run, 1000, dest)  # a rerun replaces the product
    got = load_file(str(dest / "model.safetensors"))
    assert all(torch.allclose(got[k], base[k] + 4.0 / 3, atol=1e-5) for k in base if base[k].is_floating_point())


def test_a_study_row_on_the_classifier_trunk_waits_for_the_studys_classifier(tmp_path: Path) -> None:
    """`{classifier}` in a bc row's flags: the study trains its instance classifier once (`classifier_steps`),
    the row depends on it and names its folder; a study that names it without `classifier_steps`, or in a row
    that is not bc, is refused."""
    data = json.loads(Path(load_plan_file("tiny_study").source).read_text())
    data.pop("classifier_steps")  # the tiny study's own, for its drl rows
    trunk = ["--policy.encoder=classifier", "--policy.pretrained_backbone_weights={classifier}", "--policy.freeze_backbone=true"]
    data["rows"] = [data["rows"][0], {"row": "BC on the classifier", "train": "bc", "steps": 5, "flags": trunk}]
    path = tmp_path / "trunk.json"
    path.write_text(json.dumps(data))
    with pytest.raises(AODInputError, match=r"trunk.json: row 'BC on the classifier' names \{classifier\}.*'classifier_steps'"):
        load_plan_file(path)
    path.write_text(json.dumps({**data, "classifier_steps": 7}))
    plan = build_study_plan(tmp_path / "out", load_plan_file(path), [0])
    assert plan.steps["classifier"].settings == {"steps": 7} and plan.steps["classifier"].deps == ["scenes"]
    row = plan.steps["seed0/BC_on_the_classifier"]
    assert "classifier" in row.deps and f"--policy.pretrained_backbone_weights={tmp_path / 'out' / 'classifier'}" in row.fn.args[6]
    assert "classifier" not in plan.steps["seed0/BC"].deps
    path.write_text(json.dumps({**data, "classifier_steps": 7, "rows": data["rows"][:1]}))
    assert "classifier" not in build_study_plan(tmp_path / "out2", load_plan_file(path), [0]).steps
    # Only a bc row's flags have it replaced: a dagger row naming it would hand the literal to its trainer.
    dagger = {"row": "DAgger", "train": "dagger", "start": data["rows"][0]["row"], "steps": 2, "flags": ["--policy.path={classifier}"]}
    path.write_text(json.dumps({**data, "classifier_steps": 7, "rows": [data["rows"][0], dagger]}))
    with pytest.raises(AODInputError, match=r"trunk.json: row 'DAgger': \{classifier\} in field 'flags' is for a bc row"):
        load_plan_file(path)


def _cut_back(run: Path, step: int) -> None:
    """`run` as a kill right after its checkpoint of `step` leaves it: later checkpoints gone, `last` at `step`."""
    ckpts = run / "checkpoints"
    for d in ckpts.iterdir():
        if d.name != "last" and int(d.name) > step:
            shutil.rmtree(d)
    (ckpts / "last").unlink()
    (ckpts / "last").symlink_to(next(d.name for d in ckpts.iterdir() if d.name != "last" and int(d.name) == step))


def test_an_interrupted_training_step_goes_on_from_its_last_checkpoint(bc_dataset: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A plan's lerobot-train step saves every RESUME_EVERY steps; run again after an interruption it resumes
    from the last checkpoint, and never from a checkpoint that other settings made. lerobot's resume is
    sample-exact, so a policy without random ops ends with the uninterrupted run's weights bit for bit (with
    dropout it would not: the resumed dataloader draws its base seed after the RNG state is restored)."""
    from safetensors.torch import load_file

    from aod_lerobot.reproduce import steps

    monkeypatch.setattr(steps, "RESUME_EVERY", 2)
    flags = ["--policy.use_cmg_feature=false", "--num_workers=0", "--policy.dropout=0"]
    whole = steps.lerobot_train("aod_bc", bc_dataset, tmp_path / "whole", 4, 8, 0, flags)
    assert "resumed_from" not in whole
    run = tmp_path / "cut"
    steps.lerobot_train("aod_bc", bc_dataset, run, 4, 8, 0, flags)
    _cut_back(run, 2)
    assert steps.lerobot_train("aod_bc", bc_dataset, run, 4, 8, 0, flags)["resumed_from"] == 2
    got, want = load_file(run / steps.WEIGHTS), load_file(tmp_path / "whole" / steps.WEIGHTS)
    assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want)
    assert "resumed: lerobot-train" in (tmp_path / "cut.log").read_text()
    _cut_back(run, 2)  # another seed is another training: it starts afresh
    assert "resumed_from" not in steps.lerobot_train("aod_bc", bc_dataset, run, 4, 8, 1, flags)


def test_an_interrupted_aod_train_step_goes_on_from_its_last_checkpoint(bc_checkpoint: Path, synth_root: Path, tmp_path: Path) -> None:
    """The same for a plan's `aod train` step (here DAgger, whose resume is exact): it saves at each
    validation and an interrupted one goes on from the last."""
    from types import SimpleNamespace

    from safetensors.torch import load_file

    from aod_lerobot.reproduce import steps

    out = tmp_path / "out"
    (out / "scenes").mkdir(parents=True)
    (out / "scenes" / "Home_001_1").symlink_to(synth_root / "Home_001_1")  # the tiny split's train scan
    p = SimpleNamespace(split="tiny", resolution=(80, 45), val_tasks_per_scene=1)
    flags = [f"--policy.path={bc_checkpoint}", f"--feature_cache_dir={tmp_path / 'cache'}", "--collector.num_envs=8", "--collector.frames_per_batch=64",
             "--dagger.updates_per_iteration=5", "--dagger.batch_size=16"]  # fmt: skip
    run = out / "seed0" / "dagger"
    assert "resumed_from" not in steps.aod_train(out, p, "dagger", flags, run, 3, 0)
    want = load_file(run / steps.WEIGHTS)
    _cut_back(run, 2)
    again = steps.aod_train(out, p, "dagger", flags, run, 3, 0)
    assert again["resumed_from"] == 2 and json.loads((run / "checkpoints" / "last" / "training_state" / "training_step.json").read_text())["step"] == 3
    got = load_file(run / steps.WEIGHTS)
    for k in want:
        torch.testing.assert_close(got[k], want[k], msg=k)
    assert [v[0] for v in again["val_sr"]] == [0, 1, 2, 3]  # the curve goes on where the interrupted run's stopped
    seconds = [v[2] for v in again["val_sr"]]
    assert seconds == sorted(seconds) and seconds[3] > seconds[2] > 0  # and so does its clock (Fig. 7 against wall time)


def test_the_scaling_figure_reads_each_studys_kept_seeds(tmp_path: Path) -> None:
    """`aod reproduce --scaling`: one point per study and row, from the seeds whose every part has a current
    record (a seed half evaluated, or a record of other settings, is left out), fewest homes first; a series
    whose studies do not share a split, or one without `train_homes`, is refused naming the file and field, and
    so is a line with two points at one number of homes."""
    from aod_lerobot.cli import main
    from aod_lerobot.reproduce.scaling import drawn_series, load_series, write_scaling_report

    config = Path(__file__).resolve().parents[1] / "configs" / "reproduce"
    files = {}
    for homes, name in ((16, "scale_b"), (4, "scale_a")):
        data = {**json.loads((config / f"many_homes_{homes}.json").read_text()), "profile": name}
        files[homes] = tmp_path / f"{name}.json"
        files[homes].write_text(json.dumps(data))
    kept = tmp_path / "kept"
    srs = {4: {0: (0.9, 0.8, 0.6), 1: (0.8, 0.7, 0.5), 2: (0.85, 0.75, 0.7)}, 16: {0: (0.95, 0.85, 0.8), 1: (0.9, 0.8, 0.7)}}
    for homes, by_seed in srs.items():
        study = load_plan_file(files[homes])
        plan = build_study_plan(tmp_path / "work", study, [0, 1, 2], keep=kept / study.profile)
        row = "BC with depth"
        for seed, values in by_seed.items():
            for part, sr in zip(("train", "ke", "ue"), values, strict=True):
                plan.finish(f"seed{seed}/eval/{slug(row)}/{part}", {"sr": sr}, 1.0)
        if homes == 4:  # the 4-home point of the 16-home row's recipe: one line of the figure, whatever each study calls it
            for part, sr in zip(("train", "ke", "ue"), (0.93, 0.81, 0.71), strict=True):
                plan.finish(f"seed0/eval/{slug('BC with depth, 8,000 steps')}/{part}", {"sr": sr}, 1.0)
        if homes == 16:
            plan.finish(f"seed2/eval/{slug(row)}/train", {"sr": 0.1}, 1.0)  # seed 2 half evaluated: left out
            plan.finish(f"seed2/eval/{slug(row)}/ke", {"sr": 0.1}, 1.0)
            stale = plan.marker(f"seed1/eval/{slug(row)}/ue")
            record = json.loads(stale.read_text())
            stale.write_text(json.dumps({**record, "key": "0" * 16}))  # made with other settings: seed 1 is left out
            srs[16].pop(1)
    keep = tmp_path / "scaling"
    report = write_scaling_report(keep, [str(files[16]), str(files[4])], kept_root=kept, command="aod reproduce --scaling")
    points = json.loads((keep / "scaling.json").read_text())["points"]
    assert [(p["train_homes"], p["row"], sorted(p["seeds"])) for p in points] == [
        (4, "BC with depth", ["0", "1", "2"]), (4, "BC with depth, 8,000 steps", ["0"]), (16, "BC with depth", ["0"])]  # fmt: skip
    assert points[0]["mean"]["ue"] == pytest.approx(0.6) and points[0]["std"]["ue"] == pytest.approx(0.1)
    assert points[2]["mean"] == {"train": 0.95, "ke": 0.85, "ue": 0.8} and points[2]["std"]["ue"] is None
    assert points[1]["series"] == points[2]["series"] == "BC with depth, long training" and points[0]["series"] == "BC with depth"
    assert drawn_series(points) == ["BC with depth, long training"]  # a lone point is not a line
    assert drawn_series(points[:1]) == ["BC with depth"]  # unless no line has two
    text = report.read_text()
    assert "| 4 | BC with depth | - | 3 | 0.850 ± 0.050 | 0.750 ± 0.050 | 0.600 ± 0.100 | 0.250 | 2,000 steps | 2,000 |" in text
    assert "| 16 | BC with depth | BC with depth, long training | 1 | 0.950 | 0.850 | 0.800 | 0.150 | 8,000 steps | 8,000 |" in text
    assert (keep / "figures" / "scaling.png").is_file() and str(tmp_path) not in text

    with pytest.raises(AODInputError, match=r"bc_levers.json: field 'train_homes' is needed"):
        load_series(["bc_levers", str(files[4])])
    other = {**json.loads(files[4].read_text()), "profile": "scale_c", "split": "synthetic"}
    (tmp_path / "scale_c.json").write_text(json.dumps(other))
    with pytest.raises(AODInputError, match=r"scale_c.json: field 'split' is 'synthetic'.*a scaling series shares its test scans"):
        load_series([str(files[4]), str(tmp_path / "scale_c.json")])
    with pytest.raises(AODInputError, match=r"scale_a.json: row 'BC' draws line 'BC' at 4 train homes, as .*scale_a.json does"):
        load_series([str(files[4]), str(files[4])])
    # A second study on 4 homes is a point of the figure where its lines are its own (a GAIL-AOD study's BC).
    gated = {**json.loads(files[4].read_text()), "profile": "scale_d", "reference": "gated",
             "rows": [{"row": "gated", "train": "bc", "steps": 10, "series": "the gated BC"}]}  # fmt: skip
    (tmp_path / "scale_d.json").write_text(json.dumps(gated))
    assert [s.profile for s in load_series([str(files[16]), str(tmp_path / "scale_d.json"), str(files[4])])] == ["scale_d", "scale_a", "scale_b"]
    (tmp_path / "scale_d.json").write_text(json.dumps({**gated, "rows": [{**gated["rows"][0], "series": "BC with depth, long training"}]}))
    with pytest.raises(AODInputError, match=r"scale_d.json: row 'gated' draws line 'BC with depth, long training' at 4 train homes"):
        load_series([str(files[4]), str(tmp_path / "scale_d.json")])
    assert main(["reproduce", "--scaling", str(files[4]), "bc_levers"]) == 2  # the CLI's one-line refusal


def test_the_papers_orderings_are_judged_on_every_task_where_both_rows_have_it() -> None:
    from types import SimpleNamespace

    from aod_lerobot.reproduce.report import Results, _claims

    def ev(sr: float) -> dict:
        return {"sr": sr}

    # At 50 tasks per scan Ours ties GAIL-AOD; on every task it is above on both seeds. BC-G has no every-task runs.
    r = {}
    for s in (0, 1):
        for part in ("ke", "ue"):
            r[f"seed{s}/eval/GAIL-AOD/{part}"] = r[f"seed{s}/eval/Ours/{part}"] = ev(0.70)
            r[f"seed{s}/eval/GAIL-AOD/{part}_all"], r[f"seed{s}/eval/Ours/{part}_all"] = ev(0.72 + 0.01 * s), ev(0.76 + 0.01 * s)
            r[f"seed{s}/eval/BC/{part}"], r[f"seed{s}/eval/BC/{part}_all"] = ev(0.60), ev(0.65)
            r[f"seed{s}/eval/BC-G/{part}"] = ev(0.62)
    claims = {text: (holds, numbers) for text, holds, numbers in _claims(Results(SimpleNamespace(results=r), [0, 1]))}
    holds, numbers = claims["Ours (+ CMG) > GAIL-AOD"]
    assert holds and numbers.startswith("every task: Ours 0.765 ± 0.007 vs GAIL-AOD 0.725 ± 0.007") and numbers.endswith("outside the spread")
    holds, numbers = claims["BC-G > BC"]  # BC-G lacks every task: both rows on the table of 50 tasks per scan
    assert holds and numbers.startswith("BC-G 0.620 ± 0.000 vs BC 0.600 ± 0.000")


def test_a_second_run_on_the_same_work_folder_stops_before_any_work(tmp_path: Path) -> None:
    from aod_lerobot.reproduce.run import work_folder_lock

    out = tmp_path / "work"
    out.mkdir()
    with work_folder_lock(out):  # a first run holds the folder
        with pytest.raises(AODInputError, match=r"another `aod reproduce` \(pid \d+\) is using this work folder"):
            run_reproduce(out, load_profile("tiny"), [0], keep=tmp_path / "keep", progress=False)
        assert sorted(p.name for p in out.iterdir()) == [".reproduce.lock"]  # nothing rendered, nothing written
    with work_folder_lock(out):  # released when the first run ends
        pass
