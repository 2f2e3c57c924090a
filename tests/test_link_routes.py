"""`synth.geometry.link_routes`: the bent-link search and its shortening, against swept
tests whose free space is known."""

from __future__ import annotations

import numpy as np

from synth.geometry import link_routes


class WallWithHole:
    """Inside at pose 0: the slab 9 ≤ x ≤ 12 except the hole |y − 20|, |z| ≤ 3 in it; at
    pose 1: nothing (a second pose, as the swept body has)."""

    def inside(self, pts: np.ndarray) -> np.ndarray:
        slab = (pts[:, 0] >= 9.0) & (pts[:, 0] <= 12.0)
        hole = (np.abs(pts[:, 1] - 20.0) <= 3.0) & (np.abs(pts[:, 2]) <= 3.0)
        return np.stack([slab & ~hole, np.zeros(len(pts), bool)])


class ClosedBox:
    """Inside: the shell 4 ≤ |p|∞ ≤ 6 around the origin (a closed pocket)."""

    def inside(self, pts: np.ndarray) -> np.ndarray:
        m = np.abs(pts).max(axis=1)
        return ((m >= 4.0) & (m <= 6.0))[None]


def goal_x(x: np.ndarray) -> np.ndarray:
    return x[:, 0] > 20.0


def to_goal(x: np.ndarray) -> np.ndarray:
    return np.maximum(20.0 - x[:, 0], 0.0)


def test_path_goes_through_the_hole_and_shortens_to_free_segments() -> None:
    chain = link_routes.search_path(WallWithHole(), np.array([[0.0, 0.0, 0.0]]), goal_x, to_goal)
    assert chain is not None
    assert goal_x(chain[-1:])[0] and np.linalg.norm(chain[0]) < 1.0
    steps = np.linalg.norm(np.diff(chain, axis=0), axis=1)
    np.testing.assert_allclose(steps, 1.5)  # neighbouring voxels
    crossing = chain[(chain[:, 0] >= 9.0) & (chain[:, 0] <= 12.0)]
    assert len(crossing) and (np.abs(crossing[:, 1] - 20.0) <= 3.0).all()
    line = link_routes.shorten(WallWithHole(), chain)
    assert 3 <= len(line) < len(chain) // 4  # a bend through the hole, few corners
    assert (line[0] == chain[0]).all() and (line[-1] == chain[-1]).all()
    for a, b in zip(line[:-1], line[1:], strict=True):
        assert link_routes.free_segments(WallWithHole(), a, b[None], 0.25)[0]
    # the straight line from start to end crosses the wall away from the hole
    assert not link_routes.free_segments(WallWithHole(), line[0], line[-1:], 0.25)[0]


def test_a_closed_pocket_has_no_path_and_a_blocked_start_none() -> None:
    box = ClosedBox()
    stats: dict = {}
    assert link_routes.search_path(box, np.zeros((1, 3)), goal_x, to_goal, stats=stats) is None
    assert stats["ended"] == "exhausted" and stats["classified"] > 0
    assert (
        link_routes.search_path(box, np.array([[5.0, 0, 0]]), goal_x, to_goal, stats=stats) is None
    )
    assert stats["ended"] == "no free start"
    # outside the pocket the goal is reached
    assert (
        link_routes.search_path(box, np.array([[8.0, 0, 0]]), goal_x, to_goal, stats=stats)
        is not None
    )
    assert stats["ended"] == "goal"
    # ... unless the search may classify too few voxels to get there: then it says so
    assert (
        link_routes.search_path(
            WallWithHole(), np.zeros((1, 3)), goal_x, to_goal, budget=500, batch=100, stats=stats
        )
        is None
    )
    assert stats["ended"] == "budget" and stats["classified"] >= 500
