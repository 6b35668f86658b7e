"""Subsets of tasks and trajectories stratified by scan: every scan keeps its share.

A sample cut from a list sorted by scan (or one scan's tasks after another's) would starve the last
scans: a policy or a discriminator trained on it learns which scan it is in. Every subset the project
draws (`aod expert generate --max-tasks`, the main job's dataset, `aod reproduce`, the benchmarks)
goes through `stratified_sample`.
"""

from __future__ import annotations

from collections.abc import Callable, Hashable, Sequence

import numpy as np


def stratified_counts(sizes: Sequence[int], n: int) -> list[int]:
    """How many of `n` to draw from groups of `sizes`: proportional, rounded by largest remainder."""
    total = sum(sizes)
    if n >= total:
        return list(sizes)
    exact = np.asarray(sizes, dtype=np.float64) * n / total
    counts = np.floor(exact).astype(int)
    order = np.argsort(-(exact - counts), kind="stable")
    counts[order[: n - int(counts.sum())]] += 1
    return [int(c) for c in counts]


def stratified_sample[T](
    items: Sequence[T], n: int | None, scan: Callable[[T], str], *, seed: int = 0, order: Callable[[T], Hashable] | None = None
) -> list[T]:  # fmt: skip
    """`n` of `items` (all when None or more than there are), each scan's share of them its share of
    `items`; within a scan drawn at random from `seed`, or the first ones by `order` (a stable key, so
    that lists of different strategies sample the same tasks). The items keep their order."""
    if n is None or n >= len(items):
        return list(items)
    groups: dict[str, list[int]] = {}
    for i, it in enumerate(items):
        groups.setdefault(scan(it), []).append(i)
    names = sorted(groups)
    counts = stratified_counts([len(groups[s]) for s in names], n)
    rng = np.random.default_rng(seed)
    chosen: list[int] = []
    for s, k in zip(names, counts, strict=True):
        idx = groups[s]
        if order is not None:
            chosen += sorted(idx, key=lambda i: order(items[i]))[:k]
        else:
            chosen += [idx[j] for j in rng.choice(len(idx), size=k, replace=False)]
    return [items[i] for i in sorted(chosen)]
