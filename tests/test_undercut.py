"""Carve survival of the designed contacts (synth.undercut) on a real synthesis."""

from __future__ import annotations

import numpy as np

from synth.mechanism_io import (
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
    own_band_alive,
)


def _printed_plate(ps):
    """The plate `mpcmech geometry` prints for band ps, as a trimesh mesh."""
    import trimesh

    from synth.geometry.parts import GeometryParams, plate_solid

    solid, _, _ = plate_solid(ps, GeometryParams())
    m = solid.to_mesh()
    return trimesh.Trimesh(np.asarray(m.vert_properties)[:, :3], np.asarray(m.tri_verts))


def _brute_depth(mech, k_drv: int, k_ridge: int, j: int, n: int) -> float:
    """Deepest driver point j of pair k_drv gets inside band k_ridge, pose by pose:
    the ridge against a 4× finer crest, with the section ellipse evaluated directly; the
    plate as the signed distance to the printed plate's mesh."""
    import trimesh

    motion = mechanism_motion(mech)
    samples = pair_samples(mech, n, motion)
    drv = samples[k_drv]
    crest = pair_samples(mech, 4 * n, motion)[k_ridge]
    plate = _printed_plate(samples[k_ridge])
    a, b = RIDGE_ALONG_MM, RIDGE_ACROSS_MM
    best = -np.inf
    zs = []
    for i in range(n):
        if k_drv == k_ridge and i == j:
            continue
        t = np.array([i / n])
        pose = np.linalg.inv(follower_poses(mech, t)[0]) @ driver_poses(mech, t)[0]
        z = pose[:3, :3] @ drv.c1[j] + pose[:3, 3]
        zs.append(z)
        m = int(np.argmin(np.linalg.norm(crest.c2 - z, axis=1)))
        d = z - crest.c2[m]
        u = float(d @ crest.n2[m])
        w = float(d @ np.cross(crest.t2[m], crest.n2[m]))
        if abs(w) < b:
            best = max(best, a * np.sqrt(1 - (w / b) ** 2) - abs(u - a))
    sd = trimesh.proximity.signed_distance(plate, np.asarray(zs))  # > 0 inside
    if (sd > 0).any():
        best = max(best, float(sd.max()))
    return best


def test_carve_survival_measures_the_section_and_plate_geometry_builds():
    # synth.undercut mirrors the part dimensions; a change on one side only would make the
    # search keep contacts the printed driver loses (or drop ones it keeps)
    from synth.geometry.parts import GeometryParams
    from synth.undercut import PLATE_THICKNESS_MM

    prm = GeometryParams()
    assert (RIDGE_ALONG_MM, RIDGE_ACROSS_MM, PLATE_THICKNESS_MM) == (
        prm.ridge_along_mm,
        prm.ridge_across_mm,
        prm.plate_thickness_mm,
    )


def test_plate_depth_is_the_printed_plates_signed_distance(synth_1r1t_dir):
    """`Plate.depth` (the search's plate test) against the plate solid geometry prints,
    on points scattered through and around each band's plate."""
    import trimesh

    mech = load_mechanism(synth_1r1t_dir)
    rng = np.random.default_rng(1)
    for ps in pair_samples(mech, 360):
        plate = band_plate(ps)
        mesh = _printed_plate(ps)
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


def test_carve_depth_matches_a_pose_by_pose_measurement(synth_1r1t_dir):
    mech = load_mechanism(synth_1r1t_dir)
    n = 120
    depth = carve_depth(mech, n)
    k = depth.shape[0]
    rng = np.random.default_rng(0)
    for _ in range(6):
        kd, kr, j = int(rng.integers(k)), int(rng.integers(k)), int(rng.integers(n))
        ref = _brute_depth(mech, kd, kr, j, n)
        got = depth[kd, kr, j]
        if np.isfinite(ref) or np.isfinite(got):
            # The crest samples differ (N vs 4N): nearest-sample error ≤ ~0.1 mm here.
            assert abs(ref - got) < 0.15, (kd, kr, j, ref, got)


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


def test_carve_aware_result_is_in_form_closure_with_the_contacts_the_carve_leaves(
    carve_aware_1r1t_dir,
):
    """The search accepts a mechanism only if the contacts no ridge sweeps through keep
    the follower in form closure; mechanism.json says which contacts those are."""
    mech = load_mechanism(carve_aware_1r1t_dir)
    assert mech["status"] == "ok", mech.get("reason")
    assert mech["metrics"]["carved"]["lost_fraction_any"] > 0.0  # the carve does cut
    carved = mech["metrics"]["carved"]
    assert carved["E_valiTime"] == 1.0
    assert carved["E_maxDist"] <= -mech["metrics"]["epsilon"]
    engaged = np.asarray(mech["samples"]["engaged"], dtype=bool)
    assert engaged.shape == (len(mech["pairs"]), len(mech["samples"]["t"]))
    assert np.array_equal(engaged, np.asarray(carved["alive"], dtype=bool))
    # recomputed from the file alone, as the geometry check does
    again = carved_closure(mech, len(mech["samples"]["t"]))
    assert np.array_equal(np.asarray(again["alive"], dtype=bool), engaged)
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
    # the own-ridge mask of the search is the diagonal of the same measurement
    for a in range(k):
        own = own_band_alive(ps[a].c1, ps[a].c2, ps[a].n2, ps[a].t2, g)
        assert np.array_equal(own, depth[a, a] <= TOLERANCE_MM)
