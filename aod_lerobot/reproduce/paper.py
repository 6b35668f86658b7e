"""The seed paper's numbers (real AVDB, RTX 3090), as printed in its tables: SR, APL (steps), ADT (s).
Table IV's figures and Fig. 10's values are not in the text we have, so they are not here."""

from __future__ import annotations

# Table III: method -> (KE SR, KE APL, KE ADT, UE SR, UE APL, UE ADT). Forward's ADT is printed as 0.
TABLE_III: dict[str, tuple[float, ...]] = {
    "Random": (0.039, 5.706, 0.007, 0.073, 8.659, 0.007),
    "Forward": (0.005, 3.170, 0.0, 0.012, 6.324, 0.0),
    "REINFORCE": (0.541, 8.565, 0.341, 0.384, 8.480, 0.353),
    "DQN": (0.765, 13.130, 0.547, 0.576, 14.780, 0.576),
    "DQN-C": (0.645, 18.410, 0.501, 0.454, 21.880, 0.511),
    "D3QN": (0.760, 11.320, 0.645, 0.620, 15.250, 0.631),
    "D3QN-C": (0.605, 13.360, 0.636, 0.470, 15.581, 0.603),
    "BC": (0.814, 12.476, 0.551, 0.774, 18.434, 0.495),
    "GAIL-AOD": (0.868, 16.516, 0.702, 0.818, 17.436, 0.554),
    "BC-G": (0.852, 10.993, 0.137, 0.809, 15.817, 0.215),
    "Ours": (0.907, 11.989, 0.144, 0.869, 12.375, 0.121),
}

# Table V: expert strategy -> (KE SR, KE APL, UE SR, UE APL). The paper has no row for our exact optimal expert.
TABLE_V: dict[str, tuple[float, ...]] = {
    "heuristic": (0.676, 19.254, 0.651, 18.382),
    "astar": (0.377, 10.582, 0.320, 14.357),
    "paper": (0.907, 11.989, 0.869, 12.375),
}

# Table VI: (state input, action decision) -> (KE SR, APL, ADT, UE SR, APL, ADT).
TABLE_VI: dict[tuple[bool, bool], tuple[float, ...]] = {
    (False, False): (0.621, 21.299, 0.601, 0.576, 25.975, 0.527),
    (True, False): (0.868, 16.516, 0.702, 0.818, 17.436, 0.554),
    (False, True): (0.728, 15.475, 0.179, 0.687, 12.403, 0.154),
    (True, True): (0.907, 11.989, 0.144, 0.869, 12.375, 0.121),
}

# Table VII: u_th -> (SR, APL, ADT), averaged over KE and UE.
TABLE_VII: dict[float, tuple[float, float, float]] = {0.25: (0.751, 14.561, 0.152), 0.5: (0.888, 12.182, 0.133), 0.75: (0.869, 16.357, 0.343),
                                                      1.0: (0.857, 17.674, 0.558)}  # fmt: skip

# Table I: AVDB's figures as the paper and the dataset describe them.
AVDB = {"homes": 17, "images": "over 30,000 RGB-D images (about 1,000-2,000 per scan)", "boxes": "over 70,000 2-D boxes",
        "train_scans": 10, "ke_scans": 3, "ue_scans": 3, "expert_trajectories": 53452, "methods_apl": "10-20 steps (Table III)"}  # fmt: skip
