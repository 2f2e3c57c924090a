"""Play at a clearance: how far the follower can move while every engaged contact still
has its gap (first order in the displacement).

The carve leaves a gap c (the clearance) between each designed contact's crest and the
driver. A small follower displacement ξ in joint coordinates moves the crest point p by
dp = ω × p + v, i.e. along −n (towards the driver; n points into the follower) by
−(n·v + ω·(p × n)). The follower is free inside the polytope

    P(t) = {ξ : −a_k · ξ ≤ c for every engaged contact k},

with a_k the contact's generalized normal in the joint's coordinates (1R: (p × n)_z, ξ = ω_z;
1R1T: (n_z, (p × n)_z), ξ = (v_z mm, ω_z rad); 3R: p × n, ξ = ω). Form closure is exactly
"P(t) is bounded" (paper §4.3); its size is the error a printed mechanism can show with no
load at all, whichever way gravity and friction push it: the largest rotation (and, 1R1T,
translation) over P(t). Rotation play scales as c / (moment arm): 0.2 mm at 5 mm from the
axis is 2.3°.
"""

from __future__ import annotations

from itertools import combinations
from typing import Any

import numpy as np
from scipy.spatial import HalfspaceIntersection

from synth.closure import hull_signed_distance
from synth.mechanism_io import pair_samples
from synth.undercut import closure_of_alive

# The physics check's acceptance limits per class (issue 4), which the play is measured
# against: orientation error (deg), translation error (mm, 1R1T's slide)
ORIENTATION_LIMIT_DEG = {"1R": 1.0, "1R1T": 1.0, "3R": 2.0}
TRANSLATION_LIMIT_MM = 0.5


def joint_normals(cls: str, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Generalized normals a_k in the joint's coordinates, (..., D); p in mm, n unit."""
    tau = np.cross(p, n)
    if cls == "1R":
        return tau[..., 2:3]
    if cls == "1R1T":
        return np.stack([n[..., 2], tau[..., 2]], axis=-1)
    return tau


def _vertices(a: np.ndarray, c: float) -> np.ndarray | None:
    """Vertices of {ξ : −a ξ ≤ c} (a: (K, D), D ≥ 2), or None if it is unbounded."""
    d = a.shape[1]
    # unbounded (the a_k do not positively span): qhull fails or gives far vertices
    halfspaces = np.concatenate([-a, -np.full((len(a), 1), c)], axis=1)
    try:
        with np.errstate(divide="ignore", invalid="ignore"):  # unbounded: inf vertices
            hs = HalfspaceIntersection(halfspaces, np.zeros(d))
            v = hs.intersections
    except Exception:  # qhull: degenerate or unbounded
        return None
    if not np.isfinite(v).all() or np.abs(v).max() > 1e6:
        return None
    return v


def play_at(cls: str, a: np.ndarray, c: float) -> tuple[float, float]:
    """(largest rotation in rad, largest translation in mm) over P for one sample's
    engaged normals a (K, D); inf where P is unbounded (no form closure)."""
    if len(a) == 0:
        return np.inf, np.inf
    if cls in ("1R", "1R1T"):
        rot, tra = play_of_alive(cls, a, np.ones(len(a), bool), c)
        return float(rot), float(tra)
    # 3R: bounded only if the normals positively span R³, i.e. the origin lies inside
    # their hull (qhull alone returns finite vertices of some unbounded sets)
    unit = a / np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
    if len(a) < 4 or float(hull_signed_distance(unit[None])[0]) >= 0.0:
        return np.inf, np.inf
    v = _vertices(a, c)
    if v is None:
        return np.inf, np.inf
    return float(np.linalg.norm(v, axis=1).max()), 0.0


def play_of_alive(
    cls: str, a: np.ndarray, alive: np.ndarray, c: float
) -> tuple[np.ndarray, np.ndarray]:
    """`play_at` for many samples at once: (rotation rad, translation mm) per sample.

    a (..., K, D) joint normals (`joint_normals`), alive (..., K) which contacts count;
    inf where the live ones leave P unbounded (the search's polish runs it on every
    combination it tries). 3R: the largest |ω| over the vertices of the 3-D polytope,
    enumerated as the points where three live planes meet and every live half-space holds
    (a convex function's maximum over a bounded polytope is at a vertex).
    """
    if cls == "3R":
        return _play_of_alive_3r(a, alive, c)
    if cls == "1R":
        s = a[..., 0]
        pos = np.where(alive & (s > 0), s, 0.0).max(axis=-1)
        neg = np.where(alive & (s < 0), -s, 0.0).max(axis=-1)
        arm = np.minimum(pos, neg)
        with np.errstate(divide="ignore"):
            rot = np.where(arm > 0, c / np.where(arm > 0, arm, 1.0), np.inf)
        return rot, np.zeros_like(rot)
    if cls != "1R1T":
        raise ValueError(f"play_of_alive: class {cls!r} (1R, 1R1T, 3R)")
    k = a.shape[-2]
    # bounded ⇔ the live normals positively span the plane: at least 3, and no angular
    # gap of π or more between neighbours (around the circle)
    ang = np.where(alive, np.arctan2(a[..., 1], a[..., 0]), np.inf)
    ang = np.sort(ang, axis=-1)
    m = alive.sum(axis=-1)
    fin = np.isfinite(ang)
    nxt = np.concatenate([ang[..., 1:], ang[..., :1] + 2 * np.pi], axis=-1)
    # the wrap gap: from the last live one to the first + 2π
    last = np.take_along_axis(ang, np.maximum(m - 1, 0)[..., None], axis=-1)[..., 0]
    wrap = ang[..., 0] + 2 * np.pi - last
    with np.errstate(invalid="ignore"):  # inf − inf where a contact is not live
        inner = np.where(fin & np.isfinite(nxt), nxt - ang, -np.inf).max(axis=-1)
    bounded = (m >= 3) & (np.maximum(inner, wrap) < np.pi)
    # vertices: the lines a_i·ξ = −c and a_j·ξ = −c of every pair, kept where every live
    # half-plane −a_k·ξ ≤ c holds
    i, j = np.triu_indices(k, 1)
    ai, aj = a[..., i, :], a[..., j, :]  # (..., P, 2)
    det = ai[..., 0] * aj[..., 1] - ai[..., 1] * aj[..., 0]
    ok = alive[..., i] & alive[..., j] & (np.abs(det) > 1e-12)
    dsafe = np.where(ok, det, 1.0)
    x0 = c * (ai[..., 1] - aj[..., 1]) / dsafe
    x1 = c * (aj[..., 0] - ai[..., 0]) / dsafe
    lhs = -(a[..., None, :, 0] * x0[..., None] + a[..., None, :, 1] * x1[..., None])
    ok &= np.all(~alive[..., None, :] | (lhs <= c * (1 + 1e-9) + 1e-12), axis=-1)
    rot = np.where(ok, np.abs(x1), 0.0).max(axis=-1, initial=0.0)
    tra = np.where(ok, np.abs(x0), 0.0).max(axis=-1, initial=0.0)
    return np.where(bounded, rot, np.inf), np.where(bounded, tra, np.inf)


def _play_of_alive_3r(a: np.ndarray, alive: np.ndarray, c: float) -> tuple[np.ndarray, np.ndarray]:
    """`play_of_alive` for the 3R: a (..., K, 3) the normals p × n (mm), ξ = ω (rad)."""
    k = a.shape[-2]
    # bounded ⇔ the live normals positively span R³ ⇔ the origin is strictly inside the
    # hull of their directions (a lost one replaced by a copy of a live one)
    unit = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    bounded = (alive.sum(axis=-1) >= 4) & (closure_of_alive(unit, alive) < 0.0)
    if k < 3:
        inf = np.full(a.shape[:-2], np.inf)
        return inf, np.zeros_like(inf)
    tri = np.array([t for t in combinations(range(k), 3)])  # (T, 3)
    m = a[..., tri, :]  # (..., T, 3, 3): the rows are the three planes' normals
    det = np.linalg.det(m)
    ok = alive[..., tri].all(axis=-1) & (np.abs(det) > 1e-9 * np.abs(m).max(axis=(-2, -1)) ** 3)
    eye = np.broadcast_to(np.eye(3), m.shape)
    x = np.linalg.solve(np.where(ok[..., None, None], m, eye), np.full(m.shape[:-1] + (1,), -c))
    x = x[..., 0]  # (..., T, 3): a_i·ξ = −c on the three planes
    lhs = -np.einsum("...kd,...td->...tk", a, x)  # (..., T, K)
    ok &= np.all(~alive[..., None, :] | (lhs <= c * (1 + 1e-9) + 1e-12), axis=-1)
    rot = np.where(ok, np.linalg.norm(x, axis=-1), 0.0).max(axis=-1, initial=0.0)
    rot = np.where(bounded, rot, np.inf)
    return rot, np.where(bounded, 0.0, np.inf)


def play_per_sample(
    mech: dict[str, Any], clearance_mm: float, engaged: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """(rotation in deg, translation in mm) per sample, inf where unbounded, with the
    engaged contacts (`engaged` (K, N) bool; default `samples.engaged` of the mechanism,
    else all contacts at N = 360)."""
    cls = mech["class"]
    if engaged is None and "engaged" in mech.get("samples", {}):
        engaged = np.asarray(mech["samples"]["engaged"], dtype=bool)
    n = engaged.shape[1] if engaged is not None else 360
    ps = pair_samples(mech, n)
    if engaged is None:
        engaged = np.ones((len(ps), n), bool)
    a = np.stack([joint_normals(cls, s.p, s.n) for s in ps], axis=1)  # (N, K, D)
    rot = np.empty(n)
    tra = np.empty(n)
    for i in range(n):
        rot[i], tra[i] = play_at(cls, a[i][engaged[:, i]], clearance_mm)
    return np.degrees(rot), tra


def clearance_play(
    mech: dict[str, Any], clearance_mm: float, engaged: np.ndarray | None = None
) -> dict[str, Any]:
    """Play of `mech` at `clearance_mm` over the period (`play_per_sample`), as JSON:
    statistics, and the rotation per sample (None where unbounded)."""
    rot_deg, tra = play_per_sample(mech, clearance_mm, engaged)
    out: dict[str, Any] = {
        "clearance_mm": clearance_mm,
        "samples": len(rot_deg),
        "bounded_fraction": float(np.isfinite(rot_deg).mean()),
        "rotation_deg": _stats(rot_deg),
        "rotation_deg_per_sample": [
            round(float(x), 4) if np.isfinite(x) else None for x in rot_deg
        ],
    }
    if mech["class"] == "1R1T":
        out["translation_mm"] = _stats(tra)
    return out


def _stats(x: np.ndarray) -> dict[str, float | None]:
    """max, 95th percentile and median; unbounded samples count as the largest values
    and a statistic that is unbounded is None (JSON null)."""
    s = np.sort(x)

    def val(v: float) -> float | None:
        return float(v) if np.isfinite(v) else None

    return {
        "max": val(s[-1]),
        "p95": val(s[int(np.ceil(0.95 * len(s))) - 1]),
        "median": val(s[(len(s) - 1) // 2]),
    }
