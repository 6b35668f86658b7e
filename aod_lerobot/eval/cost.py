"""Table IV: the cost of one decision of a saved policy, measured in a fresh process (peak memory is
per process): FLOPs by torch's FLOP counter, parameters, peak resident memory, median decision time."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

_CODE = """
import json, resource, sys, time, torch
from torch.utils.flop_counter import FlopCounterMode
import aod_lerobot.policies
from aod_lerobot.avdb.state import STATE_DIM
from aod_lerobot.cmg import GFE_DIM
from aod_lerobot.eval.agents import LeRobotAgent
a = LeRobotAgent(sys.argv[1])
w, h = a.resolution
cfg = a.policy.config
batch = {"observation.image": torch.rand(1, 3, h, w), "observation.state": torch.rand(1, STATE_DIM)}
if "observation.cmg" in cfg.input_features:
    batch["observation.cmg"] = torch.rand(1, GFE_DIM)
with FlopCounterMode(display=False) as fc:
    a.policy.select_action(batch)
a.policy.reset()
times = []
for i in range(40):
    t0 = time.perf_counter(); a.policy.select_action(batch); times.append(time.perf_counter() - t0)
print(json.dumps({"flops": fc.get_total_flops(), "params": sum(p.numel() for p in a.policy.parameters()),
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "decision_s": sorted(times)[20]}))
"""


def decision_cost(checkpoint: str | Path) -> dict:
    """{"flops", "params", "peak_rss_mb", "decision_s"} of one select_action of the policy at `checkpoint`."""
    proc = subprocess.run([sys.executable, "-c", _CODE, str(checkpoint)], capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"measuring {checkpoint} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])
