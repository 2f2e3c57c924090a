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
