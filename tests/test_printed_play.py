"""The printed play (synth.geometry.printed_play): the follower's free motion in the driver,
by mesh collision, against a case solved by hand and against the first-order play."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from synth.geometry.printed_play import PlaySettings, free_motion

R, H, W, G = 20.0, 2.0, 1.0, 0.2  # bar at radius R, half length H, half width W; gap G


def _box(lo, hi) -> trimesh.Trimesh:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    m = trimesh.creation.box(extents=hi - lo)
    m.apply_translation((lo + hi) / 2)
    return m


def _bar_and_slot(both_walls: bool = True):
    """A bar (the follower) on a 1R joint about z through the origin, between two walls
    of the driver, G mm off each of its long faces."""
    bar = _box((R - H, -W, -1), (R + H, W, 1))
    walls = [_box((R - H - 1, W + G, -2), (R + H + 1, W + G + 3, 2))]
    if both_walls:
        walls.append(_box((R - H - 1, -W - G - 3, -2), (R + H + 1, -W - G, 2)))
    return bar, trimesh.util.concatenate(walls)


JOINT = {"center": [0.0, 0.0, 0.0], "axis": [0.0, 0.0, 1.0]}
POSES = np.stack([np.eye(4)] * 2)


def test_bar_in_a_slot_turns_by_the_angle_its_corner_needs_to_reach_a_wall():
    bar, slot = _bar_and_slot()
    st = PlaySettings()
    res = free_motion(bar, slot, "1R", JOINT, POSES, POSES, st)
    # the far corner (R + H, W) first reaches the wall y = W + G:
    # (R + H) sin θ + W cos θ = W + G
    theta = [
        th
        for th in np.linspace(0, 0.1, 200001)
        if (R + H) * math.sin(th) + W * math.cos(th) >= W + G
    ][0]
    expected = math.degrees(theta)
    step = st.resolution_deg
    assert res["held_fraction"] == 1.0 and res["not_held"] == []
    assert res["touching_at_target_fraction"] == 0.0
    for got in res["rotation_deg_per_angle"]:
        assert expected - step - 1e-4 <= got <= expected + 1e-4


def test_bar_with_one_wall_is_reported_free_in_the_open_sense():
    bar, one_wall = _bar_and_slot(both_walls=False)
    res = free_motion(bar, one_wall, "1R", JOINT, POSES, POSES, PlaySettings())
    assert res["held_fraction"] == 0.0
    assert res["rotation_deg_per_angle"] == [None, None]
    # the wall is on +y: the bar escapes turning clockwise (−z), to the search limit
    assert [e["rotation_deg"] for e in res["not_held"]] == [-20.0, -20.0]
    assert [e["driver_angle_deg"] for e in res["not_held"]] == [0.0, 180.0]


def test_bar_already_in_a_wall_is_touching_at_its_target():
    bar, _ = _bar_and_slot()
    wall = _box((R - H - 1, W - 0.1, -2), (R + H + 1, W + 3, 2))  # 0.1 mm into the bar
    res = free_motion(bar, wall, "1R", JOINT, POSES, POSES, PlaySettings())
    assert res["touching_at_target_fraction"] == 1.0
    assert res["rotation_deg"]["max"] is None


@pytest.mark.parametrize("cls", ["3R"])
def test_ball_joint_bar_is_held_only_when_walled_on_every_side(cls):
    """A 3R follower: a bar in a slot turns freely about the bar's own radial axis (x)
    and about y (the slot is open above and below): not held."""
    bar, slot = _bar_and_slot()
    res = free_motion(bar, slot, cls, JOINT, POSES[:1], POSES[:1], PlaySettings())
    assert res["held_fraction"] == 0.0
    (escape,) = res["not_held"]
    assert abs(escape["rotation_deg"]) == 20.0
    assert abs(escape["axis"][2]) < 0.99  # not about z, which the walls stop


def _slanted_slot(k: float, s_max: float, floor: float):
    """1R1T: the bar between a wall at −y (gap G) and a wall at +y that leans away as z
    rises (its face y = W + G + k·(z + 1): gap G at the bar's lower edge), under a
    ceiling s_max above the bar and over a floor `floor` below it."""
    x0, x1 = R - H - 1, R + H + 1
    face = [(x, W + G + k * (z + 1) + dy, z) for x in (x0, x1) for z in (-1.5, 5) for dy in (0, 3)]
    lean = trimesh.convex.convex_hull(np.array(face))
    return trimesh.util.concatenate(
        [
            _box((x0, -W - G - 3, -5), (x1, -W - G, 5)),
            lean,
            _box((x0, -W - G - 3, 1 + s_max), (x1, W + 12, 4)),
            _box((x0, -W - G - 3, -4), (x1, W + 12, -1 - floor)),
        ]
    )


def test_sliding_along_a_leaning_wall_reaches_the_corner_no_straight_line_reaches():
    """The bar can turn (towards +y) by more the higher it slides: free while
    (R + H) sin θ + W cos θ < W + G + k·s, up to the ceiling s ≤ s_max. The farthest
    turn is at that corner, which no straight line from the target reaches (each of the
    12 directions meets the leaning wall or the ceiling first: ≤ 0.95°); sliding along
    the wall gets there, to within the sliding search's last step."""
    k, s_max = 0.5, 1.0
    bar = _box((R - H, -W, -1), (R + H, W, 1))
    slot = _slanted_slot(k, s_max, floor=0.2)
    st = PlaySettings()
    joint = {"center": [0.0, 0.0, 0.0], "axis": [0.0, 0.0, 1.0]}
    res = free_motion(bar, slot, "1R1T", joint, POSES, POSES, st)
    th = np.linspace(0, 0.1, 400001)
    corner = math.degrees(th[(R + H) * np.sin(th) + W * np.cos(th) >= W + G + k * s_max][0])
    assert res["held_fraction"] == 1.0 and res["not_held"] == []
    assert res["search"] == "straight + sliding"
    assert res["rotation_deg_straight"]["max"] < corner - 0.5
    for got in res["rotation_deg_per_angle"]:
        assert corner - 1.5 * st.slide_resolution_deg <= got <= corner + 1e-3
    # the slide: up to the ceiling, down to the floor (straight lines reach both)
    assert res["translation_mm"]["max"] == pytest.approx(s_max, abs=0.01)


def test_sliding_search_off_gives_the_straight_lines_only():
    bar = _box((R - H, -W, -1), (R + H, W, 1))
    slot = _slanted_slot(0.5, 1.0, floor=0.2)
    joint = {"center": [0.0, 0.0, 0.0], "axis": [0.0, 0.0, 1.0]}
    res = free_motion(bar, slot, "1R1T", joint, POSES, POSES, PlaySettings(slide_starts=0))
    assert res["search"] == "straight"
    assert res["rotation_deg"] == res["rotation_deg_straight"]


def test_sliding_out_of_a_leaning_slot_is_not_held():
    """A wall that leans so far (k = 8) that at the ceiling the bar turns past the 20°
    limit: no straight line gets out (the steepest that misses the wall, 60°, meets the
    ceiling at ~8.7°), sliding does: not held, and the escape says how."""
    bar = _box((R - H, -W, -1), (R + H, W, 1))
    slot = _slanted_slot(8.0, 1.0, floor=0.2)
    joint = {"center": [0.0, 0.0, 0.0], "axis": [0.0, 0.0, 1.0]}
    straight = free_motion(
        bar, slot, "1R1T", joint, POSES[:1], POSES[:1], PlaySettings(slide_starts=0)
    )
    assert straight["held_fraction"] == 1.0
    assert straight["rotation_deg"]["max"] < 10.0
    res = free_motion(bar, slot, "1R1T", joint, POSES[:1], POSES[:1], PlaySettings())
    assert res["held_fraction"] == 0.0
    (escape,) = res["not_held"]
    assert escape["path"] == "sliding" and escape["rotation_deg"] >= 20.0
