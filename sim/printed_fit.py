"""Fit the follower's contact capsules to the printed follower (`OUT/parts/follower.stl`).

A capsule of the crest radius ρ = b²/a on the axis c2 + ρ·n2 lies inside the ridge where
c2 is smooth. Where c2 bends tighter than ρ (the folds of the synthesized curves) or a
chain of short pieces ends, its sphere caps reach out of the ridge: material the printed
follower does not have, which then meets the driver at the very target poses where the
printed parts keep their clearance (phantom contacts, jams that the print would not show).

The printed follower says where the follower's material ends. A capsule is kept when,
sunk by `tol_mm`, it does not cross the follower's surface (python-fcl, capsule against
the mesh's BVH); otherwise its radius is bisected down, its axis moved to crest +
radius·n2 so that the crest stays where the design puts it, until it stays inside. A
capsule that cannot be made to fit (its crest itself off the printed surface) is
dropped. Lengths mm.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import fcl
import numpy as np
import trimesh

from sim.collision import Capsule
from synth.geometry.mesh_queries import mesh_object


@dataclass(frozen=True)
class FitSettings:
    tol_mm: float = 0.01  # a capsule may stand out of the printed follower this much
    min_radius_mm: float = 0.05  # below this a capsule is dropped
    bisections: int = 8


def _frame(p0: np.ndarray, p1: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Rotation taking z onto p0→p1, the midpoint, and the length."""
    d = p1 - p0
    length = float(np.linalg.norm(d))
    z = d / length if length > 1e-12 else np.array([0.0, 0.0, 1.0])
    a = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = a - (a @ z) * z
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1), 0.5 * (p0 + p1), length


def _crosses(surface: fcl.CollisionObject, p0: np.ndarray, p1: np.ndarray, r: float) -> bool:
    rot, mid, length = _frame(p0, p1)
    cap = fcl.CollisionObject(fcl.Capsule(r, length), fcl.Transform(rot, mid))
    return fcl.collide(cap, surface, fcl.CollisionRequest(), fcl.CollisionResult()) > 0


def fit_capsules(
    capsules: list[Capsule], follower: trimesh.Trimesh, st: FitSettings | None = None
) -> tuple[list[Capsule], dict[str, Any]]:
    """Capsules that stay inside the printed follower (module doc), and what was done."""
    st = st or FitSettings()
    surface = mesh_object(follower)
    out: list[Capsule] = []
    shrunk: list[float] = []
    dropped = 0
    for c in capsules:
        if c.n0 is None or c.n1 is None:
            out.append(c)
            continue
        q0, q1 = c.p0 - c.radius * c.n0, c.p1 - c.radius * c.n1  # crest points

        def fits(r: float, q0: np.ndarray = q0, q1: np.ndarray = q1, c: Capsule = c) -> bool:
            return not _crosses(surface, q0 + r * c.n0, q1 + r * c.n1, r - st.tol_mm)

        if fits(c.radius):
            out.append(c)
            continue
        lo, hi = 0.0, c.radius
        for _ in range(st.bisections):
            mid = 0.5 * (lo + hi)
            if mid > st.tol_mm and fits(mid):
                lo = mid
            else:
                hi = mid
        if lo < st.min_radius_mm:
            dropped += 1
            continue
        shrunk.append(c.radius - lo)
        out.append(Capsule(c.pair, q0 + lo * c.n0, q1 + lo * c.n1, lo, c.n0, c.n1))
    stats = {
        "capsules": len(capsules),
        "shrunk": len(shrunk),
        "dropped": dropped,
        "max_shrink_mm": float(max(shrunk)) if shrunk else 0.0,
        "tol_mm": st.tol_mm,
    }
    return out, stats
