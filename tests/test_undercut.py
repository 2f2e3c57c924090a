"""Carve survival of the designed contacts (synth.undercut) on a real synthesis."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import synthesize_example

from synth.mechanism_io import (
    PairSamples,
    driver_poses,
    follower_poses,
    load_mechanism,
    mechanism_motion,
    pair_samples,
    relative_poses,
)
from synth.undercut import (
    RIDGE_ACROSS_MM,
    RIDGE_ALONG_MM,
    TOLERANCE_MM,
    band_plate,
    carve_depth,
    carved_closure,
    crest_cover_depth,
    own_band_alive,
)


def _printed_plate(ps, grow: float = 0.0):
    """The plate `mpcmech geometry` prints for band ps (grown by `grow`), as a trimesh
    mesh."""
    import trimesh

    from synth.geometry.parts import GeometryParams, plate_solid

    solid, _, _ = plate_solid(ps, GeometryParams(), grow=grow)
    m = solid.to_mesh()
    return trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts))


def _brute_depth(mech, k_drv: int, k_ridge: int, j: int, n: int, fine: int = 8) -> float:
    """Deepest the probe of driver contact j of pair k_drv (c1 − c·n1, where the carved
    surface lies) gets inside band k_ridge grown by the clearance c, pose by pose at
    `fine` exact poses per sample interval (the motion itself, not interpolated): the
    ridge against a 4× finer crest, with the grown section ellipse evaluated directly; the
    plate as the signed distance to the printed plate's mesh grown by c."""
    import trimesh

    from synth.undercut import CLEARANCE_MM as c

    motion = mechanism_motion(mech)
    samples = pair_samples(mech, n, motion)
    drv = samples[k_drv]
    crest = pair_samples(mech, 4 * n, motion)[k_ridge]
    plate = _printed_plate(samples[k_ridge], grow=c)
    a, b = RIDGE_ALONG_MM + c, RIDGE_ACROSS_MM + c
    q = drv.c1[j] - c * drv.n1[j]
    best = -np.inf
    zs = []
    for i in range(n * fine):
        if k_drv == k_ridge and i == j * fine:
            continue
        t = np.array([i / (n * fine)])
        pose = np.linalg.inv(follower_poses(mech, t)[0]) @ driver_poses(mech, t)[0]
        z = pose[:3, :3] @ q + pose[:3, 3]
        zs.append(z)
        m = int(np.argmin(np.linalg.norm(crest.c2 - z, axis=1)))
        d = z - crest.c2[m]
        u = float(d @ crest.n2[m])
        w = float(d @ np.cross(crest.t2[m], crest.n2[m]))
        if abs(w) < b:
            best = max(best, a * np.sqrt(1 - (w / b) ** 2) - abs(u - RIDGE_ALONG_MM))
    sd = trimesh.proximity.signed_distance(plate, np.asarray(zs))  # > 0 inside
    if (sd > 0).any():
        best = max(best, float(sd.max()))
    return best


def test_carve_survival_measures_the_section_and_plate_geometry_builds():
    # synth.undercut mirrors the part dimensions; a change on one side only would make the
    # search keep contacts the printed driver loses (or drop ones it keeps)
    from synth.geometry.parts import GeometryParams
    from synth.undercut import CLEARANCE_MM, PLATE_HUB_MM, PLATE_THICKNESS_MM, PLATE_WEB_MM

    prm = GeometryParams()
    assert CLEARANCE_MM == prm.clearance_mm
    assert (RIDGE_ALONG_MM, RIDGE_ACROSS_MM, PLATE_THICKNESS_MM) == (
        prm.ridge_along_mm,
        prm.ridge_across_mm,
        prm.plate_thickness_mm,
    )
    assert (PLATE_WEB_MM, PLATE_HUB_MM) == (prm.plate_web_mm, prm.plate_hub_mm)


def _assert_depth_is_signed_distance(plate, mesh, rng) -> None:
    """`plate.depth` against the signed distance to `mesh`, on points scattered through
    and around the plate."""
    import trimesh

    o = plate.outline
    allp = np.concatenate(o.polygons)
    xy = rng.uniform(allp.min(axis=0) - 0.5, allp.max(axis=0) + 0.5, size=(3000, 2))
    u = rng.uniform(-plate.half - 0.5, plate.half + 0.5, size=3000)
    z = o.core + xy[:, :1] * o.e1 + xy[:, 1:] * o.e2 + u[:, None] * o.normal
    sd = trimesh.proximity.signed_distance(mesh, z)
    got = plate.depth(z)
    inside = sd > 0.02
    outside = sd < -0.02
    assert inside.sum() > 100 and outside.sum() > 100
    assert np.all(got[inside] > 0) and np.all(~(got[outside] > 0))
    # the rim is an offset polygon resampled at 0.05 mm: depth within 0.03 mm
    assert np.max(np.abs(got[inside] - sd[inside])) < 0.03


def test_plate_depth_is_the_printed_plates_signed_distance(synth_1r1t_dir):
    """`Plate.depth` (the search's plate test) against the plate solid geometry prints."""
    from synth.undercut import CLEARANCE_MM

    mech = load_mechanism(synth_1r1t_dir)
    rng = np.random.default_rng(1)
    for ps in pair_samples(mech, 360):
        _assert_depth_is_signed_distance(band_plate(ps), _printed_plate(ps), rng)
        # as the carve sees it (the search's test): grown by the clearance
        grown = band_plate(ps, grow=CLEARANCE_MM)
        _assert_depth_is_signed_distance(grown, _printed_plate(ps, CLEARANCE_MM), rng)


def _round_band(r_mm: float = 15.0, n: int = 360) -> PairSamples:
    """A planar circular band of radius r_mm at z = 10 mm, n2 towards its centre: a loop
    wide enough for the plate's ring web to open (the synthesized 1R1T loops are too
    narrow)."""
    a = 2 * np.pi * np.arange(n) / n
    c2 = np.stack([r_mm * np.cos(a), r_mm * np.sin(a), np.full(n, 10.0)], -1)
    n2 = -np.stack([np.cos(a), np.sin(a), np.zeros(n)], -1)
    t2 = np.stack([-np.sin(a), np.cos(a), np.zeros(n)], -1)
    return PairSamples(
        t=np.arange(n) / n, c2=c2, n2=n2, t2=t2, c1=c2, n1=n2, t1=t2, p=c2, n=n2,
        z_band=(9.0, 11.0),
    )  # fmt: skip


def test_web_plate_is_a_ring_with_hub_and_ribs_as_printed():
    import trimesh

    from synth.geometry.parts import GeometryParams, plate_solid, plate_web
    from synth.geometry.sweeps import plate_outline
    from synth.undercut import Plate

    prm = GeometryParams()
    ps = _round_band()
    rng = np.random.default_rng(2)
    for ribs in ((), (0.0, 120.0, 240.0)):
        o = plate_outline(ps, RIDGE_ALONG_MM, web=plate_web(prm, ribs))
        plate = Plate(o)
        solid, _, _ = plate_solid(ps, prm, ribs_deg=ribs)
        m = solid.to_mesh()
        mesh = trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts))
        assert mesh.is_watertight
        _assert_depth_is_signed_distance(plate, mesh, rng)

        # ridge base at r = 15 − 2.4: the ring spans r ∈ [12.6 − 2.0, 12.6 + 0.3]; the
        # hub r < 3.5; between them only the ribs
        def at(r, deg, o=o):
            q = np.radians(deg)
            return o.core + r * (np.cos(q) * o.e1 + np.sin(q) * o.e2)

        assert plate.depth(at(11.5, 45.0)) > 0 and plate.depth(at(2.0, 45.0)) > 0
        assert not plate.depth(at(7.0, 60.0)) > 0
        assert (plate.depth(at(7.0, 0.0)) > 0) == bool(ribs)
    # the search's plate is the ring and hub without ribs
    assert len(band_plate(ps).outline.polygons) == 3  # ring (outer, hole) and hub


def test_carve_depth_matches_a_pose_by_pose_measurement(synth_1r1t_dir):
    # The model tests the period between the N samples too (interpolated poses, no probe
    # stepping more than CARVE_STEP_MM); the reference poses the motion exactly 8× per
    # sample interval. At N = 120 a probe steps up to a few mm per sample, so a model
    # testing the samples alone passes through plates and ridges the carve cuts with.
    mech = load_mechanism(synth_1r1t_dir)
    n = 120
    depth = carve_depth(mech, n)
    rng = np.random.default_rng(0)
    # six contacts where the measure is near its threshold (within 1 mm), two anywhere
    near = np.argwhere(depth > -1.0)
    picks = [tuple(near[i]) for i in rng.choice(len(near), size=6, replace=False)]
    picks += [tuple(int(rng.integers(m)) for m in depth.shape) for _ in range(2)]
    compared = 0
    for kd, kr, j in picks:
        ref = _brute_depth(mech, int(kd), int(kr), int(j), n)
        got = depth[kd, kr, j]
        # The measure is used by its sign against the tolerance: compared where either is
        # within 1 mm of the surface (far outside the section the ellipse formula is no
        # distance, and the nearest crest samples of N and 4N samples differ by more).
        # Nearest-sample error ≤ ~0.1 mm there.
        if max(ref, got) > -1.0:
            assert abs(ref - got) < 0.15, (kd, kr, j, ref, got)
            compared += 1
    assert compared >= 6


def test_interpolated_poses_follow_the_motion_between_samples(synth_1r1t_dir):
    # refine_poses fills the poses between two samples by slerp and linear translation;
    # the carve model's probes must lie where the exact motion puts them (≪ its 0.05 mm
    # tolerance), or the refinement would test a different path than the carve cuts
    from synth.undercut import pose_substeps, probe, refine_poses

    mech = load_mechanism(synth_1r1t_dir)
    n = 360  # the synthesis' and the check's sampling
    ps = pair_samples(mech, n)
    q = np.concatenate([probe(p.c1, p.n1) for p in ps])
    g = np.linalg.inv(relative_poses(mech, np.arange(n) / n))
    s = pose_substeps(g, q)
    assert s > 1  # this mechanism at N = 360 needs poses between the samples
    fine = refine_poses(g, s)
    assert fine.shape == (n * s, 4, 4)
    assert np.allclose(fine[::s], g)  # the samples themselves are kept
    exact = np.linalg.inv(relative_poses(mech, np.arange(n * s) / (n * s)))
    za = np.einsum("tab,pb->tpa", fine[:, :3, :3], q) + fine[:, None, :3, 3]
    zb = np.einsum("tab,pb->tpa", exact[:, :3, :3], q) + exact[:, None, :3, 3]
    assert np.linalg.norm(za - zb, axis=-1).max() < 0.01
    # and the refined poses step no probe further than asked
    step = np.linalg.norm(np.roll(za, -1, axis=0) - za, axis=-1).max()
    assert step <= 0.25 + 1e-9


def test_mechanism_json_reports_the_carved_closure(synth_1r1t_dir):
    mech = load_mechanism(synth_1r1t_dir)
    carved = mech["metrics"]["carved"]
    alive = np.asarray(carved["alive"], dtype=bool)
    assert alive.shape == (len(mech["pairs"]), carved["samples"])
    for p, a in zip(carved["pairs"], alive, strict=True):
        assert abs(p["lost_fraction"] - (1 - a.mean())) < 1e-12
    assert abs(carved["lost_fraction_any"] - (1 - alive.all(axis=0).mean())) < 1e-12
    # Leaving contacts out can only shrink the hull: never better than as designed.
    assert carved["E_valiTime"] <= mech["metrics"]["E_valiTime"] + 1e-12
    if carved["lost_fraction_any"] == 0.0:
        assert carved["E_valiTime"] == mech["metrics"]["E_valiTime"]


def test_the_check_reuses_the_stored_carve_only_for_the_same_mechanism(synth_1r1t_dir):
    # `mpcmech check` takes metrics.carved from the file when this model measured this
    # mechanism at the check's samples; what it reuses must be what it would compute
    import copy

    from synth.undercut import carve_fingerprint, carved_closure, stored_or_carved_closure

    mech = load_mechanism(synth_1r1t_dir)
    stored = mech["metrics"]["carved"]
    n = stored["samples"]
    assert stored["fingerprint"] == carve_fingerprint(mech, n)
    assert stored_or_carved_closure(mech, n) is stored
    fresh = carved_closure(mech, n)
    assert fresh["alive"] == stored["alive"] and fresh["driver_kept"] == stored["driver_kept"]
    assert fresh["E_valiTime"] == stored["E_valiTime"]
    # another sampling, a moved control point, another driver distance: measured again
    assert stored_or_carved_closure(mech, n // 2)["samples"] == n // 2
    moved = copy.deepcopy(mech)
    moved["pairs"][0]["c2_control_points"][0][0] += 0.5
    assert carve_fingerprint(moved, n) != stored["fingerprint"]
    redone = stored_or_carved_closure(moved, n)
    assert redone is not stored and redone["fingerprint"] == carve_fingerprint(moved, n)
    far = copy.deepcopy(mech)
    far["driver"]["axis_point"][0] += 1.0
    assert carve_fingerprint(far, n) != stored["fingerprint"]


def test_carve_aware_result_is_in_form_closure_with_the_contacts_the_carve_leaves(
    wide_loops_1r,
):
    """The search accepts a mechanism only if the contacts the carve leaves (no ridge or
    plate sweeps through them, no ridge buries their crest) keep the follower in form
    closure; mechanism.json says which contacts those are."""
    mech = wide_loops_1r
    assert mech["status"] == "ok", mech.get("reason")
    assert mech["metrics"]["carved"]["lost_fraction_any"] > 0.0  # the carve does cut
    carved = mech["metrics"]["carved"]
    assert carved["E_valiTime"] == 1.0
    assert carved["E_maxDist"] <= -mech["metrics"]["epsilon"]
    engaged = np.asarray(mech["samples"]["engaged"], dtype=bool)  # the driver keeps them
    assert engaged.shape == (len(mech["pairs"]), len(mech["samples"]["t"]))
    assert np.array_equal(engaged, np.asarray(carved["driver_kept"], dtype=bool))
    # a contact counts for the closure where the driver keeps it and no ridge buries its
    # crest on the follower
    from synth.undercut import crests_buried

    buried = crests_buried(pair_samples(mech, len(mech["samples"]["t"])))
    alive = np.asarray(carved["alive"], dtype=bool)
    assert np.array_equal(alive, engaged & ~buried)
    for p, b in zip(carved["pairs"], buried, strict=True):
        assert p["crest_buried_fraction"] == float(b.mean())
    # recomputed from the file alone, as the geometry check does
    again = carved_closure(mech, len(mech["samples"]["t"]))
    assert np.array_equal(np.asarray(again["alive"], dtype=bool), alive)
    assert again["E_valiTime"] == carved["E_valiTime"]


def test_search_cross_band_masks_agree_with_the_reported_carve(synth_1r1t_dir):
    """The search's on-demand masks (other bands' ridges and plates) are the reported
    carve depth."""
    from synth.search import _CrossCarve

    mech = load_mechanism(synth_1r1t_dir)
    n = 120
    ps = pair_samples(mech, n)
    t = np.arange(n) / n
    g = np.linalg.inv(relative_poses(mech, t))
    idx = np.arange(0, n, 3)
    cross = _CrossCarve([[p] for p in ps], g, idx)
    depth = carve_depth(mech, n)
    k = len(ps)
    for a in range(k):
        for b in range(k):
            if a == b:
                continue
            expect = depth[a, b, idx] <= TOLERANCE_MM
            assert np.array_equal(cross.mask(a, 0, b, 0), expect), (a, b)
    # the own-ridge mask of the search is the diagonal of the same measurement, but its
    # poses between the samples are sub-stepped for this pair's probes alone, the report's
    # for every pair's (`pose_substeps`; both ≤ CARVE_STEP_MM of probe travel apart). A
    # depth read at 0.25 mm steps across the 1.4 mm-radius ridge is good to about
    # 0.125² / (2 · 1.4) ≈ 0.006 mm, so only samples that close to the tolerance may
    # differ (on the 2026-12-24 machine's 1R1T one did: 0.0516 mm reported)
    for a in range(k):
        own = own_band_alive(ps[a].c1, ps[a].n1, ps[a].c2, ps[a].n2, ps[a].t2, g)
        buried = crest_cover_depth(ps[a].c2, ps[a], own=True) > TOLERANCE_MM
        expect = (depth[a, a] <= TOLERANCE_MM) & ~buried
        edge = np.abs(depth[a, a] - TOLERANCE_MM) < 0.006
        assert np.array_equal(own[~edge], expect[~edge]), a
        assert (own != expect).sum() <= max(1, 0.02 * len(own)), a


@pytest.fixture(scope="module")
def wide_loops_1r(tmp_path_factory):
    """A real carve-aware 1R synthesis at 20 mm per unit with loops up to 2π units: plates
    wide enough that their ring web opens."""
    from dataclasses import replace

    from synth.search import SearchSettings, carve_aware_settings

    s = carve_aware_settings(SearchSettings(dx_values=(5.0,), unit_mm=20.0, workers=2, seed=0))
    cand = replace(s.candidate, arm_min_mm=6.0, length_min=np.pi / 2, length_max=2 * np.pi)
    settings = replace(s, candidate=cand)
    out = tmp_path_factory.mktemp("wide") / "1r"
    synthesize_example("fig11_nonuniform_1r", settings, out)
    return load_mechanism(out)


def test_ribs_keep_every_engaged_contact_the_ring_keeps(wide_loops_1r):
    # choose_ribs places each plate's ribs where no engaged driver contact passes: with
    # the ribs in the plate (Plate.depth, an independent point test), no engaged contact
    # is lost that the ring and hub alone kept
    from synth.geometry.parts import (
        GeometryParams,
        choose_ribs,
        crest_keepout,
        plate_anchor,
        plate_web,
    )
    from synth.geometry.sweeps import plate_outline
    from synth.undercut import CLEARANCE_MM, Plate, probe

    mech, prm = wide_loops_1r, GeometryParams()
    c = CLEARANCE_MM
    pairs = pair_samples(mech, 360)
    ribs, report = choose_ribs(mech, pairs, prm)
    assert len(ribs) == len(pairs) and all(ribs)
    opened = 0
    g = np.linalg.inv(relative_poses(mech, np.arange(360) / 360))
    for k, ps in enumerate(pairs):
        ring = band_plate(ps, grow=c)  # as the carve sees it: grown by the clearance
        opened += len(band_plate(ps).outline.polygons) > 1
        web = plate_web(prm, ribs[k])
        # the plate as printed (`parts.plate_solid`: the crest keep-outs cut from the ring)
        printed = plate_outline(ps, RIDGE_ALONG_MM, c, web=web, crest_keepout_mm=crest_keepout(prm))
        with_ribs = Plate(printed, ring.half * 2)
        assert report[k]["contact_hits"] == [0] * len(ribs[k]), report[k]
        for kd, drv in enumerate(pairs):
            alive = np.asarray(mech["metrics"]["carved"]["driver_kept"][kd], bool)
            q = probe(drv.c1[alive], drv.n1[alive])
            z = np.einsum("tab,jb->tja", g[:, :3, :3], q) + g[:, None, :3, 3]
            if kd == k:  # the designed touch itself is on the ridge (its neighbours
                # too, but a rib under a crest on the plate's face carves them as well)
                j = np.flatnonzero(alive)
                z = z[np.arange(360)[:, None] != j[None, :]]
            kept = ~(ring.depth(z) > TOLERANCE_MM)
            assert not (with_ribs.depth(z)[kept] > TOLERANCE_MM).any(), (k, kd)
        # the connectors leave the plate at the joint axis, in the plate's plane
        a = plate_anchor(ring.outline.core, ring.outline.normal, "1R")
        assert a[0] == a[1] == 0.0
        assert abs((a - ring.outline.core) @ ring.outline.normal) < 1e-9
    assert opened >= 1  # at least one plate is a ring, not a filled slab


def test_a_plate_the_crest_keepouts_empty_holds_no_point():
    """A short, strongly tilted loop (carve-aware fig11 at 5 mm/unit) can leave its plate
    no area outside the crest keep-outs; the survival test must then count no plate there
    instead of failing (it raised in cKDTree before 2026-12-19, third session)."""
    import manifold3d as m3

    from synth.geometry.sweeps import PlateOutline
    from synth.undercut import Plate

    e = np.eye(3)
    plate = Plate(PlateOutline(np.zeros(3), e[2], e[0], e[1], m3.CrossSection(), []))
    z = np.random.default_rng(0).uniform(-3, 3, (50, 3))
    assert np.all(np.isneginf(plate.depth(z)))


def _loop_samples(c2: np.ndarray, n2: np.ndarray) -> PairSamples:
    """A hand-made crest loop (follower frame, mm) with its unit tangents."""
    t2 = np.roll(c2, -1, axis=0) - np.roll(c2, 1, axis=0)
    t2 /= np.linalg.norm(t2, axis=1, keepdims=True)
    z = np.zeros_like(c2)
    return PairSamples(np.arange(len(c2)) / len(c2), c2, n2, t2, z, z, z, c2, n2, (0.0, 0.0))


def _stadium(gap_mm: float, length_mm: float = 10.0, step_mm: float = 0.05) -> np.ndarray:
    """A stadium loop in the xy plane: straight branches `gap_mm` apart, round ends."""
    r = 0.5 * gap_mm
    perim = 2 * length_mm + 2 * np.pi * r
    s = np.arange(0.0, perim, step_mm)
    pts = []
    for si in s:
        if si < length_mm:
            pts.append([si, -r])
        elif si < length_mm + np.pi * r:
            a = (si - length_mm) / r - 0.5 * np.pi
            pts.append([length_mm + r * np.cos(a), r * np.sin(a)])
        elif si < 2 * length_mm + np.pi * r:
            pts.append([length_mm - (si - length_mm - np.pi * r), r])
        else:
            a = (si - 2 * length_mm - np.pi * r) / r + 0.5 * np.pi
            pts.append([r * np.cos(a), r * np.sin(a)])
    p = np.asarray(pts)
    return np.column_stack([p, np.zeros(len(p))])


def _printed_ridge_depth(ps: PairSamples, pts: np.ndarray) -> np.ndarray:
    """Signed depth (mm, > 0 inside) of `pts` in the ridge the geometry stage prints on
    `ps`: hulls of consecutive half-ellipse sections, unioned by manifold3d."""
    import trimesh

    from synth.geometry import sweeps
    from synth.geometry.parts import hull, union

    sec = sweeps.ridge_section_points(ps, slice(None), RIDGE_ALONG_MM, RIDGE_ACROSS_MM)
    n = len(sec)
    solid = union([hull(np.concatenate([sec[i], sec[(i + 1) % n]])) for i in range(n)])
    m = solid.to_mesh()
    mesh = trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts))
    return trimesh.proximity.signed_distance(mesh, pts)


def test_a_hairpin_loop_buries_its_own_crest_where_the_printed_ridge_does():
    from synth.undercut import crest_cover_depth, crests_buried

    # the ridge on the loop's rim (n2 in the plane, into the loop): branches 1 mm apart
    # are closer than the ridge reaches inward (2 × 2.4 mm), so each buries the other
    c2 = _stadium(1.0)
    # into the loop: towards the nearest point of its centre line (0..10 mm on x)
    axis = np.column_stack([np.clip(c2[:, 0], 0.0, 10.0), np.zeros((len(c2), 2))])
    inward = (axis - c2) / np.linalg.norm(axis - c2, axis=1, keepdims=True)
    ps = _loop_samples(c2, inward)
    depth = crest_cover_depth(ps.c2, ps, own=True)
    buried = crests_buried([ps])[0]
    printed = _printed_ridge_depth(ps, ps.c2)
    in_print = printed > TOLERANCE_MM
    # the branches: every crest buried, in the model and in the printed ridge
    mid = (c2[:, 0] > 1.0) & (c2[:, 0] < 9.0)
    assert buried[mid].all() and in_print[mid].all()
    assert (depth[mid] > 0.5).all()  # 1.0 mm along n2 on the straight branches
    agree = (buried == in_print).mean()
    assert agree >= 0.95

    # a round loop 10 mm across with the same ridge: no crest buried, none in the print
    a = np.linspace(0, 2 * np.pi, 628, endpoint=False)
    ring = np.column_stack([5 * np.cos(a), 5 * np.sin(a), np.zeros_like(a)])
    ps_ring = _loop_samples(ring, -ring / 5.0)
    assert not crests_buried([ps_ring]).any()
    assert (_printed_ridge_depth(ps_ring, ring) <= TOLERANCE_MM).all()

    # the ridge standing out of the loop's plane (n2 = −z): side by side 1 mm apart the
    # ridges merge below their crests, but no crest is inside the other ridge
    up = np.tile([0.0, 0.0, -1.0], (len(c2), 1))
    ps_up = _loop_samples(c2, up)
    assert not crests_buried([ps_up])[0][mid].any()
    assert (_printed_ridge_depth(ps_up, c2[mid]) <= TOLERANCE_MM).all()


def test_carve_aware_pools_drop_loops_that_bury_their_crests():
    # SearchSettings.max_crest_buried: the same first wave of solves (same seeds, nothing
    # to avoid yet) with and without the filter; the filtered pool is exactly the
    # unfiltered one less the candidates buried over more than the bound
    from dataclasses import replace
    from pathlib import Path

    from synth.motion import load_motion
    from synth.search import (
        SearchSettings,
        _crest_buried,
        _kinematics,
        _Pools,
        carve_aware_settings,
        default_band_height,
    )

    root = Path(__file__).resolve().parents[1]
    motion = load_motion(root / "examples" / "rocker_slide_1r1t.yaml")
    base = carve_aware_settings(SearchSettings(unit_mm=10.0, seed=0, workers=1))
    base = replace(base, max_attempts=4, probe_attempts=4, pool_size=4)
    h = default_band_height(motion.cls)
    band = (-0.5 * h, 0.5 * h)
    kept = {}
    for bound in (1.0, 0.10):
        s = replace(base, max_crest_buried=bound)
        kept[bound] = _Pools(motion, s, None, lambda msg: None).pool(5.0, band, 0)
    kin = _kinematics(motion, 5.0, base.samples, base.unit_mm)
    frac = [float(_crest_buried(kin, c, base.unit_mm).mean()) for c in kept[1.0]]
    assert len(kept[1.0]) >= 2
    assert any(f > 0.10 for f in frac)  # these rocking loops do bury their crests
    expect = [c for c, f in zip(kept[1.0], frac, strict=True) if f <= 0.10]
    assert [c.x.tobytes() for c in kept[0.10]] == [c.x.tobytes() for c in expect]


def test_the_ridge_of_a_hairpins_other_branch_counts_in_front_of_a_crest():
    # On a hairpin narrower than the ridge reaches, each branch's printed ridge stands out
    # beyond the other branch's crest: a driver point just in front of one crest is inside
    # the other branch's ridge although its nearest crest sample is on its own branch
    # (whose section alone leaves it outside). depth_in_ridge must see it as the printed
    # ridge does (t9b's 1R1T: 36 engaged contacts the nearest section kept, carved).
    from synth.undercut import depth_in_ridge, fold_samples

    c2 = _stadium(1.0)
    axis = np.column_stack([np.clip(c2[:, 0], 0.0, 10.0), np.zeros((len(c2), 2))])
    inward = (axis - c2) / np.linalg.norm(axis - c2, axis=1, keepdims=True)
    ps = _loop_samples(c2, inward)
    mid = (c2[:, 0] > 2.0) & (c2[:, 0] < 8.0)
    assert fold_samples(c2, 10.0)[mid].all()
    # in front of the straight branches' crests, 0.1-1.2 mm out of the loop
    s = np.linspace(0.1, 1.2, 12)
    front = (c2[mid][:, None, :] - s[None, :, None] * inward[mid][:, None, :]).reshape(-1, 3)
    printed = _printed_ridge_depth(ps, front)
    model = depth_in_ridge(front, ps, RIDGE_ALONG_MM, RIDGE_ACROSS_MM)
    inside = printed > TOLERANCE_MM
    assert inside.mean() > 0.5  # the other branch's ridge reaches 1.4 mm past this crest
    assert (model[inside] > 0.0).all()
    clear = printed < -TOLERANCE_MM
    assert not (model[clear] > TOLERANCE_MM).any()

    # a round loop 10 mm across: its far side is within the fold test's reach (so every
    # section is tried), and the points in front of its crest stay outside
    a = np.linspace(0, 2 * np.pi, 628, endpoint=False)
    ring = np.column_stack([5 * np.cos(a), 5 * np.sin(a), np.zeros_like(a)])
    ps_ring = _loop_samples(ring, -ring / 5.0)
    assert not fold_samples(ring, 6.0).any()
    out = (ring[:, None, :] * (1.0 + s[None, :, None] / 5.0)).reshape(-1, 3)
    assert (depth_in_ridge(out, ps_ring, RIDGE_ALONG_MM, RIDGE_ACROSS_MM) <= 0.0).all()
