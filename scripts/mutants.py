"""Test strength: remove one learner mechanism at a time and check that the suite notices.

    .venv/bin/python scripts/mutants.py [--only NAME ...] [--list]

Each mutant is one textual change to a source file (it must match exactly once, so a refactor that
moves the code makes the mutant fail loudly instead of passing silently), applied to a copy of the
repository; the tests named beside it run on that copy (PYTHONPATH puts the copy ahead of the editable
install). A mutant is killed when those tests run and fail (pytest exit 1; a collection error is
reported as broken, not killed). Prints one line per mutant and the count; exit 1 when any is not killed.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GAIL_RUN = "tests/test_reliability.py::test_a_real_adversarial_run_trains_d_warms_the_critic_and_logs_every_gauge"
DQN_WIRING = "tests/test_reliability.py::test_dqn_wiring_double_q_prioritized_replay_and_dueling"
STEP_KEYS = "tests/test_reproduce.py::test_step_keys_move_with_every_setting_that_changes_a_steps_output"
PLAN_KEEPS = "tests/test_reproduce.py::test_plan_keeps_records_apart_from_files_and_rebuilds_only_what_a_new_step_reads"

# name -> (file, text, replacement, tests that must fail)
MUTANTS: dict[str, tuple[str, str, str, list[str]]] = {
    "GAIL update never steps the discriminator": (
        "aod_lerobot/rl/gail.py",
        'out.update(d_data.step(d_loss, optimizers["discriminator"], p_obs, p_act, cfg.gail.discriminator_batch_size))',
        "pass",
        [GAIL_RUN],
    ),
    "GAE at gamma = 1": (
        "aod_lerobot/rl/gail.py",
        "GAE(gamma=cfg.a2c.gamma,",
        "GAE(gamma=1.0,",
        ["tests/test_reliability.py::test_gae_discounts_at_the_configs_gamma"],
    ),
    "critic warm-up ignored": ("aod_lerobot/rl/gail.py", "warming = step <= cfg.a2c.critic_warmup", "warming = False", [GAIL_RUN]),
    "absorbing-state offset dropped": (
        "aod_lerobot/rl/gail.py",
        "return r + terminated.to(r.dtype) * gamma * r_abs / (1 - gamma)",
        "return r",
        ["tests/test_policy_gail.py::test_imitation_reward_has_no_per_step_offset"],
    ),
    "DQN: plain max instead of double Q": ("aod_lerobot/rl/dqn.py", "double_dqn=policy.config.double_dqn", "double_dqn=False", [DQN_WIRING]),
    "DQN: dueling head off in the policy": (
        "aod_lerobot/policies/aod_dqn/modeling_aod_dqn.py",
        "config.hidden_dim, config.n_actions, config.dueling)",
        "config.hidden_dim, config.n_actions, False)",
        [DQN_WIRING],
    ),
    "DQN: uniform instead of prioritized replay": (
        "aod_lerobot/rl/dqn.py",
        "sampler = ProportionalPrioritizedSampler(d.buffer_size, alpha=d.prioritized_alpha, beta=d.prioritized_beta)",
        "from torchrl.data import RandomSampler; sampler = RandomSampler()",
        [DQN_WIRING],
    ),
    "reproduce: a finished step whose files are missing is not rebuilt": (
        "aod_lerobot/reproduce/plan.py",
        "if dep not in need and not all(p.exists() for p in self.steps[dep].products):",
        "if False:",
        [PLAN_KEEPS],
    ),
    "reproduce: --rerun does not reach the steps that read a forced step": (
        "aod_lerobot/reproduce/plan.py",
        " or any(d in forced for d in step.deps):",
        ":",
        [PLAN_KEEPS],
    ),
    "reproduce: GAIL step keys drop gail_lstm": ("aod_lerobot/reproduce/pipeline.py", '"lstm": p.gail_lstm, ', "", [STEP_KEYS]),
    "reproduce: training keys drop val_tasks_per_scene": (
        "aod_lerobot/reproduce/pipeline.py",
        'train_run = {"val_tasks": p.val_tasks_per_scene, "seed": seed}',
        'train_run = {"seed": seed}',
        [STEP_KEYS],
    ),
    "reproduce: DRL keys drop the resolution": (
        "aod_lerobot/reproduce/pipeline.py",
        'plan.add(f"seed{seed}/drl/{method}", {"frames": p.drl_frames, **res, **train_run}',
        'plan.add(f"seed{seed}/drl/{method}", {"frames": p.drl_frames, **train_run}',
        [STEP_KEYS],
    ),
    "batched env: collisions not terminal": (
        "aod_lerobot/envs/batched.py",
        "terminated = is_done | collision | lost",
        "terminated = is_done | lost",
        ["tests/test_batched_env.py"],
    ),
    "CMG: another home's memory carried (view check off)": (
        "aod_lerobot/cmg/memory.py",
        "if diff > max_view_difference:",
        "if False:",
        ["tests/test_known_env.py"],
    ),
    "resume: other settings accepted": (
        "aod_lerobot/rl/configs.py",
        "if not self.allow_config_change:",
        "if False:",
        ["tests/test_reliability.py::test_a_resume_refuses_other_settings_unless_asked"],
    ),
    "resume: the rollouts' CMGs not saved": (
        "aod_lerobot/rl/common.py",
        "return {CMG_STATE_FILE: lambda path: torch.save(cmg.state_dict(), path)}",
        "return {}",
        ["tests/test_policy_gail.py::test_resume_takes_the_same_next_step"],
    ),
    "resume: metrics kept past the checkpoint's step": (
        "aod_lerobot/rl/logging.py",
        "elif resume and from_step is not None and self.path.exists():",
        "elif False:",
        ["tests/test_policy_gail.py::test_resume_takes_the_same_next_step"],
    ),
    "DAgger: labels from the policy instead of the expert": (
        "aod_lerobot/rl/dagger.py",
        'label = flat["expert_action"].reshape(-1)',
        'label = flat["policy_action"].reshape(-1)',
        ["tests/test_dagger.py::test_labels_are_the_optimal_experts_actions_off_its_path"],
    ),
    "a fresh policy runs at the env's default resolution": (
        "aod_lerobot/rl/common.py",
        "known = policy_resolution(policy.config)",
        'known = policy_resolution(policy.config) if getattr(policy.config, "pretrained_path", None) else None',
        ["tests/test_policy_gail.py::test_a_fresh_policy_runs_at_its_datasets_resolution"],
    ),
    "eval: a done too far from the target counted as a success": (
        "aod_lerobot/eval/harness.py",
        'bool(info["is_success"]), info["failure"]',
        'bool(info["is_success"]) or info["failure"] == "done_too_far", info["failure"]',
        ["tests/test_eval.py::test_a_task_succeeds_only_on_done_in_view_within_the_goal_distance"],
    ),
    "batched env: every env resets into its first scan": (
        "aod_lerobot/envs/batched.py",
        "pick = (torch.rand(len(envs), generator=self._rng) * counts[envs]).long()",
        "pick = torch.zeros(len(envs), dtype=torch.long)",
        ["tests/test_batched_env.py::test_an_env_with_several_scans_resets_into_each_of_them"],
    ),
    "aod_bc: the target box zeroed after the state is selected": (
        "aod_lerobot/policies/aod_bc/modeling_aod_bc.py",
        "state = batch[OBS_STATE].index_select(-1, self.state_index)",
        "state = batch[OBS_STATE].index_select(-1, self.state_index); state = torch.cat([state[..., :4] * 0, state[..., 4:]], -1)",
        ["tests/test_policy_bc.py::test_the_policy_sees_which_object_it_is_asked_for"],
    ),
    "gail_aod: the target box zeroed in the step input": (
        "aod_lerobot/policies/encoders.py",
        "parts = [image_features, self.embed(state.index_select(-1, self.state_index))]",
        "parts = [image_features, self.embed(torch.cat([state[..., :4] * 0, state[..., 4:]], -1).index_select(-1, self.state_index))]",
        ["tests/test_reliability.py::test_a_trained_gail_aod_loads_from_its_own_folder_anywhere"],
    ),
    "frame store: a second append's episode starts ignore the frames stored": (
        "aod_lerobot/datasets/windows.py",
        "starts = self.n + torch.cumsum(lengths, 0) - lengths",
        "starts = torch.cumsum(lengths, 0) - lengths",
        ["tests/test_windows.py::test_a_frame_store_grown_in_two_appends_gives_the_windows_of_the_whole"],
    ),
    "CMG: a plan kept after landing on another node than planned": (
        "aod_lerobot/cmg/wrapper.py",
        "if self.plan and (node != self.expected or not agrees",
        "if self.plan and (not agrees",
        ["tests/test_cmg.py::test_a_plan_is_dropped_where_the_robot_lands_on_another_node_than_planned"],
    ),
    "a saved policy reads the backbone weights its config names": (
        "aod_lerobot/policies/saved.py",
        "config=config, from_saved=True, **kwargs)",
        "config=config, from_saved=False, **kwargs)",
        ["tests/test_reliability.py::test_a_trained_gail_aod_loads_from_its_own_folder_anywhere"],
    ),
    "a saved policy checks its dataset before its weights are in": (
        "aod_lerobot/policies/saved.py",
        'meta = kwargs.pop("dataset_meta", None)',
        "meta = None",
        ["tests/test_image_features.py::test_policies_train_on_features_and_run_on_pixels"],
    ),
    "aod_bc: random shifts at evaluation too": (
        "aod_lerobot/policies/aod_bc/modeling_aod_bc.py",
        "            if self.training:\n                flat = random_shift(",
        "            if True:\n                flat = random_shift(",
        ["tests/test_policy_bc.py::test_random_shifts_reach_the_training_forward_and_never_evaluation"],
    ),
    "a range check that lets every number through": (
        "aod_lerobot/ranges.py",
        "        if not self.contains(value):\n            raise AODInputError",
        "        if False:\n            raise AODInputError",
        ["tests/test_reliability.py::test_numbers_outside_their_range_are_refused_at_the_door"],
    ),
    "lifelong memory: no veto": (
        "aod_lerobot/cmg/algorithm.py",
        '        if action not in vetoed:\n            return action, "policy"',
        '        if True:\n            return action, "policy"',
        ["tests/test_lifelong_memory.py::test_a_veto_fires_on_a_planted_failure_and_changes_the_action"],
    ),
    "lifelong memory: a veto ignores the box": (
        "aod_lerobot/cmg/graph.py",
        "if boxes_agree(box, f.box, u_th)}",
        "}",
        ["tests/test_lifelong_memory.py::test_a_veto_fires_on_a_planted_failure_and_changes_the_action"],
    ),
    "lifelong memory: a loop's veto on its last step": (
        "aod_lerobot/cmg/memory.py",
        '    if failure != "max_steps":\n        return len(steps) - 1',
        "    if True:\n        return len(steps) - 1",
        ["tests/test_lifelong_memory.py::test_the_failure_is_attributed_to_the_step_that_caused_it"],
    ),
    "map plan through nodes the target was never seen from": (
        "aod_lerobot/cmg/graph.py",
        "allowed = {n for n, at in self.seen.items() if at.get(target) is not None} | ends",
        "allowed = set(self.out) | ends",
        ["tests/test_lifelong_memory.py::test_map_planning_keeps_the_target_in_view_over_moves_never_remembered"],
    ),
    "lifelong memory never places the view a task ended on": (
        "aod_lerobot/cmg/memory.py",
        "            if moved and agent_pos is not None",
        "            if False and agent_pos is not None",
        ["tests/test_lifelong_memory.py::test_lifelong_memory_learns_the_home_behind_a_flawed_policy"],
    ),
    "batched eval: the LSTM keeps finished rows": (
        "aod_lerobot/policies/gail_aod/modeling_gail_aod.py",
        "            self._hidden = (self._hidden[0][:, index], self._hidden[1][:, index])",
        "            pass",
        ["tests/test_batched_eval.py::test_batched_keeps_each_rows_recurrent_state"],
    ),
    "batched eval: done succeeds anywhere in view": (
        "aod_lerobot/eval/batched.py",
        "        if tables.goal[t, cur]:",
        "        if tables.in_view[t, cur]:",
        ["tests/test_batched_eval.py::test_batched_done_rules"],
    ),
}


def apply(copy: Path, file: str, old: str, new: str) -> None:
    path = copy / file
    text = path.read_text()
    if text.count(old) != 1:
        raise SystemExit(f"mutant text found {text.count(old)} times in {file} (must be exactly once): {old!r}")
    path.write_text(text.replace(old, new))


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", nargs="+", help="names (substrings) of mutants to run")
    ap.add_argument("--list", action="store_true")
    args = ap.parse_args()
    chosen = {k: v for k, v in MUTANTS.items() if not args.only or any(o.lower() in k.lower() for o in args.only)}
    if args.list:
        print("\n".join(chosen))
        return 0
    killed = 0
    for name, (file, old, new, tests) in chosen.items():
        with tempfile.TemporaryDirectory(prefix="aod_mutant_") as tmp:
            copy = Path(tmp) / "repo"
            shutil.copytree(ROOT, copy, ignore=shutil.ignore_patterns(".venv", ".git", "runs", "__pycache__", ".ruff_cache"))
            apply(copy, file, old, new)
            env = {**os.environ, "PYTHONPATH": str(copy)}
            t0 = time.perf_counter()
            proc = subprocess.run([sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests], cwd=copy, env=env,
                                  capture_output=True, text=True)  # fmt: skip
            # pytest exits 1 when tests ran and failed; 2 (collection error, interrupted) or 5 (nothing
            # collected) say the mutant broke the run, not that a test noticed it.
            dead = proc.returncode == 1
            killed += dead
            verdict = "killed  " if dead else "SURVIVED" if proc.returncode == 0 else f"BROKEN (pytest exit {proc.returncode})"
            print(f"{verdict} {name} ({time.perf_counter() - t0:.0f} s; {', '.join(tests)})", flush=True)
    print(f"{killed} of {len(chosen)} mutants killed")
    return 0 if killed == len(chosen) else 1


if __name__ == "__main__":
    sys.exit(main())
