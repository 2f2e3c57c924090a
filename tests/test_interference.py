"""Interference volumes over a motion (synth.geometry.checks): the surface-crossing
prefilter must never skip a pose at which the solids share volume."""

from __future__ import annotations

import manifold3d as m3
import numpy as np

from synth.geometry import checks
from synth.geometry.export import to_trimesh


def _shift(x: float) -> np.ndarray:
    mat = np.eye(4)
    mat[:3, 3] = (x, 0.0, 0.0)
    return mat


def test_prefilter_keeps_every_overlapping_pose_and_a_shell_held_inside() -> None:
    big = m3.Manifold.cube((10, 10, 10), True)
    small = m3.Manifold.cube((4, 4, 4), True)
    # apart, touching the face region, half in, wholly inside (no surface crosses), apart
    xs = [-20.0, -6.5, -5.0, 0.0, 2.0, 6.9, 20.0]
    poses = np.array([_shift(x) for x in xs])
    a_mesh, b_mesh = to_trimesh(big), to_trimesh(small)
    crossing = checks.may_overlap(a_mesh, b_mesh, poses)
    a_t, b_t = checks.solid_tiles(big, 12.0), checks.solid_tiles(small, 12.0)
    full, _ = checks.interference(a_t, b_t, poses)
    fast, _ = checks.interference(a_t, b_t, poses, crossing)
    expected = [0.0, 0.5 * 16, 2.0 * 16, 64.0, 64.0, 0.1 * 16, 0.0]
    np.testing.assert_allclose(full, expected, atol=1e-6)
    np.testing.assert_allclose(fast, full, atol=1e-9)
    assert crossing.tolist() == [False, True, True, True, True, True, False]
    # the small cube wholly inside: found by parity, not by crossing surfaces
    assert checks.may_overlap(a_mesh, b_mesh, poses[3:4])[0]
    # and the big one around the small (A inside B's frame the other way round)
    assert checks.may_overlap(b_mesh, a_mesh, poses[3:4])[0]
