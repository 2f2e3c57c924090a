"""One conjugate curve pair (paper §5.1): geometry, normals, energies, constraints.

A pair is parameterized by the follower curve c2 — a closed cubic B-spline with 8
control points in the follower frame — and the contact-normal angle θ(t) — a closed
1-D cubic B-spline with 10 control points, plus an integer winding w so θ may turn
once around the tangent over the period. The normal is

    n2(t) = N(t) cos θ(t) + B(t) sin θ(t)        (Eq. 18, follower frame)

in a frame {N, B} of the normal plane of the tangent of c2. The frame is the
projection of a fixed axis ``a`` (chosen per candidate, roughly the axis the loop c2
winds around) on that normal plane: it is smooth, closes up by construction (no twist
correction needed) and is differentiable in closed form; it is valid while the tangent
stays away from ``a``, which `PairProblem` constrains.

Everything is evaluated at fixed samples t_i = i/N and vectorized over a batch of
parameter vectors, so a forward-difference Jacobian costs one batched evaluation.

Lengths inside the optimizer are in *paper units* (``unit_mm`` millimetres, 5 by
default); the closure projection for 1R1T uses millimetres, as DESIGN.md fixes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from synth.bspline import uniform_basis
from synth.motion import MotionSamples

N_CTRL_CURVE = 8
N_CTRL_THETA = 10
N_VARS = 3 * N_CTRL_CURVE + N_CTRL_THETA
N_CTRL_FRAME = 16  # reference field of the normal-plane frame


def rotation_minimizing_frame(points: np.ndarray, tangents: np.ndarray) -> np.ndarray:
    """Unit normals r_i ⊥ T_i of a closed curve's rotation-minimizing frame.

    Double reflection (Wang, Jüttler, Zheng, Liu 2008) along the samples, then the
    closing twist is spread linearly over the period so the frame is periodic.
    """
    x = np.asarray(points, dtype=float)
    t = np.asarray(tangents, dtype=float)
    t = t / np.linalg.norm(t, axis=1, keepdims=True)
    n = len(x)
    # Start from the coordinate axis least aligned with T0.
    e = np.eye(3)[int(np.argmin(np.abs(t[0])))]
    r = np.empty_like(x)
    r[0] = e - np.dot(e, t[0]) * t[0]
    r[0] /= np.linalg.norm(r[0])
    ri = r[0]
    for i in range(n):
        j = (i + 1) % n
        v1 = x[j] - x[i]
        c1 = float(v1 @ v1)
        if c1 < 1e-20:
            rl, tl = ri, t[i]
        else:
            rl = ri - (2.0 / c1) * float(v1 @ ri) * v1
            tl = t[i] - (2.0 / c1) * float(v1 @ t[i]) * v1
        v2 = t[j] - tl
        c2 = float(v2 @ v2)
        ri = rl if c2 < 1e-20 else rl - (2.0 / c2) * float(v2 @ rl) * v2
        ri = ri - float(ri @ t[j]) * t[j]
        ri /= np.linalg.norm(ri)
        if j:
            r[j] = ri
    # ri is the transported r0: twist angle from it to r[0] about t0.
    twist = math.atan2(float(np.cross(ri, r[0]) @ t[0]), float(ri @ r[0]))
    ang = twist * np.arange(n) / n
    b = np.cross(t, r)
    return r * np.cos(ang)[:, None] + b * np.sin(ang)[:, None]


@dataclass(frozen=True)
class Weights:
    """Energy weights ω1..ω4 of Eq. 24 (paper defaults) and ω5 for E_vary."""

    smooth: float = 50.0
    tangent: float = 1.0
    normal: float = 100.0
    planar: float = 1.0
    vary: float = 1.0


@dataclass(frozen=True)
class PairSpec:
    """The fixed (non-optimized) choices of one candidate pair.

    band: (zmin, zmax) of c2 in the follower frame, paper units.
    axis: the frame axis ``a`` (unit, follower frame), when no frame_ref is given.
    frame_ref: the reference field (a rotation-minimizing frame of the curve, fitted).
    winding: turns of θ over the period.
    torque_sign: 1R/1R1T — required sign of (p × n)·z over the period (0: free).
    axial_sign: 1R1T — required sign of n·z over the period (0: free).
    """

    band: tuple[float, float]
    axis: tuple[float, float, float] = (0.0, 0.0, 1.0)
    # Closed B-spline (N_CTRL_FRAME × 3, flattened) of the frame's reference field; the
    # frame normal N is its projection on the normal plane. None: the constant ``axis``.
    frame_ref: tuple[float, ...] | None = None
    winding: int = 0
    torque_sign: int = 0
    axial_sign: int = 0
    # Seeding only: n is the exact conjugate normal orientation·unit(T2 × T1) and θ is
    # ignored (synth.candidates.seed_theta fits θ to it); solves always use the θ spline.
    exact_normal: int = 0


@dataclass
class PairGeometry:
    """Everything sampled along one pair for a batch of parameter vectors.

    Arrays lead with (B, N). p, c1, c2 in paper units; directions unit.
    """

    c2: np.ndarray
    c2d: np.ndarray
    c2dd: np.ndarray
    n2: np.ndarray
    p: np.ndarray
    n: np.ndarray
    T1: np.ndarray
    T2: np.ndarray
    c1: np.ndarray
    t1_local: np.ndarray
    frame_cos: np.ndarray  # |a · T̂2|: frame validity
    extra: dict = field(default_factory=dict)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.sqrt(np.sum(v * v, axis=-1, keepdims=True)), 1e-12)


def _rotate(rot: np.ndarray, v: np.ndarray) -> np.ndarray:
    """rot (N,3,3) applied to v (B,N,3); broadcasting beats einsum for 3×3 blocks."""
    return np.matmul(v.transpose(1, 0, 2), rot.transpose(0, 2, 1)).transpose(1, 0, 2)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product on the last axis (np.cross has a large fixed overhead)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


class PairKinematics:
    """Conjugation of one pair for a fixed motion, driver distance and sample set."""

    def __init__(
        self, motion: MotionSamples, d_x: float, n_samples: int, unit_mm: float = 5.0
    ) -> None:
        self.motion = motion
        self.n = int(n_samples)
        # Net follower turns over the period (1R/1R1T), for seeding.
        ang = np.unwrap(np.arctan2(motion.rotation[:, 1, 0], motion.rotation[:, 0, 0]))
        step = ang[1] - ang[0] if len(ang) > 1 else 0.0
        self.motion_turns = int(round((ang[-1] + step - ang[0]) / (2 * math.pi)))
        self.d_x = float(d_x)
        self.t = np.arange(self.n) / self.n
        self.B0 = np.asarray(uniform_basis(self.n, N_CTRL_CURVE, 0))
        self.B1 = np.asarray(uniform_basis(self.n, N_CTRL_CURVE, 1))
        self.B2 = np.asarray(uniform_basis(self.n, N_CTRL_CURVE, 2))
        self.Bt0 = np.asarray(uniform_basis(self.n, N_CTRL_THETA, 0))
        self.Bf0 = np.asarray(uniform_basis(self.n, N_CTRL_FRAME, 0))
        self.R2 = motion.rotation
        # The motion is in millimetres; the pair kinematics in paper units.
        self.unit_mm = float(unit_mm)
        self.trans = motion.translation / self.unit_mm
        self.omega2 = motion.omega
        self.vel2 = motion.velocity / self.unit_mm
        phi = 2.0 * math.pi * self.t
        self.phi = phi
        c, s = np.cos(phi), np.sin(phi)
        # Rz(−φ): W directions → driver frame.
        self.R1T = np.zeros((self.n, 3, 3))
        self.R1T[:, 0, 0], self.R1T[:, 0, 1], self.R1T[:, 1, 0], self.R1T[:, 1, 1] = c, s, -s, c
        self.R1T[:, 2, 2] = 1.0
        self.F = np.array([self.d_x, 0.0, 0.0])
        self.omega1 = np.array([0.0, 0.0, 2.0 * math.pi])

    def geometry(self, x: np.ndarray, spec: PairSpec) -> PairGeometry:
        """Sample the pair for parameter vectors x (B, N_VARS) or (N_VARS,)."""
        x = np.atleast_2d(x)
        b = x.shape[0]
        cp = x[:, : 3 * N_CTRL_CURVE].reshape(b, N_CTRL_CURVE, 3)
        th_cp = x[:, 3 * N_CTRL_CURVE :]
        c2 = self.B0 @ cp
        c2d = self.B1 @ cp
        c2dd = self.B2 @ cp
        theta = th_cp @ self.Bt0.T + 2.0 * math.pi * spec.winding * self.t
        that = _unit(c2d)
        if spec.frame_ref is None:
            a = np.asarray(spec.axis, dtype=float)
            adot = that @ a
        else:
            a = _unit(self.Bf0 @ np.asarray(spec.frame_ref).reshape(N_CTRL_FRAME, 3))
            adot = np.sum(that * a, axis=-1)
        nf = _unit(a - adot[..., None] * that)
        bf = _cross(that, nf)
        n2 = nf * np.cos(theta)[..., None] + bf * np.sin(theta)[..., None]
        # Into W.
        p = _rotate(self.R2, c2) + self.trans
        n = _rotate(self.R2, n2)
        T2 = _rotate(self.R2, c2d)
        # Material velocities at the contact: follower v2, driver v1 (per unit t).
        v2 = _cross(self.omega2, p - self.trans) + self.vel2
        # ω1 = 2π z: ω1 × r = 2π (−r_y, r_x, 0).
        r1 = p - self.F
        v1 = 2.0 * math.pi * np.stack([-r1[..., 1], r1[..., 0], np.zeros_like(r1[..., 0])], -1)
        # d/dt of p = M2 c2 = F + R1 c1 gives R1 ċ1 = T2 + v2 − v1 (paper Eq. 20).
        T1 = T2 + v2 - v1
        if spec.exact_normal:
            n = spec.exact_normal * _unit(_cross(T2, T1))
            n2 = _rotate(self.R2.transpose(0, 2, 1), n)
        c1 = _rotate(self.R1T, r1)
        t1_local = _rotate(self.R1T, T1)
        return PairGeometry(
            c2=c2,
            c2d=c2d,
            c2dd=c2dd,
            n2=n2,
            p=p,
            n=n,
            T1=T1,
            T2=T2,
            c1=c1,
            t1_local=t1_local,
            frame_cos=np.abs(adot),
        )


@dataclass
class PairEnergies:
    """Energy terms (B,) and per-sample quantities of a batch of pairs."""

    smooth: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    planar: np.ndarray
    length: np.ndarray
    n_dot_t1: np.ndarray  # (B, N) n · T̂1
    closure_c: np.ndarray  # (B, N) per-class closure constraint values (≤ 0 feasible)


def energies(
    geo: PairGeometry,
    spec: PairSpec,
    cls: str,
    gamma0: float,
    unit_mm: float,
    axial_min: float,
    arm_min_mm: float = 0.0,
    radius_min_mm: float = 0.0,
    c1_radius_max_mm: float = 0.0,
) -> PairEnergies:
    """Energy terms of Eq. 21–23 and 19, normalized by the sample count."""
    n_s = geo.c2.shape[1]
    t2h = _unit(geo.c2d)
    t1h = _unit(geo.t1_local)
    # E_smth: tangent turning of both curves in their own body frames; scaled by N so
    # it approximates ∫|dT̂/dt|² dt and does not depend on the sample count, then by
    # 1/360² so that at the paper's N = 360 it equals the paper's sum divided by N.
    scale = n_s / 360.0**2
    smooth = scale * (
        np.sum((np.roll(t2h, -1, axis=1) - t2h) ** 2, axis=(1, 2))
        + np.sum((np.roll(t1h, -1, axis=1) - t1h) ** 2, axis=(1, 2))
    )
    T1h = _unit(geo.T1)
    T2h = _unit(geo.T2)
    tangent = np.mean(np.sum((T1h - T2h) ** 2, axis=-1), axis=1)
    ndt = np.sum(geo.n * T1h, axis=-1)
    normal = np.mean(ndt**2, axis=1)
    kappa = geo.c2dd - np.sum(geo.c2dd * t2h, axis=-1, keepdims=True) * t2h
    planar = np.mean(np.sum((geo.n2 - _unit(kappa)) ** 2, axis=-1), axis=1)
    length = np.mean(np.linalg.norm(geo.c2d, axis=-1), axis=1)
    p, n = geo.p, geo.n
    tau = _cross(p, n)
    pn = np.maximum(np.sqrt(np.sum(p * p, axis=-1)), 1e-9)
    pxy = np.maximum(np.sqrt(p[..., 0] ** 2 + p[..., 1] ** 2), 1e-9)
    sg = math.sin(gamma0)
    # the torque arm itself, in units, with the pair's sign (play = clearance / arm)
    arm_c = (
        [(arm_min_mm / unit_mm - spec.torque_sign * tau[..., 2]) * (unit_mm / arm_min_mm)]
        if arm_min_mm > 0 and spec.torque_sign and cls in ("1R", "1R1T")
        else []
    )
    # the contact's distance from the follower's joint (1R/1R1T: its axis; 3R: its pivot),
    # where the printed joint (pin, rod, ball) and the connector down the axis stand
    rad_c = (
        [(radius_min_mm / unit_mm - (pn if cls == "3R" else pxy)) * (unit_mm / radius_min_mm)]
        if radius_min_mm > 0
        else []
    )
    # the contact's distance from the driver axis (the radius of c1): a driver whose
    # curves all stay inside a circle that misses the follower's joint sweeps a solid of
    # revolution that leaves the joint and its support a way in (3R: the pivot's post)
    c1r_c = (
        [
            (np.hypot(geo.c1[..., 0], geo.c1[..., 1]) - c1_radius_max_mm / unit_mm)
            * (unit_mm / c1_radius_max_mm)
        ]
        if c1_radius_max_mm > 0
        else []
    )
    # the distance bounds hold for every class, after its own closure constraint
    rad_c = rad_c + c1r_c
    if cls == "3R":
        cc = (np.sum(n * p, axis=-1) / pn) ** 2 - sg**2  # Eq. 30
        if rad_c:
            cc = np.concatenate([cc, *rad_c], axis=-1)
    elif cls == "1R":
        # Torque arm about z is the horizontal distance: q is the tangential component
        # of n (the cosine of the pressure angle), the 1R analogue of Eq. 30.
        q = tau[..., 2] / pxy
        if spec.torque_sign:
            cc = np.concatenate([sg - spec.torque_sign * q, *arm_c, *rad_c], axis=-1)
        else:
            cc = np.concatenate([sg**2 - q**2, *rad_c], axis=-1)
    else:  # 1R1T: the (n_z, τ_z/|p_xy|) projection must stay away from zero, with signs if set
        q = tau[..., 2] / pxy
        parts = []
        if spec.torque_sign:
            parts += [sg - spec.torque_sign * q, *arm_c]
        if spec.axial_sign:
            parts.append(axial_min - spec.axial_sign * n[..., 2])
        if not parts:
            parts.append(sg**2 - (q**2 + n[..., 2] ** 2))
        parts += rad_c
        cc = np.concatenate(parts, axis=-1) if len(parts) > 1 else parts[0]
    return PairEnergies(
        smooth=smooth,
        tangent=tangent,
        normal=normal,
        planar=planar,
        length=length,
        n_dot_t1=ndt,
        closure_c=cc,
    )
