"""Routed driver links: a bent path from a cut-off band piece to the driven body through
the space the swept follower leaves free, for the pieces no straight spoke or arm reaches
(`parts.reattach_pieces`).

Measured on the 15 mm/unit fig11 1R (2026-12-23): with the sweep tested at 360 driver
angles, 98-197 of each piece's 108-207 straight candidates are cut through, yet a
best-first search on a 1.5 mm grid found a free path to the hub or the cup's wall from 13
of 24 band samples (7 were inside the swept follower, 2 in pockets it closes). The search
is a best-first search on a voxel grid (the voxels are classified as they are reached,
with the swept test of the follower grown by the link's radius) towards the goal, then
the path is shortened to the fewest straight segments whose centre lines stay free.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from typing import Protocol

import numpy as np

_NEIGHBOURS = np.array(
    [[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.int64
)


class SweptTest(Protocol):
    def inside(self, pts: np.ndarray) -> np.ndarray: ...


class Bounded:
    """A swept test that also holds every point below `z_lo` or above `z_hi` (mm): the
    links keep to the heights where the driver is."""

    def __init__(self, swept: SweptTest, z_lo: float, z_hi: float) -> None:
        self.swept, self.z_lo, self.z_hi = swept, z_lo, z_hi

    def inside(self, pts: np.ndarray) -> np.ndarray:
        out = (pts[:, 2] < self.z_lo) | (pts[:, 2] > self.z_hi)
        return np.vstack([self.swept.inside(pts), out[None]])


# voxels a search may classify by default (1.5 mm voxels: about 1 L of space)
DEFAULT_BUDGET = 300_000


def blocked(swept: SweptTest, pts: np.ndarray) -> np.ndarray:
    """(len(pts),) bool: the point is inside the (grown) follower at some pose."""
    if not len(pts):
        return np.zeros(0, bool)
    return swept.inside(pts).any(axis=0)


def search_path(
    swept: SweptTest,
    starts: np.ndarray,
    is_goal: Callable[[np.ndarray], np.ndarray],
    cost_to_go: Callable[[np.ndarray], np.ndarray],
    voxel_mm: float = 1.5,
    budget: int = DEFAULT_BUDGET,
    batch: int = 3000,
    stats: dict | None = None,
) -> np.ndarray | None:
    """A chain of free voxel centres (K,3), from one of `starts` to a point `is_goal`
    accepts, or None (no free voxel of `starts`, the reachable free space exhausted, or
    `budget` voxels classified). Best-first on `cost_to_go` (mm, ≥ 0), `batch` voxels
    expanded at a time (one swept test per batch). `stats`, if given, gets the voxels
    classified and which of the three ended a search that found nothing (`ended`:
    "no free start", "exhausted" — the pocket is closed — or "budget")."""
    info = stats if stats is not None else {}
    h = voxel_mm
    seeds = np.unique(np.rint(np.asarray(starts) / h).astype(np.int64), axis=0)
    free = ~blocked(swept, seeds * h)
    seeds = seeds[free]
    info.update(classified=0, ended="no free start")
    if not len(seeds):
        return None
    parent: dict[tuple[int, int, int], tuple[int, int, int] | None] = {}
    state: dict[tuple[int, int, int], bool] = {}  # voxel: free
    heap: list[tuple[float, tuple[int, int, int]]] = []
    for s, c in zip(seeds, cost_to_go(seeds * h), strict=True):
        key = (int(s[0]), int(s[1]), int(s[2]))
        parent[key], state[key] = None, True
        heapq.heappush(heap, (float(c), key))
    classified = len(seeds)
    while heap and classified < budget:
        front = [heapq.heappop(heap)[1] for _ in range(min(batch, len(heap)))]
        nxt = (np.array(front, dtype=np.int64)[:, None, :] + _NEIGHBOURS[None]).reshape(-1, 3)
        origin = np.repeat(np.arange(len(front)), len(_NEIGHBOURS))
        new, where = [], []
        for v, o in zip(map(tuple, nxt.tolist()), origin.tolist(), strict=True):
            if v not in state:
                state[v] = False  # settled below
                new.append(v)
                where.append(front[o])
        if not new:
            continue
        arr = np.array(new, dtype=np.int64)
        ok = ~blocked(swept, arr * h)
        classified += len(new)
        goal = is_goal(arr * h) & ok
        cost = cost_to_go(arr * h)
        for v, w, f, c in zip(new, where, ok.tolist(), cost.tolist(), strict=True):
            state[v] = f
            if f:
                parent[v] = w
                heapq.heappush(heap, (c, v))
        if goal.any():
            end: tuple[int, int, int] | None = new[int(np.flatnonzero(goal)[0])]
            chain = []
            while end is not None:
                chain.append(end)
                end = parent[end]
            info.update(classified=classified, ended="goal")
            return np.array(chain[::-1], dtype=float) * h
    info.update(classified=classified, ended="exhausted" if not heap else "budget")
    return None


def free_segments(swept: SweptTest, a: np.ndarray, ends: np.ndarray, step_mm: float) -> np.ndarray:
    """(len(ends),) bool: the straight centre line from a to each end stays out of the
    (grown) follower at every pose, tested at ≤ `step_mm` along it (one swept test)."""
    pts, owner = [], []
    for j, b in enumerate(ends):
        n = max(2, int(np.ceil(float(np.linalg.norm(b - a)) / step_mm)) + 1)
        s = np.linspace(0.0, 1.0, n)[:, None]
        pts.append((1.0 - s) * a + s * b)
        owner.append(np.full(n, j))
    hit = blocked(swept, np.concatenate(pts))
    bad = np.zeros(len(ends), bool)
    bad[np.concatenate(owner)[hit]] = True
    return ~bad


def shorten(swept: SweptTest, chain: np.ndarray, step_mm: float = 0.75) -> np.ndarray:
    """The chain's corners: from each corner, the farthest later chain point a free
    straight segment reaches (the next chain point always does: neighbouring voxel
    centres are both free, and the grown follower is thicker than a voxel)."""
    out = [chain[0]]
    i = 0
    while i < len(chain) - 1:
        ok = free_segments(swept, chain[i], chain[i + 1 :], step_mm)
        i = i + 1 + (int(np.flatnonzero(ok)[-1]) if ok.any() else 0)
        out.append(chain[i])
    return np.array(out)
