"""Carve survival of the designed contacts (synth.undercut) on a real synthesis."""

from __future__ import annotations

import numpy as np

from synth.mechanism_io import (
    driver_poses,
    follower_poses,
    load_mechanism,
    mechanism_motion,
    pair_samples,
)
from synth.undercut import RIDGE_ACROSS_MM, RIDGE_ALONG_MM, carve_depth


def _brute_depth(mech, k_drv: int, k_ridge: int, j: int, n: int) -> float:
    """Deepest driver point j of pair k_drv gets inside ridge k_ridge, pose by pose,
    against a 4× finer crest, with the section ellipse evaluated directly."""
    motion = mechanism_motion(mech)
    drv = pair_samples(mech, n, motion)[k_drv]
    crest = pair_samples(mech, 4 * n, motion)[k_ridge]
    a, b = RIDGE_ALONG_MM, RIDGE_ACROSS_MM
    best = -np.inf
    for i in range(n):
        if k_drv == k_ridge and i == j:
            continue
        t = np.array([i / n])
        pose = np.linalg.inv(follower_poses(mech, t)[0]) @ driver_poses(mech, t)[0]
        z = pose[:3, :3] @ drv.c1[j] + pose[:3, 3]
        m = int(np.argmin(np.linalg.norm(crest.c2 - z, axis=1)))
        d = z - crest.c2[m]
        u = float(d @ crest.n2[m])
        w = float(d @ np.cross(crest.t2[m], crest.n2[m]))
        if abs(w) < b:
            best = max(best, a * np.sqrt(1 - (w / b) ** 2) - abs(u - a))
    return best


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
