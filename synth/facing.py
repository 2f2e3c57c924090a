"""Does a follower curve c2 face one way round its loop?

`mpcmech geometry` fills each c2 loop with a plate and puts a ridge along it whose crest
faces −n2 (out of the follower). That is a solid whose surface passes through c2 only
if the in-plane part of n2 points to the same side of the loop all the way round: into
the loop (the plate is the follower) or out of it. Where n2 flips to the other side, the
two branches of the loop face the same way, and the ridge of one branch buries the crest
of the other, or the contact faces into the plate. The paper's E_plan pulls n2 towards
the curve's principal normal, which flips at every inflection of a non-convex loop, so
nothing in the per-band problem keeps a loop facing one way.

Measured 2026-12-22 (docs/synthesis.md, "Which way a loop faces"): every mechanism whose parts
kept c2 on the follower surface had each loop facing one way (mixed fraction 0); each
with c2 failures had a loop with a mixed fraction of 0.02–0.5.
"""

from __future__ import annotations

import numpy as np


def _plane(c2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The loop about its centroid, and the first two principal axes of its best-fit
    plane."""
    c0 = c2 - c2.mean(axis=0)
    _, _, vt = np.linalg.svd(c0, full_matrices=False)
    return c0, vt[0], vt[1]


def inward_normals(c2: np.ndarray, t2: np.ndarray) -> np.ndarray:
    """In-plane unit normals pointing into the loop, (N, 3), for a closed curve c2 (N, 3)
    with unit tangents t2, in the loop's best-fit plane."""
    c0, e1, e2 = _plane(c2)
    e3 = np.cross(e1, e2)  # right-handed, so the result does not depend on SVD signs
    x, y = c0 @ e1, c0 @ e2
    area = 0.5 * np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)  # > 0: counter-clockwise
    nu = np.cross(e3, t2) * (1.0 if area >= 0 else -1.0)  # left of a ccw loop is inside
    nu -= np.outer(nu @ e3, e3)
    return nu / np.maximum(np.linalg.norm(nu, axis=1, keepdims=True), 1e-12)


def mixed_facing_fraction(c2: np.ndarray, n2: np.ndarray, t2: np.ndarray) -> float:
    """Fraction of the samples at which n2 faces the loop's minority side (0: the loop
    faces one way; 0.5: half and half)."""
    inward = np.einsum("ij,ij->i", n2, inward_normals(c2, t2)) > 0
    f = float(inward.mean())
    return min(f, 1.0 - f)


def loop_extent_mm(c2: np.ndarray) -> tuple[float, float]:
    """(length, width) of a loop: its extent along the first two principal axes of its
    best-fit plane, in c2's units. A ridge can only keep both branches of a loop on the
    printed surface where the loop is wider than the ridge."""
    c0, e1, e2 = _plane(c2)
    return float(np.ptp(c0 @ e1)), float(np.ptp(c0 @ e2))
