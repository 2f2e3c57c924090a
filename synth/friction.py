"""Friction lock at a contact: can the driver press the follower without turning it?

A contact pushes the follower with a force inside its friction cone, the cone of half
angle φ = atan μ about the normal n (Coulomb). Some forces load only the follower's
joint and do no work on its motion:

- 1R (hinge on z): every force in the plane of the axis and the contact point p; the
  normal's angle from that plane is asin(|(p × n)_z| / |p_xy|), the complement of the
  classical pressure angle;
- 1R1T (turns and slides on z): only the radial line through the axis (a force with an
  axial part slides the follower); the angle from it is asin(√(n_t² + n_z²));
- 3R (ball at the pivot): the line through the pivot; the angle is asin(|p × n| / |p|).

Call that angle the contact's *push angle* β. If β < φ, the cone holds a force that
only loads the joint, so the contact can carry any load without moving the follower:
it wedges, and the driver stalls whenever the load (gravity, inertia) needs that
contact to drive. Above φ it drives, but (hinge, contact at radius r, friction against
the motion) its torque is N·r·(sin β − μ cos β), so a load torque T needs a normal force
N = T·cos φ / (r·sin(β − φ)): `force_gain` grows without bound as β comes down to φ (61×
at β − φ = 0.9°, 4× at 13°), and a contact just above the cone still jams a
torque-limited servo. The paper's γ0 = 10° bound on the closure constraint (Eq. 29–30) is
below the friction angle of printed PLA on PLA (μ ≈ 0.3, φ = 16.7°), so a mechanism that
sits at the bound can jam by friction although it is in form closure.
Frames: p, n in W with the follower joint at the origin, as in `synth.play`.
"""

from __future__ import annotations

import math

import numpy as np

# printed PLA on PLA, sliding: the friction `mpcmech sim` uses by default
DEFAULT_FRICTION = 0.3


def friction_angle_deg(mu: float) -> float:
    """Half angle of the Coulomb friction cone, degrees."""
    return math.degrees(math.atan(mu))


def push_angle_deg(cls: str, p: np.ndarray, n: np.ndarray) -> np.ndarray:
    """The push angle β (degrees) of contacts at p (mm) with unit normals n, (...,3) →
    (...): the normal's angle from the forces that load only the follower's joint."""
    tau = np.cross(p, n)
    if cls == "3R":
        s = np.linalg.norm(tau, axis=-1) / np.maximum(np.linalg.norm(p, axis=-1), 1e-12)
    else:
        pxy = np.maximum(np.hypot(p[..., 0], p[..., 1]), 1e-12)
        nt = tau[..., 2] / pxy  # tangential part of n
        s = np.abs(nt) if cls == "1R" else np.sqrt(nt**2 + n[..., 2] ** 2)
    return np.degrees(np.arcsin(np.clip(s, 0.0, 1.0)))


def force_gain(beta_deg: np.ndarray, mu: float) -> np.ndarray:
    """cos φ / sin(β − φ): the normal force per unit of driven load (torque / radius) at
    push angle β; inf inside the friction cone (β ≤ φ)."""
    phi = math.atan(mu)
    d = np.radians(np.asarray(beta_deg, dtype=float)) - phi
    with np.errstate(divide="ignore"):
        return np.where(d > 0, math.cos(phi) / np.sin(np.maximum(d, 1e-300)), np.inf)


def lock_summary(cls: str, p: np.ndarray, n: np.ndarray, mu: float) -> dict[str, object]:
    """Push angles of K pairs sampled over the period ((K, N, 3) arrays) against the
    friction angle at μ, as JSON: per pair the least and median push angle, the least
    margin β − φ, and the fraction of the period it is inside the friction cone, and the
    fraction of the period at which *every* pair is (no contact can drive without
    wedging)."""
    beta = push_angle_deg(cls, p, n)  # (K, N)
    phi = friction_angle_deg(mu)
    inside = beta < phi
    return {
        "friction": mu,
        "friction_angle_deg": phi,
        "push_angle_deg": {
            "min": [float(b.min()) for b in beta],
            "median": [float(np.median(b)) for b in beta],
        },
        "least_margin_deg": [float(b.min() - phi) for b in beta],
        "inside_friction_cone_fraction": [float(x) for x in inside.mean(axis=1)],
        "all_inside_fraction": float(inside.all(axis=0).mean()),
    }
