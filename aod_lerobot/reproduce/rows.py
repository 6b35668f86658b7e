"""The rows of the reproduction: which trainings a seed makes and which evaluations it runs, with their
labels and defaults. The pipeline plans them, the report reads their results; both import this module
and neither imports the other."""

from __future__ import annotations

from aod_lerobot.reproduce.profile import DEFAULT_N, Profile

# The paper's policy (its inputs: image, target box, feasible-action mask; its one head deciding done among
# the moves), pinned on every BC and GAIL-AOD the reproduction and the studies train: `aod_bc` and `gail_aod`
# also read the target's distance by default, and decide done first from it (issue 26), and a kept seed must
# mean what the seeds kept before those defaults did. A study row that wants either says so after these
# (`--policy.use_distance=true`, `--policy.done_from_distance=true`; the last flag wins).
PAPER_INPUTS: tuple[str, ...] = ("--policy.use_distance=false", "--policy.done_from_distance=false")

# Table III's deep-RL baselines: `aod train` command and flags.
DRL: dict[str, list[str]] = {
    "REINFORCE": ["reinforce", "--policy.type=aod_reinforce"],
    "DQN": ["dqn", "--policy.type=aod_dqn", "--policy.variant=dqn"],
    "DQN-C": ["dqn", "--policy.type=aod_dqn", "--policy.variant=dqn_c"],
    "D3QN": ["dqn", "--policy.type=aod_dqn", "--policy.variant=d3qn"],
    "D3QN-C": ["dqn", "--policy.type=aod_dqn", "--policy.variant=d3qn_c"],
}
DRL_REWARD = {"REINFORCE": "classification", "DQN": "box", "DQN-C": "classification", "D3QN": "box", "D3QN-C": "classification"}
DEFAULT_U_TH = 0.5  # eq. (7)'s threshold the main rows use (the paper's best)
WARM = "GAIL-AOD (warm start)"
DAGGER_BC = "BC + DAgger"
DAGGER_GAIL = "GAIL-AOD (DAgger warm start)"
LIFELONG_BC = "BC + lifelong memory"
LIFELONG_OURS = "GAIL-AOD + lifelong memory"
# Table III as this project reports it: the paper's rows, then the rows beyond the paper.
TABLE_III_ROWS = ("Random", "Forward", *DRL, "BC", "GAIL-AOD", "BC-G", "Ours")
BEYOND_ROWS = (WARM, DAGGER_BC, f"{DAGGER_BC} + CMG", DAGGER_GAIL, f"{DAGGER_GAIL} + CMG", LIFELONG_BC, LIFELONG_OURS)
ALL_ROWS = (*TABLE_III_ROWS, *BEYOND_ROWS, "Expert")


def gail_variants(p: Profile, seed: int) -> dict[str, tuple[str, int, bool]]:
    """GAIL-AOD trainings of one seed: name -> (expert strategy, sub-CMG radius n, graph feature input).
    The Table V / VI and Fig. 10 variants run on the profile's first `variant_seeds` seeds."""
    out = {"optimal": ("optimal", DEFAULT_N, True)}
    if seed < p.variant_seeds:
        out.update({s: (s, DEFAULT_N, True) for s in p.strategies if s != "optimal"})
        out["no_gfe"] = ("optimal", DEFAULT_N, False)  # Table VI, rows without the state input
        out.update({f"n{n}": ("optimal", n, True) for n in p.n_steps if n != DEFAULT_N})
    return out


def gail_start(strategy: str) -> str:
    """How a GAIL-AOD of this expert strategy starts: as the seed's BC ("bc", issue 28: the BC's logits,
    then the adversarial phase) when both learn from the optimal data; from scratch on the BC's encoder
    with the profile's warm-start steps ("scratch") for Table V's other strategies, whose rows would
    otherwise carry what a BC learnt from the optimal expert."""
    return "bc" if strategy == "optimal" else "scratch"


def strategy_label(strategy: str) -> str:
    """The row of GAIL-AOD + CMG trained on `strategy`'s expert data (Table V)."""
    return "Ours" if strategy == "optimal" else f"Ours [{strategy} expert]"


def n_label(n: int) -> str:
    """The row of GAIL-AOD + CMG trained and evaluated at sub-CMG radius `n` (Fig. 10)."""
    return "Ours" if n == DEFAULT_N else f"Ours n={n}"


def u_label(u: float) -> str:
    """The row of GAIL-AOD + CMG at threshold `u` with a fresh CMG per scan (Table VII)."""
    return "Ours" if u == DEFAULT_U_TH else f"Ours u_th={u}"


def carried_label(u: float) -> str:
    """The KE row at threshold `u` whose CMG is carried from scan 1 (Table VII, `eval.known_env`)."""
    return f"Ours u_th={u}, memory from scan 1"


def evaluations(p: Profile, seed: int) -> dict[str, dict]:
    """Every evaluated row of one seed: label -> what runs (a policy spec key), whether Algorithm 1
    decides (`memory`; `mode` lifelong: the lifelong memory, `cmg.algorithm`), its u_th, the parts it runs on (`ke_all` / `ue_all`: every task of the test
    scans, for the profile's `all_tasks_rows`) and whether KE carries scan 1's memory."""
    rows: dict[str, dict] = {}

    def add(
        label: str, policy: str, memory: bool = False, u_th: float = DEFAULT_U_TH, parts: tuple[str, ...] = ("ke", "ue"), carried: bool = False,
        mode: str = "paper",
    ) -> None:  # fmt: skip
        if label in p.all_tasks_rows:
            parts = (*parts, *(f"{x}_all" for x in parts))
        rows[label] = {"policy": policy, "memory": memory, "u_th": u_th, "parts": parts, "carried": carried, "mode": mode}

    add("Expert", "expert")
    add("Random", "random")
    add("Forward", "forward")
    for m in DRL:
        add(m, f"drl/{m}")
    add("BC", "bc")
    add(WARM, "gail_warm/optimal")
    add("GAIL-AOD", "gail/optimal")
    add("BC-G", "bcg", memory=True)
    add("Ours", "gail/optimal", memory=True)
    add(DAGGER_BC, "dagger/bc")
    add(f"{DAGGER_BC} + CMG", "dagger/bc", memory=True)
    add(DAGGER_GAIL, "gail/dagger")
    add(f"{DAGGER_GAIL} + CMG", "gail/dagger", memory=True)
    add(LIFELONG_BC, "bc", memory=True, mode="lifelong")
    add(LIFELONG_OURS, "gail/optimal", memory=True, mode="lifelong")
    if seed < p.variant_seeds:
        for s in p.strategies:
            if s != "optimal":
                add(strategy_label(s), f"gail/{s}", memory=True)
        add("GAIL-AOD without GFE", "gail/no_gfe")
        add("GAIL-AOD without GFE + Algorithm 1", "gail/no_gfe", memory=True)
        for n in p.n_steps:
            if n != DEFAULT_N:
                add(n_label(n), f"gail/n{n}", memory=True)
        for u in p.u_th:
            if u != DEFAULT_U_TH:
                add(u_label(u), "gail/optimal", memory=True, u_th=u)
            add(carried_label(u), "gail/optimal", memory=True, u_th=u, parts=("ke",), carried=True)
    return rows
