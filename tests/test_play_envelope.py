"""The follower's play envelope for the carve (synth.geometry.play_envelope) and the carve
windows that keep its quiet runs apart (synth.geometry.parts._windows)."""

from __future__ import annotations

import numpy as np
import pytest

from synth.geometry.parts import _windows
from synth.geometry.play_envelope import (
    arm_lengths,
    envelope_vertices,
    joint_displacements,
    joint_of,
    perturbed_relative_poses,
)
from synth.mechanism_io import relative_poses


def _mech(cls: str, center=(0.0, 0.0, 0.0), axis=(0.0, 0.0, 1.0)) -> dict:
    """A mechanism.json's motion, driver and joint (the fields these functions read)."""
    motion = {"name": "m", "class": cls, "interpolation": "periodic-cubic", "t": [0.0, 0.5]}
    if cls == "3R":
        motion["quat_wxyz"] = [[1.0, 0.0, 0.0, 0.0], [0.9, 0.1, 0.0, 0.2]]
    else:
        motion["angle_deg"] = [0.0, 90.0]
        if cls == "1R1T":
            motion["translation_mm"] = [0.0, 5.0]
    return {
        "class": cls,
        "motion": motion,
        "driver": {"axis_point": [40.0, 0.0, 0.0], "axis_dir": [0.0, 0.0, 1.0]},
        "follower_joint": {"center": list(center), "axis": list(axis)},
    }


def test_1r_displacements_turn_the_follower_about_its_joint_axis_by_the_play():
    mech = _mech("1R", center=(1.0, 2.0, 0.0), axis=(0.0, 0.0, 1.0))
    e = joint_displacements(joint_of(mech), np.array([0.0, 0.01]), np.zeros(2))
    assert e.shape == (2, 3, 4, 4)
    assert np.allclose(e[0], np.eye(4))  # no play: every vertex is the target
    on_axis = np.array([1.0, 2.0, 7.0, 1.0])
    off = np.array([1.0 + 30.0, 2.0, 7.0, 1.0])  # 30 mm from the axis
    for v, sign in ((0, 0.0), (1, -1.0), (2, 1.0)):
        assert np.allclose(e[1, v] @ on_axis, on_axis)
        moved = e[1, v] @ off
        # a turn of ±0.01 rad about z: 30 mm · 0.01 along y, z unchanged
        assert moved[1] - 2.0 == pytest.approx(sign * 30.0 * np.sin(0.01))
        assert moved[2] == pytest.approx(7.0)


def test_1r1t_vertices_slide_along_the_axis_and_3r_turns_keep_the_pivot():
    m = _mech("1R1T", axis=(0.0, 0.0, 1.0))
    e = joint_displacements(joint_of(m), np.array([0.02]), np.array([0.3]))
    slides = [(e[0, v] @ np.array([0.0, 0.0, 0.0, 1.0]))[2] for v in range(len(e[0]))]
    assert sorted(set(np.round(slides, 9))) == pytest.approx([-0.3, 0.0, 0.3])
    assert len(envelope_vertices("1R1T")) == 9
    m3 = _mech("3R", center=(0.0, 0.0, 5.0))
    e3 = joint_displacements(joint_of(m3), np.array([0.02]), np.zeros(1))
    pivot = np.array([0.0, 0.0, 5.0, 1.0])
    far = np.array([0.0, 0.0, 45.0, 1.0])  # 40 mm from the pivot on z
    assert all(np.allclose(x @ pivot, pivot) for x in e3[0])
    # about x and y the point moves 40 mm · 0.02, about z not at all
    moves = sorted(np.linalg.norm((x @ far - far)[:3]) for x in e3[0])
    assert moves[:3] == pytest.approx([0.0, 0.0, 0.0], abs=1e-12)
    assert moves[3:] == pytest.approx([2 * 40.0 * np.sin(0.01)] * 4)


def test_perturbed_relative_poses_hold_the_target_at_vertex_zero():
    mech = _mech("1R")
    t = np.arange(8) / 8
    rel = perturbed_relative_poses(mech, t, np.full(8, 0.01), np.zeros(8))
    assert np.allclose(rel[:, 0], relative_poses(mech, t))
    # and the other vertices are the target turned about the joint in W, seen from the
    # driver: a follower point 20 mm from the axis moves 20 mm · 0.01 either way
    p = np.array([20.0, 0.0, 3.0, 1.0])
    d = np.linalg.norm((rel[:, 1:] @ p)[..., :3] - (rel[:, :1] @ p)[..., :3], axis=-1)
    assert d == pytest.approx(np.full((8, 2), 2 * 20.0 * np.sin(0.005)))


def test_arm_lengths_measure_from_the_axis_and_from_the_pivot():
    cen = np.array([[3.0, 4.0, 10.0]])
    rad = np.array([1.0])
    assert arm_lengths(_mech("1R"), cen, rad) == pytest.approx([6.0])
    assert arm_lengths(_mech("3R"), cen, rad) == pytest.approx([np.sqrt(125.0) + 1.0])


def test_windows_do_not_run_past_a_break_and_still_cover_every_step():
    # a piece on a straight path (every window could be one) near at every pose
    n = 40
    pos = np.zeros((n, 1, 3))
    pos[:, 0, 0] = np.arange(n)
    near = np.ones(n, bool)
    tol = np.full(n, 0.1)
    assert _windows(pos, near, tol) == [(0, n - 1)]
    brk = np.zeros(n, bool)
    brk[[10, 11, 25]] = True
    w = _windows(pos, near, tol, brk)
    assert w == [(0, 10), (10, 11), (11, 25), (25, n - 1)]
    # each step j → j+1 lies in some window
    for j in range(n - 1):
        assert any(a <= j and j + 1 <= b for a, b in w)


def test_path_gap_bounds_the_nearest_approach_between_two_poses():
    from synth.geometry.parts import _path_gap

    # a point passing a contact: 1 mm off at both poses, 2 mm apart; it can pass right
    # over it in between ((1 + 1 - 2) / 2 = 0), and a far pose does not hide that
    gap = np.array([[1.0, 1.0, 9.0]])
    step = np.array([[2.0, 0.5]])
    assert _path_gap(gap, step).tolist() == [[0.0, 0.0, 4.75]]
    assert _path_gap(np.full((1, 3), np.inf), step).tolist() == [[np.inf] * 3]


def test_the_play_carve_takes_no_contact_the_target_carve_leaves(synth_1r1t_dir):
    """On a real 1R1T follower (its 2-D envelope: turn and slide): the carve through the
    play sweeps more of the follower's pieces than the target carve does, yet no engaged
    contact's probe (0.25 mm behind c1, beyond the clearance the carve must leave) falls
    inside one of its hulls that the target carve's hulls leave outside. (With neither the
    CONTACT_NEAR_MM margin nor the bound on the path between poses, 7 of the 280 probes
    here are taken; on fig11 1R at 20 mm/unit the margin alone lost 2 contacts of pair 2,
    where a ridge piece passes a contact between two poses 2.2 mm apart.)"""
    import dataclasses

    from conftest import follower_plan
    from scipy.spatial import ConvexHull, cKDTree

    from synth.geometry.parts import _engaged, carve_cutter, contact_carrying

    mech, prm, pairs, plan = follower_plan(synth_1r1t_dir)
    prm = dataclasses.replace(prm, carve_poses=120, carve_play=1.0)
    engaged = [_engaged(mech, k, len(ps.c1)) for k, ps in enumerate(pairs)]
    c1 = np.concatenate([ps.c1[e] for ps, e in zip(pairs, engaged, strict=True)])
    n1 = np.concatenate([ps.n1[e] for ps, e in zip(pairs, engaged, strict=True)])
    probes = c1 - 0.25 * n1
    # the driver's material, for the carve's "near" test: around every c1 sample
    fill = np.concatenate([ps.c1 for ps in pairs])
    fine = contact_carrying(plan, prm.carve_poses)
    tree = cKDTree(probes)

    def inside(hulls) -> np.ndarray:
        hit = np.zeros(len(probes), bool)
        for h in hulls:
            v = h.to_mesh().vert_properties[:, :3]
            c = v.mean(axis=0)
            idx = tree.query_ball_point(c, float(np.linalg.norm(v - c, axis=1).max()))
            if idx:
                eq = ConvexHull(v).equations
                sd = (probes[idx] @ eq[:, :3].T + eq[:, 3]).max(axis=1)
                hit[np.asarray(idx)[sd < -1e-6]] = True
        return hit

    target, _, target_in_play = carve_cutter(
        mech, plan.carve, fill, dataclasses.replace(prm, carve_play=0.0), fine, c1
    )
    play, info, in_play = carve_cutter(mech, plan.carve, fill, prm, fine, c1)
    assert not target_in_play.any() and len(in_play) == len(play)
    assert info["play"]["windows"] == in_play.sum() > 0
    assert info["play"]["rotation_deg_max"] > 0 and info["play"]["slide_mm_max"] > 0
    assert info["play"]["some_fraction"] > 0.2
    tris = lambda hs: sum(h.num_tri() for h in hs)  # noqa: E731
    assert tris(play) > tris(target)
    taken_by_play, taken_by_target = inside(play), inside(target)
    assert not (taken_by_play & ~taken_by_target).any()


def test_the_play_carve_with_a_core_cuts_only_the_band_rims(synth_1r1t_dir) -> None:
    """With `--carve-play-core` the play carve cuts inside the bands' rims what the full
    play carve cuts there, and outside them the target carve still frees the follower at
    its target poses: the follower (not grown by the clearance) at every 10th carve pose
    overlaps none of it. Without the target windows of the play's (the first version)
    it overlaps, so the test can fail; and the play carve does reach beyond the rims on
    this mechanism (else the option would do nothing here)."""
    import dataclasses

    from conftest import follower_plan

    from synth.geometry.parts import (
        _engaged,
        band_rims,
        carve_cutter,
        carve_driver,
        contact_carrying,
        hull,
        plan_driver,
        subtract_batched,
        union,
    )

    mech, prm, pairs, plan = follower_plan(synth_1r1t_dir)
    prm = dataclasses.replace(prm, carve_poses=120, carve_play=1.0)
    c1 = np.concatenate([ps.c1[_engaged(mech, k, len(ps.c1))] for k, ps in enumerate(pairs)])
    pieces, fill, _ = plan_driver(pairs, prm)
    raw = pieces.solid()
    fine = contact_carrying(plan, prm.carve_poses)
    core = dataclasses.replace(prm, carve_play_core_mm=1.5)
    rims = band_rims(pairs, core, pieces)
    full_cut, _, full_play = carve_cutter(mech, plan.carve, fill, prm, fine, c1)
    cut, _, in_play = carve_cutter(mech, plan.carve, fill, core, fine, c1)
    kept = carve_driver(raw, cut, in_play, rims)
    full = carve_driver(raw, full_cut, full_play)
    target = subtract_batched(raw, [c for c, p in zip(cut, in_play, strict=True) if not p])
    # the first version: the play windows only at the play's poses
    twin = np.zeros(len(cut), bool)
    twin[:-1] = in_play[1:] & ~in_play[:-1]
    first = carve_driver(
        raw,
        [c for c, t in zip(cut, twin, strict=True) if not t],
        in_play[~twin],
        rims,
    )
    body = union([hull(p) for p in plan.pieces.points] + list(plan.plates))
    rel = relative_poses(mech, np.arange(0, prm.carve_poses, 10) / prm.carve_poses)

    def overlap(driver) -> float:
        return sum((body.transform(r[:3]) ^ driver).volume() for r in rel)

    vol = lambda m: m.volume()  # noqa: E731
    assert overlap(kept) < 1e-3
    assert overlap(first) > 1.0
    assert vol(kept ^ rims) == pytest.approx(vol(full ^ rims), abs=0.5)
    # outside the rims it keeps material the full play carve takes
    assert vol(kept - rims) - vol(full - rims) > 1.0
    assert vol(full) < vol(kept) < vol(target)


def test_the_connectors_play_carve_sweeps_them_through_the_whole_play(synth_1r1t_dir) -> None:
    """`carve_play_connectors`: every near (piece, pose) of a connector is swept through the
    whole play envelope, where the plain play carve keeps some of them at the target near
    holding contacts; the other pieces are swept as before, and the connectors' hulls
    take more of the driver's near points than the plain play carve's."""
    import dataclasses

    from conftest import follower_plan

    from synth.geometry.parts import _engaged, carve_cutter, contact_carrying

    mech, prm, pairs, plan = follower_plan(synth_1r1t_dir)
    prm = dataclasses.replace(prm, carve_poses=120, carve_play=1.0)
    c1 = np.concatenate([ps.c1[_engaged(mech, k, len(ps.c1))] for k, ps in enumerate(pairs)])
    fill = np.concatenate([ps.c1 for ps in pairs])
    fine = contact_carrying(plan, prm.carve_poses)
    plain, info, plain_in_play = carve_cutter(mech, plan.carve, fill, prm, fine, c1)
    conn = dataclasses.replace(prm, carve_play_connectors=True)
    swept, info_c, in_play = carve_cutter(mech, plan.carve, fill, conn, fine, c1)
    assert info["play"]["connectors_full_fraction"] < 1.0
    assert info_c["play"]["connectors_full_fraction"] == 1.0
    assert info_c["play"]["full_fraction"] > info["play"]["full_fraction"]
    assert in_play.sum() >= plain_in_play.sum()
    tris = lambda hs: sum(h.num_tri() for h in hs)  # noqa: E731
    assert tris(swept) > tris(plain)
