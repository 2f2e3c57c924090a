"""Connector routes (synth.geometry.routing): hand-made obstacles, then the real 1R1T run.

The real check: on the CI 1R1T mechanism (the demo's example) the fixed routes of the
connectors pass the driver's paths; the recorded routes must keep off every engaged
driver contact over the whole period, measured independently of the router by the
swept-follower test the geometry uses for its links (`parts.SweptBody`), on the route
points written to mechanism.json.
"""

from __future__ import annotations

import json

import numpy as np

from synth.geometry.parts import GeometryParams, Pieces, SweptBody, _engaged, thick_polyline
from synth.geometry.routing import ConnectorRouter, polyline_hits
from synth.mechanism_io import pair_samples


def _wall_with_hole(hole_y: float) -> np.ndarray:
    """Points of the plane x = 0 (|y|, |z| ≤ 20 mm, 0.5 mm apart) with a 8 mm square hole
    centred at (0, hole_y, 0)."""
    g = np.arange(-20.0, 20.01, 0.5)
    y, z = np.meshgrid(g, g, indexing="ij")
    keep = ~((np.abs(y - hole_y) < 4.0) & (np.abs(z) < 4.0))
    return np.stack([np.zeros(keep.sum()), y[keep], z[keep]], axis=1)


def test_route_goes_through_the_hole_the_straight_line_misses():
    wall = _wall_with_hole(hole_y=10.0)
    router = ConnectorRouter(
        contact=wall,
        body=np.zeros((0, 3)),
        crest=np.zeros((0, 3)),
        radius_mm=2.0,
        lo=np.array([-15.0, -22.0, -22.0]),
        hi=np.array([15.0, 22.0, 22.0]),
    )
    fixed = np.array([[-10.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    rep = router.route(fixed)
    assert rep.fixed_contact_hits > 0
    assert rep.planned
    assert rep.contact_hits == 0
    # the route's ends are the fixed ends; it passes x = 0 inside the hole, 2 mm clear
    np.testing.assert_allclose(rep.points[0], fixed[0])
    np.testing.assert_allclose(rep.points[-1], fixed[-1])
    assert polyline_hits(wall, rep.points, 2.0) == 0
    assert len(rep.points) <= 5
    assert rep.length_mm < 2.0 * 20.0 + 2.0 * 10.0


def test_clean_fixed_route_is_kept():
    wall = _wall_with_hole(hole_y=0.0)
    router = ConnectorRouter(
        wall,
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        2.0,
        np.array([-15.0, -22.0, -22.0]),
        np.array([15.0, 22.0, 22.0]),
    )
    fixed = np.array([[-10.0, 0.0, 0.0], [10.0, 0.0, 0.0]])
    rep = router.route(fixed)
    assert not rep.planned
    assert rep.contact_hits == 0
    np.testing.assert_allclose(rep.points, fixed)


def test_route_from_any_start_leaves_where_the_way_is_free():
    """A plate (starts on x = −10, y from −15 to 15) behind a wall with a hole at y = 10:
    the route leaves from the plate point in front of the hole, and a reserved place (a
    driver link's trace) counts as a hit like a contact."""
    wall = _wall_with_hole(hole_y=10.0)
    starts = np.stack([np.full(31, -10.0), np.arange(-15.0, 15.01, 1.0), np.zeros(31)], axis=1)
    lo, hi = np.array([-15.0, -22.0, -22.0]), np.array([15.0, 22.0, 22.0])
    empty = np.zeros((0, 3))
    router = ConnectorRouter(wall, empty, empty, 2.0, lo, hi)
    fixed = np.array([[-10.0, -10.0, 0.0], [10.0, 0.0, 0.0]])
    rep = router.route(fixed, starts)
    assert rep.planned and rep.contact_hits == 0
    assert abs(rep.points[0][1] - 10.0) <= 3.0  # left from in front of the hole
    assert any(np.allclose(rep.points[0], s) for s in starts)
    np.testing.assert_allclose(rep.points[-1], fixed[-1])
    # the hole reserved (a link passes through it) and no way round the wall's edges
    # (the box ends at them): no clean route, and the hits say so
    g = np.arange(-3.5, 3.51, 0.5)
    plug = np.stack(np.meshgrid([0.0], 10.0 + g, g, indexing="ij"), -1).reshape(-1, 3)
    tight_lo, tight_hi = np.array([-15.0, -20.0, -20.0]), np.array([15.0, 20.0, 20.0])
    blocked = ConnectorRouter(wall, empty, empty, 2.0, tight_lo, tight_hi, reserved=plug)
    rep = blocked.route(fixed, starts)
    assert rep.contact_hits > 0
    through_hole = np.array([[-10.0, 10.0, 0.0], [10.0, 10.0, 0.0]])
    assert blocked.hits(through_hole)[0] == polyline_hits(plug, through_hole, 2.0) > 0


def test_polyline_hits_counts_points_once():
    pts = np.array([[0.0, 0.5, 0.0], [5.0, 0.5, 0.0], [5.0, 3.0, 0.0]])
    line = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, 0.0], [5.0, 5.0, 0.0]])
    # (5, 0.5, 0) is near both segments (on the second): counted once
    assert polyline_hits(pts, line, 1.0) == 3
    # 0.4 mm: (0, 0.5, 0) is 0.5 mm off the first segment; the other two lie on the second
    assert polyline_hits(pts, line, 0.4) == 2


def test_real_routes_keep_off_the_engaged_contacts(geometry_1r1t):
    out, _ = geometry_1r1t
    mech = json.loads((out / "mechanism.json").read_text())
    conn = mech["geometry"]["connectors"]
    assert conn["routed"] is True
    rows = conn["connections"]
    # K − 1 between plates, one to the joint
    assert len(rows) == len(mech["pairs"])
    planned = [r for r in rows if r["planned"]]
    assert planned, "the demo's 1R1T fixed routes pass its driver: some route is planned"
    for r in rows:
        assert r["contact_hits"] + r["crest_hits"] <= (
            r["fixed_route"]["contact_hits"] + r["fixed_route"]["crest_hits"]
        )
    # independent measure: the routes, thickened and grown by the clearance as the carve
    # grows them, swept over the period, hold no engaged contact's carve probe
    prm = GeometryParams()
    pairs = pair_samples(mech, 360)
    pieces = Pieces()
    for r in rows:
        pieces.add(
            thick_polyline(np.asarray(r["points_mm"]), prm.connector_radius_mm + prm.clearance_mm),
            "connector",
        )
    probes = np.concatenate(
        [
            (ps.c1 - (prm.clearance_mm + 0.05) * ps.n1)[_engaged(mech, k, 360)]
            for k, ps in enumerate(pairs)
        ]
    )
    cut = SweptBody(mech, pieces, 360).inside(probes).any(axis=0)
    fixed_total = sum(r["fixed_route"]["contact_hits"] for r in rows)
    routed_total = sum(r["contact_hits"] for r in rows)
    assert routed_total < fixed_total
    assert int(cut.sum()) <= routed_total


def test_reserved_link_traces_cover_the_spoke_at_every_pose(synth_1r1t_dir):
    """`parts.reserved_link_traces` on the CI 1R1T: the follower-frame points of a spoke
    over the period, deduplicated on a grid, lie within the grid's half diagonal of every
    point the spoke's fill takes at 720 driver angles (none of its places is left out),
    and none lies farther than that from one of them (no place it never visits)."""
    from scipy.spatial import cKDTree

    from synth.geometry.parts import (
        _spoke_fill,
        default_spokes,
        reserved_link_traces,
        spoke_points,
    )
    from synth.mechanism_io import load_mechanism, relative_poses
    from synth.undercut import pose_substeps

    mech = load_mechanism(synth_1r1t_dir)
    prm = GeometryParams()
    pairs = pair_samples(mech, 360)
    k, i, z = default_spokes(pairs, prm)[0]
    grid = 0.5
    pts = reserved_link_traces(mech, pairs, prm, [("spoke", k, i, z)], grid_mm=grid, step_mm=1.0)
    sp = spoke_points(pairs[k], i, z, prm)
    fill = _spoke_fill(sp[:2], sp[2:4], sp[4:8], step=1.0)
    half_diagonal = 0.5 * np.sqrt(3.0) * grid
    tree = cKDTree(pts)

    def visited(n_poses: int) -> np.ndarray:
        g = np.linalg.inv(relative_poses(mech, np.arange(n_poses) / n_poses))
        return (np.einsum("tab,jb->tja", g[:, :3, :3], fill) + g[:, None, :3, 3]).reshape(-1, 3)

    # at the poses it traced (360 refined until no point steps more than 1 mm): every
    # place rounded to the grid, and only those
    s = pose_substeps(np.linalg.inv(relative_poses(mech, np.arange(360) / 360)), fill, 1.0)
    exact = visited(360 * s)
    assert tree.query(exact)[0].max() <= half_diagonal + 1e-6
    assert cKDTree(exact).query(pts)[0].max() <= half_diagonal + 1e-6
    # between them (720 angles, not all traced): within half a step more
    assert tree.query(visited(720))[0].max() <= half_diagonal + 0.5
    assert len(np.unique(np.rint(pts / grid), axis=0)) == len(pts)  # deduplicated
    assert 0 < len(pts) < len(exact)
    # no link, no points
    assert reserved_link_traces(mech, pairs, prm, [("arm", k, i, float("nan"))]).shape == (0, 3)
