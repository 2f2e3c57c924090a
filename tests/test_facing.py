"""Which way a c2 loop faces (synth.facing): hand-made loops with known answers."""

from __future__ import annotations

import numpy as np

from synth.facing import inward_normals, loop_extent_mm, mixed_facing_fraction


def _ellipse(n: int = 180, tilt: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    c = np.stack([6 * np.cos(t), 3 * np.sin(t), 0.5 * np.sin(2 * t)], axis=1)
    rot = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    c = c @ rot.T + np.array([10.0, -4.0, 7.0])
    d = np.gradient(c, axis=0)
    return c, d / np.linalg.norm(d, axis=1, keepdims=True)


def test_inward_normals_point_into_the_loop_either_way_round() -> None:
    c, t = _ellipse()
    for cc, tt in ((c, t), (c[::-1], -t[::-1])):
        nu = inward_normals(cc, tt)
        # into the loop: towards its centre, and unit, at every sample
        assert np.all(np.einsum("ij,ij->i", nu, cc.mean(axis=0) - cc) > 0)
        assert np.allclose(np.linalg.norm(nu, axis=1), 1.0)


def test_mixed_facing_fraction() -> None:
    c, t = _ellipse()
    nu = inward_normals(c, t)
    assert mixed_facing_fraction(c, nu, t) == 0.0  # a plate's rim
    assert mixed_facing_fraction(c, -nu, t) == 0.0  # a hole's rim
    flip = nu.copy()
    flip[:45] *= -1  # a quarter of the loop faces the other way
    assert mixed_facing_fraction(c, flip, t) == 0.25
    flip[45:90] *= -1
    assert mixed_facing_fraction(c, flip, t) == 0.5
    # an out-of-plane tilt of the normal does not change the side it faces
    n3 = nu + 0.8 * np.cross(t, nu)
    n3 /= np.linalg.norm(n3, axis=1, keepdims=True)
    assert mixed_facing_fraction(c, n3, t) == 0.0


def test_loop_extent_is_the_ellipse_axes() -> None:
    # the tilted, slightly warped 12 × 6 mm ellipse of the tests above
    length, width = loop_extent_mm(_ellipse(720)[0])
    assert abs(length - 12.0) < 0.05 and abs(width - 6.0) < 0.1
