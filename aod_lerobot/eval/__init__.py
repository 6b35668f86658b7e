"""Long-term evaluation: task sequences per scan, SR / APL / ADT (eqs. 8-10), results and plots."""

from aod_lerobot.eval.agents import make_agent
from aod_lerobot.eval.harness import markdown_table, metrics, run_long_term, write_results

__all__ = ["make_agent", "markdown_table", "metrics", "run_long_term", "write_results"]
