"""The known-environment memory protocol (`aod eval --memory-from`): our reading of Table VII.

KE means "the home is known, the objects moved". A KE test scan (scan 2 of a train home) is evaluated
with the CMG the robot built over a task sequence in scan 1 of the same home, carried over as it is;
only `IoU > u_th` (eq. 7) keeps the memories that the moved objects made wrong from being followed.
The paper's text says only that the memory is used when the boxes agree; carrying it across scans is
what makes its u_th sweep meaningful (within one scan no remembered box is ever stale).

The scan-1 memory comes from `source`, a folder that holds either saved CMG files
(`<scan>.cmg.json`, as `aod eval --memory-dir` writes them) or the scan folders themselves, in which
case the agent runs its own task sequence there first (results kept apart, never counted).
"""

from __future__ import annotations

from pathlib import Path

from aod_lerobot.avdb.names import first_scan_of
from aod_lerobot.avdb.scene import ANNOTATIONS_FILE, load_scene
from aod_lerobot.cmg.graph import ContextualizedMemoryGraph
from aod_lerobot.cmg.wrapper import CMGAgent
from aod_lerobot.errors import AODInputError
from aod_lerobot.eval.harness import run_long_term, write_results


def carry_memories(
    agent: CMGAgent, scans: list[Path], source: str | Path, *, tasks_per_scene: int | str, seed: int, resolution: tuple[int, int], max_steps: int = 100,
    save_to: Path | None = None, progress: bool = True,
) -> dict[str, dict]:  # fmt: skip
    """Give each of `scans` the memory of its home's first scan; returns, per scan, where it came from and
    the share of nodes that matched a position (the frame check)."""
    if not isinstance(agent, CMGAgent):
        raise AODInputError("--memory-from needs the CMG (--cmg)")
    source = Path(source)
    if not source.is_dir():
        raise AODInputError(f"--memory-from {source}: not a folder (of <scan>.cmg.json memory files, or of scan folders)")
    report = {}
    for scan in scans:
        name = scan.name
        first = first_scan_of(name)
        if first is None:
            raise AODInputError(f"--memory-from: {name} is the first scan of its home (or not an AVDB scan name), so no earlier scan's memory exists; "
                                "use it on known-environment scans (scan 2 or later)")  # fmt: skip
        saved = source / f"{first}.cmg.json"
        if saved.is_file():
            graph, origin = ContextualizedMemoryGraph.load(saved, scene=first), str(saved)
        else:
            folder = source / first
            if not (folder / ANNOTATIONS_FILE).is_file():
                raise AODInputError(f"--memory-from {source}: neither {saved.name} nor a scan folder {first}/ is there (needed for {name})")
            graph = _build(agent, folder, tasks_per_scene, seed, resolution, max_steps, save_to, progress)
            origin = f"built by this policy over {tasks_per_scene} tasks in {folder}"
        share = agent.memory.carry(graph, load_scene(scan))
        report[name] = {"from": first, "origin": origin, "nodes": len(graph), "remembered": sum(len(m) for m in graph.memory.values()),
                        "frame_overlap": round(share, 4)}  # fmt: skip
    return report


def _build(
    agent: CMGAgent, scan: Path, tasks: int | str, seed: int, resolution: tuple[int, int], max_steps: int, save_to: Path | None, progress: bool,
) -> ContextualizedMemoryGraph:  # fmt: skip
    summary, results = run_long_term(agent, [scan], tasks_per_scene=tasks, seed=seed, resolution=resolution, max_steps=max_steps, progress=progress)
    graph = agent.memory.graphs[scan.name]
    if save_to is not None:
        write_results(save_to / scan.name, summary, results)  # the scan-1 run, for the record
        graph.save(save_to / f"{scan.name}.cmg.json")
    return graph
