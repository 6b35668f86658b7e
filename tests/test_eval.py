from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from aod_lerobot.eval import make_agent, metrics, run_long_term, write_results
from aod_lerobot.eval.harness import TaskResult


def test_metrics_follow_eqs_8_to_10() -> None:
    rs = [
        TaskResult("s", 0, "a", "t", True, "", 4, 0.4),
        TaskResult("s", 1, "a", "t", True, "", 6, 0.2),
        TaskResult("s", 2, "a", "t", False, "collision", 2, 5.0),
    ]
    m = metrics(rs)
    assert m["sr"] == pytest.approx(2 / 3)
    assert m["apl"] == pytest.approx(5.0)
    assert m["adt"] == pytest.approx(0.6 / 10)  # failed tasks do not count
    assert m["failures"] == {"collision": 1} and m["successes"] == 2 and m["tasks"] == 3
    assert m["path_length_bins"]["1-5"] == 1 and m["path_length_bins"]["6-10"] == 1


def test_expert_succeeds_on_every_split(synth_root: Path, tmp_path: Path) -> None:
    for part, scan in (("ke", "Home_001_2"), ("ue", "Home_002_1")):
        summary, results = run_long_term(make_agent("expert"), [synth_root / scan], tasks_per_scene=25, seed=1, progress=False)
        assert summary["sr"] == 1.0 and summary["tasks"] == 25, part
        # Every run ends with `done`, which does not move; the path length counts it.
        assert all(r.path_length == len(r.path) - 1 and r.path[-1] == r.path[-2] for r in results)
        write_results(tmp_path / part, summary, results)
        saved = json.loads((tmp_path / part / "results.json").read_text())
        assert {"sr", "apl", "adt", "tasks", "successes", "per_scan"} <= set(saved)
        assert (tmp_path / part / "path_lengths.png").stat().st_size > 5000
        assert "| **all** | 25 | 1.000 |" in (tmp_path / part / "results.md").read_text()


def test_baselines_are_far_below_expert_and_sequences_are_fixed(synth_root: Path) -> None:
    scans = [synth_root / "Home_002_1"]
    rnd, r1 = run_long_term(make_agent("random", seed=3), scans, tasks_per_scene=30, seed=2, progress=False)
    _, r2 = run_long_term(make_agent("random", seed=3), scans, tasks_per_scene=30, seed=2, progress=False)
    fwd, r3 = run_long_term(make_agent("forward"), scans, tasks_per_scene=30, seed=2, progress=False)
    assert [r.path for r in r1] == [r.path for r in r2]  # same seeds, same runs
    assert [(r.start, r.target) for r in r1] == [(r.start, r.target) for r in r3]  # same task sequence for every policy
    assert rnd["sr"] < 0.5 and fwd["sr"] < 0.5
    assert math.isnan(fwd["apl"]) or fwd["apl"] >= 1


def test_a_task_succeeds_only_on_done_in_view_within_the_goal_distance(synth_root: Path, tmp_path: Path) -> None:
    """Each task `aod eval` records, against its own end state: `done` far from the target (or without it
    in view) is a failure, whatever the rest of the run; SR counts exactly the successes."""
    from collections import Counter

    from aod_lerobot.avdb import load_scene
    from aod_lerobot.avdb.tasks import SceneTasks
    from aod_lerobot.cli import main

    scan = synth_root / "Home_001_2"
    assert main(["eval", "--policy", "random", "--scenes", str(scan), "--tasks-per-scene", "80", "--seed", "1", "--out", str(tmp_path)]) == 0
    scene = load_scene(scan)
    tasks = SceneTasks(scene)
    rows = [json.loads(line) for line in (tmp_path / "tasks.jsonl").read_text().splitlines()]
    ends = Counter()
    for r in rows:
        t, end = tasks.target(r["target"]), scene.index[r["path"][-1]]
        reached = r["actions"][-1] == "done" and bool(t.in_view[end]) and float(t.distance[end]) <= 1.0
        assert r["success"] == reached, r
        ends[(r["actions"][-1] == "done", reached)] += 1
    assert ends[(True, False)] >= 3, ends  # the run holds `done`s said too far away, each a failure
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["successes"] == sum(r["success"] for r in rows) and saved["sr"] == pytest.approx(saved["successes"] / len(rows))
    assert saved["failures"].get("done_too_far", 0) + saved["failures"].get("done_without_target", 0) == ends[(True, False)]


def test_decision_time_excludes_the_env_step(synth_root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import time

    from aod_lerobot.envs.aod_env import AODEnv

    step = AODEnv.step

    def slow_step(self, action):  # noqa: ANN001, ANN202
        time.sleep(0.02)
        return step(self, action)

    monkeypatch.setattr(AODEnv, "step", slow_step)
    fast, _ = run_long_term(make_agent("expert"), [synth_root / "Home_002_1"], tasks_per_scene=4, progress=False)
    assert fast["adt"] < 0.005  # 20 ms per env step are not the agent's decision time

    class Slow:
        name = "slow"
        inner = make_agent("expert")

        def reset_scan(self, env) -> None:  # noqa: ANN001
            self.inner.reset_scan(env)

        def reset_task(self, env) -> None:  # noqa: ANN001
            pass

        def act(self, obs, env) -> int:  # noqa: ANN001
            time.sleep(0.01)
            return self.inner.act(obs, env)

    slow, _ = run_long_term(Slow(), [synth_root / "Home_002_1"], tasks_per_scene=4, progress=False)
    assert 0.01 <= slow["adt"] < 0.02


def test_per_scan_streams_are_distinct() -> None:
    from aod_lerobot.avdb.names import scan_seed

    names = [f"Home_{h:03d}_{s}" for h in range(1, 20) for s in (1, 2, 3)]
    assert len({scan_seed(n) for n in names}) == len(names)
    assert scan_seed("Home_001_2") != scan_seed("Home_002_1") and scan_seed("Home_005_2") != scan_seed("Home_006_1")
    assert scan_seed("Home_001_2") == scan_seed("Home_001_2")


def test_spl_all_tasks_and_branch_share(synth_root: Path) -> None:
    from aod_lerobot.eval.harness import TaskResult, spl

    assert spl(TaskResult("s", 0, "a", "t", True, "", 8, 0.1, optimal_length=4)) == pytest.approx(0.5)
    assert spl(TaskResult("s", 0, "a", "t", True, "", 3, 0.1, optimal_length=4)) == pytest.approx(1.0)
    assert spl(TaskResult("s", 0, "a", "t", False, "collision", 2, 0.1, optimal_length=4)) == 0.0
    scans = [synth_root / "Home_002_1"]
    expert, results = run_long_term(make_agent("expert"), scans, tasks_per_scene="all", seed=4, progress=False)
    from aod_lerobot.envs import AODEnv

    env = AODEnv(scans)
    env.reset(seed=0)
    assert expert["tasks"] == len(env.task_list) == len({(r.start, r.target) for r in results})
    assert expert["sr"] == 1.0 and expert["spl"] == pytest.approx(1.0)
    assert expert["branch_share"] == {"map": 0.0, "plan": 0.0, "memory": 0.0, "veto": 0.0, "policy": 1.0}
    rnd, _ = run_long_term(make_agent("random", seed=1), scans, tasks_per_scene=30, seed=4, progress=False)
    assert rnd["spl"] <= rnd["sr"]


def test_cli_eval(synth_root: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from aod_lerobot.cli import main

    assert main(["eval", "--policy", "expert", "--scenes", str(synth_root / "Home_001_2"), "--tasks-per-scene", "5", "--out", str(tmp_path)]) == 0
    assert "| **all** | 5 | 1.000 |" in capsys.readouterr().out
    assert json.loads((tmp_path / "results.json").read_text())["successes"] == 5


def test_cli_eval_with_cmg_and_memory_dir(synth_root: Path, tmp_path: Path) -> None:
    from aod_lerobot.cli import main

    args = ["eval", "--policy", "expert", "--scenes", str(synth_root / "Home_002_1"), "--tasks-per-scene", "30", "--cmg", "--u-th", "0.6"]
    assert main([*args, "--n-step", "2", "--memory-dir", str(tmp_path / "mem"), "--out", str(tmp_path / "run")]) == 0
    saved = json.loads((tmp_path / "run" / "results.json").read_text())
    assert saved["policy"] == "expert+cmg" and saved["sr"] == 1.0
    assert 0 < saved["memory_share"] < 1 and len(saved["memory_hit_rate_by_task_index"]) == 30
    assert (tmp_path / "run" / "memory_hit_rate.png").is_file()
    assert (tmp_path / "mem" / "Home_002_1.cmg.json").is_file()


def test_episode_viewer_draws_a_run(synth_root: Path, tmp_path: Path) -> None:
    from PIL import Image

    from aod_lerobot.cli import main
    from aod_lerobot.errors import AODInputError
    from aod_lerobot.eval.viewer import show_episode

    run = tmp_path / "run"
    assert main(["eval", "--policy", "random", "--scenes", str(synth_root / "Home_002_1"), "--tasks-per-scene", "4", "--out", str(run)]) == 0
    rec = json.loads((run / "tasks.jsonl").read_text().splitlines()[2])
    assert len(rec["actions"]) == len(rec["branches"]) == len(rec["path"]) - 1
    assert main(["show", "episode", "--tasks", str(run / "tasks.jsonl"), "--index", "2", "--out", str(tmp_path / "ep.png")]) == 0
    assert Image.open(tmp_path / "ep.png").size[0] > 800
    gif = show_episode(run / "tasks.jsonl", 2, tmp_path / "ep.gif", scenes=synth_root)  # the scans found by name under a root
    assert Image.open(gif).n_frames == len(rec["path"])
    with pytest.raises(AODInputError, match="has 4 tasks"):
        show_episode(run / "tasks.jsonl", 4, tmp_path / "x.png")
    with pytest.raises(AODInputError, match="'Home_002_1' is not found"):
        show_episode(run / "tasks.jsonl", 0, tmp_path / "x.png", scenes=synth_root / "Home_001_1")
    lines = (run / "tasks.jsonl").read_text().splitlines()
    (run / "tasks.jsonl").write_text("\n".join([lines[0], json.dumps({k: v for k, v in json.loads(lines[1]).items() if k != "path"})]))
    with pytest.raises(AODInputError, match="line 2: lacks the field"):
        show_episode(run / "tasks.jsonl", 1, tmp_path / "x.png")


@pytest.mark.parametrize("which", ["12x30", "8x45"])
def test_the_failure_analysis_accounts_for_every_task(which: str, synth_root: Path, synth_root8: Path, bc_checkpoint: Path) -> None:
    """failure_geometry counts every task once and every target_lost once; the policy measures run on a
    trained aod_bc and stay within their ranges; the exact expert's forward share falls at the image edge.
    On a 12 x 30 degree scan and on an 8 x 45 degree untextured one (diagonal moves): the measures read the
    scan's boxes and its exact expert, nothing of our generator's geometry."""
    from aod_lerobot.eval.agents import LeRobotAgent
    from aod_lerobot.eval.analysis import action_probability_by_box, decision_accuracy, failure_geometry

    scan = synth_root / "Home_002_1" if which == "12x30" else synth_root8 / "Home_003_1"
    summary, results = run_long_term(make_agent("random", 0), [scan], tasks_per_scene=40, seed=0, resolution=(80, 45), progress=False)
    geo = failure_geometry(results, [scan])
    assert sum(c["tasks"] for c in geo["start_box"].values()) == 40 == sum(c["tasks"] for c in geo["optimal_length"].values())
    lost = summary["failures"].get("target_lost", 0)
    assert lost > 0  # a random walk loses the target: the count below is not vacuous
    assert sum(geo["target_lost"]["by_action"].values()) == lost == sum(geo["target_lost"]["by_box_before"].values())
    assert sum(c["sr"] * c["tasks"] for c in geo["start_box"].values()) == pytest.approx(summary["successes"])
    assert sum(n for n, _ in geo["by_length"].values()) == 40 and sum(ok for _, ok in geo["by_length"].values()) == summary["successes"]
    # Every decision in one hazard cell (the target is in view before each), every fatal one counted once.
    moves, dones = geo["move_hazard"], geo["done_hazard"]
    assert sum(n for n, _ in moves.values()) + dones[0] == sum(len(r.actions) for r in results)
    fatal = sum(summary["failures"].get(k, 0) for k in ("target_lost", "collision", "done_too_far"))
    assert sum(f for _, f in moves.values()) + dones[1] == fatal and dones[1] == summary["failures"].get("done_too_far", 0)
    agent = LeRobotAgent(bc_checkpoint)
    by_box = action_probability_by_box(agent, [scan], n_states=60)
    assert sum(b["states"] for b in by_box.values()) == 60 and all(0 <= b["policy"] <= 1 and 0 <= b["expert"] <= 1 for b in by_box.values())
    bins = list(by_box.values())
    assert bins[0]["expert"] > bins[-1]["expert"]  # forward keeps a centred target in view more often than one at the edge
    acc = decision_accuracy(agent, [scan], n_states=30)
    assert acc["move"]["states"] == 30 and acc["done"]["states"] > 0 and all(0 <= v["accuracy"] <= 1 for v in acc.values())


def test_decision_reliability_recovers_the_per_decision_survival_of_simulated_tasks() -> None:
    """Tasks of lengths 1-14 whose every decision survives with probability 0.93: the fit returns ~0.93 (not the
    SR, not SR to the mean length's root), and the reliability a goal needs inverts the model on the same lengths."""
    import numpy as np

    from aod_lerobot.eval.analysis import decision_reliability, reliability_needed

    rng = np.random.default_rng(0)
    by_length = {}
    for L in range(1, 15):
        n = 3000 // L
        by_length[str(L)] = [n, int((rng.random((n, L)) < 0.93).all(axis=1).sum())]
    p = decision_reliability(by_length)
    assert p == pytest.approx(0.93, abs=0.004)
    sr = sum(ok for _, ok in by_length.values()) / sum(n for n, _ in by_length.values())
    assert p > sr  # a per-decision number, not the task's
    need = reliability_needed(by_length, 0.85)
    assert sum(n * need ** int(L) for L, (n, _) in by_length.items()) / sum(n for n, _ in by_length.values()) == pytest.approx(0.85, abs=1e-6)
    assert need > p  # 0.85 is above this SR
    assert decision_reliability({"3": [5, 5]}) == 1.0 and decision_reliability({"3": [5, 0]}) == 0.0 and decision_reliability({}) is None


def test_seed_agreement_counts_the_tasks_each_number_of_seeds_fails() -> None:
    from aod_lerobot.eval.analysis import seed_agreement

    a = seed_agreement([{"A": "1100", "B": "0"}, {"A": "1010", "B": "0"}])
    assert a["tasks"] == 5 and a["seeds"] == 2
    assert a["failed_by"] == {0: 0.2, 1: 0.4, 2: 0.4}
    assert a["sr_per_seed"] == [0.4, 0.4]
    assert abs(a["failed_by_all_if_independent"] - 0.36) < 1e-12 and a["failed_by_all_if_shared"] == 0.6
    assert a["majority_sr"] == 0.2 and a["any_success"] == 0.6  # of two seeds, a majority is both
    with pytest.raises(ValueError, match="other scans or sequence lengths"):
        seed_agreement([{"A": "11"}, {"A": "1"}])
    with pytest.raises(ValueError, match="at least two seeds"):
        seed_agreement([{"A": "1"}])


def test_in_task_order_undoes_the_task_seeds_shuffle() -> None:
    from aod_lerobot.eval.harness import in_task_order, sequence_order

    outcomes = "0110100111"  # per task of the scan's list
    for seed in (0, 1, 7):
        order = sequence_order(len(outcomes), "Home_001_2", "all", seed)
        ran = "".join(outcomes[t] for t in order)  # as a run with this task seed records them
        assert in_task_order(ran, "Home_001_2", seed) == outcomes
    assert sequence_order(10, "Home_001_2", "all", 0).tolist() != sequence_order(10, "Home_001_2", "all", 1).tolist()
