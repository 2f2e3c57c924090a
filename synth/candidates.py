"""Candidate conjugate curve pairs for one band: seeding and the SLSQP solve.

Each candidate solves Eq. 24 (energies E_smth, E_tang, E_norm, E_plan, plus E_vary for
diversity) subject to the length bounds, the z-band of Eq. 31 on the control points
(a closed cubic B-spline stays in the convex hull of its control points), the per-class
C_closure of Eq. 29–30 at every sample, the relative-velocity condition |n·T̂1| ≤ δ at
every sample, and the validity of the normal-plane frame.

SLSQP (nlopt LD_SLSQP) stops early ("roundoff-limited") on badly scaled problems with
hundreds of inequality constraints, so: lengths are in paper units, energies are
normalized by the sample count, constraints are O(1), the gradient is a batched forward
difference (one vectorized evaluation of 1 + n_vars parameter vectors), and the solve
starts from a least-squares penalty pre-solve (L-BFGS) that brings the seed close to
feasibility.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import nlopt
import numpy as np

from synth import bspline
from synth.conjugate import (
    N_CTRL_CURVE,
    N_CTRL_FRAME,
    N_CTRL_THETA,
    N_VARS,
    PairGeometry,
    PairKinematics,
    PairSpec,
    Weights,
    energies,
    rotation_minimizing_frame,
)


@dataclass(frozen=True)
class CandidateSettings:
    """Numbers of the per-band problem (paper values; lengths in paper units)."""

    # L1, L2: c2's length bounds, the paper's 4π–6π (its units, d_x ≈ 6). The carve-aware
    # search (synth.search.carve_aware_settings) uses loops a quarter as long: long loops
    # crumple into hairpins whose other branch sweeps through the designed driver contacts.
    length_min: float = 4.0 * math.pi  # L1
    length_max: float = 6.0 * math.pi  # L2
    gamma0: float = math.radians(10.0)
    gamma_margin: float = math.radians(1.5)  # the solver's C_closure is this much tighter

    def solver_gamma(self, cls: str) -> float:
        """γ the solver uses: tighter than γ0 so C_closure holds between its samples.

        For 1R/1R1T γ0 is a lower bound on the push angle (larger is tighter); for 3R
        (Eq. 30) n must stay within γ0 of perpendicular to p (smaller is tighter).
        """
        return self.gamma0 - self.gamma_margin if cls == "3R" else self.gamma0 + self.gamma_margin

    axial_min: float = 0.15  # 1R1T: |n·z| ≥ this when an axial sign is required
    max_n_dot_t1: float = 0.02  # δ of the relative-velocity constraint
    frame_cos_max: float = math.cos(math.radians(12.0))
    weights: Weights = field(default_factory=Weights)
    vary_sigma: float = 0.5
    n_opt_samples: int = 120
    presolve_iters: int = 40
    slsqp_iters: int = 400
    unit_mm: float = 5.0
    # 1R/1R1T: least torque arm |(p × n)·z| of a contact, mm (0: none). The play a
    # clearance c leaves is about c / arm (0.2 mm at a 1 mm arm: 11°), and the paper's
    # angle bound γ0 alone allows arms of |p_xy|·sin γ0.
    arm_min_mm: float = 0.0
    # least distance of a contact from the follower's joint (1R/1R1T: its axis, 3R: its
    # pivot), mm (0: none): the printed pin, rod or ball and the connector down the
    # axis stand there, and a c2 inside them is not on the printed follower
    radius_min_mm: float = 0.0
    # largest distance of a contact from the driver axis (the radius of c1), mm (0: none):
    # a driver inside a circle that misses the follower's joint leaves the joint's support
    # a way in (3R: the ball post reaches the pivot through the driver's sweep)
    c1_radius_max_mm: float = 0.0
    # 1R/1R1T: an energy term (not a bound) that pulls every sample's torque arm towards
    # this, mm (0: none): the play c / arm falls where any live contact has a long arm,
    # so the bands need long arms over parts of the period, not a bound over all of it
    # (which leaves no feasible loop; docs/synthesis.md, 'Play at the clearance')
    arm_target_mm: float = 0.0
    arm_weight: float = 1.0


@dataclass
class Candidate:
    """A solved pair: parameters, its fixed spec and measured quality."""

    x: np.ndarray
    spec: PairSpec
    energy: float
    terms: dict[str, float]
    max_violation: float
    max_abs_n_dot_t1: float
    feasible: bool
    status: str
    seed_kind: str = ""

    @property
    def control_points(self) -> np.ndarray:
        return self.x[: 3 * N_CTRL_CURVE].reshape(N_CTRL_CURVE, 3)

    @property
    def theta_control_points(self) -> np.ndarray:
        return self.x[3 * N_CTRL_CURVE :]


def arm_shortfall(geo: PairGeometry, sign: int, target: float) -> np.ndarray:
    """Mean squared shortfall of the signed torque arm sign·(p × n)·z below `target`
    (paper units), relative to it: (B,). Zero where every sample reaches it."""
    tau = geo.p[..., 0] * geo.n[..., 1] - geo.p[..., 1] * geo.n[..., 0]
    short = np.maximum(target - sign * tau, 0.0) / target
    return np.mean(short**2, axis=-1)


class PairProblem:
    """Objective and constraints of one candidate, with a cached batched Jacobian."""

    def __init__(
        self,
        kin: PairKinematics,
        spec: PairSpec,
        cls: str,
        settings: CandidateSettings,
        avoid: list[np.ndarray] | None = None,
    ) -> None:
        self.kin = kin
        self.spec = spec
        self.cls = cls
        self.s = settings
        self.avoid = [a[: 3 * N_CTRL_CURVE] for a in (avoid or [])]
        self._key: bytes | None = None
        self._f: np.ndarray | None = None
        self._c: np.ndarray | None = None
        self.best_score: tuple | None = None
        self.best_x: np.ndarray | None = None

    # Objective and constraints for a batch of parameter vectors.
    def evaluate(self, xb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        s, w = self.s, self.s.weights
        geo = self.kin.geometry(xb, self.spec)
        e = energies(
            geo,
            self.spec,
            self.cls,
            s.solver_gamma(self.cls),
            s.unit_mm,
            s.axial_min + 0.02,
            1.02 * s.arm_min_mm,  # the solver's margin, as for γ0
            1.02 * s.radius_min_mm,
            s.c1_radius_max_mm / 1.02,
        )
        f = w.smooth * e.smooth + w.tangent * e.tangent + w.normal * e.normal + w.planar * e.planar
        if s.arm_target_mm > 0 and self.spec.torque_sign and self.cls in ("1R", "1R1T"):
            f = f + s.arm_weight * arm_shortfall(
                geo, self.spec.torque_sign, s.arm_target_mm / s.unit_mm
            )
        if self.avoid:
            cp = xb[:, : 3 * N_CTRL_CURVE]
            for a in self.avoid:
                d2 = np.mean((cp - a) ** 2, axis=1) * 3.0  # mean squared point distance
                f = f + w.vary * np.exp(-d2 / s.vary_sigma**2)
        z = xb[:, 2 : 3 * N_CTRL_CURVE : 3]
        zmin, zmax = self.spec.band
        cons = [
            ((s.length_min - e.length) / s.length_min)[:, None],
            ((e.length - s.length_max) / s.length_min)[:, None],
            zmin - z,
            z - zmax,
            e.closure_c,
            (e.n_dot_t1**2 - s.max_n_dot_t1**2) / s.max_n_dot_t1,
            geo.frame_cos**2 - s.frame_cos_max**2,
        ]
        c = np.concatenate(cons, axis=1)
        return f, c

    def n_constraints(self) -> int:
        return self.evaluate(np.zeros((1, N_VARS)) + 0.1)[1].shape[1]

    def _jac(self, x: np.ndarray) -> None:
        key = x.tobytes()
        if key == self._key:
            return
        h = 1e-6 * np.maximum(1.0, np.abs(x))
        xb = np.vstack([x, x + np.diag(h)])
        f, c = self.evaluate(xb)
        self._key = key
        self._f = (f[0], (f[1:] - f[0]) / h)
        self._c = (c[0], ((c[1:] - c[0]) / h[:, None]).T)
        # Remember the best point seen (feasibility first), so a solver that stops
        # with an exception still returns its progress.
        merit = (float(np.max(c[0])), float(f[0]))
        viol = max(merit[0], 0.0)
        score = (viol > 1e-6, viol, merit[1])
        if self.best_score is None or score < self.best_score:
            self.best_score = score
            self.best_x = x.copy()

    def objective(self, x: np.ndarray, grad: np.ndarray) -> float:
        self._jac(x)
        if grad.size:
            grad[:] = self._f[1]
        return float(self._f[0])

    def constraints(self, result: np.ndarray, x: np.ndarray, grad: np.ndarray) -> None:
        self._jac(x)
        result[:] = self._c[0]
        if grad.size:
            grad[:] = self._c[1]

    def penalty(self, x: np.ndarray, grad: np.ndarray, mu: float) -> float:
        self._jac(x)
        f, df = self._f
        c, dc = self._c
        v = np.maximum(c, 0.0)
        val = f + mu * float(np.sum(v**2))
        if grad.size:
            grad[:] = df + mu * 2.0 * (v @ dc)
        return val


def _solve(
    problem: PairProblem, x0: np.ndarray, settings: CandidateSettings
) -> tuple[np.ndarray, str]:
    x = x0.copy()
    # Penalty pre-solve: bring the seed close to feasibility so SLSQP starts well.
    for mu in (10.0, 100.0) if settings.presolve_iters > 0 else ():
        opt = nlopt.opt(nlopt.LD_LBFGS, N_VARS)
        opt.set_min_objective(lambda xx, g, mu=mu: problem.penalty(xx, g, mu))
        opt.set_maxeval(settings.presolve_iters)
        opt.set_ftol_rel(1e-8)
        try:
            x = opt.optimize(x)
        except Exception:  # noqa: BLE001 - nlopt raises its own runtime_error types
            pass
        if problem.best_x is not None:
            x = problem.best_x.copy()
    m = problem.n_constraints()
    problem.best_score = None  # SLSQP's result is chosen among its own iterates
    opt = nlopt.opt(nlopt.LD_SLSQP, N_VARS)
    opt.set_min_objective(problem.objective)
    opt.add_inequality_mconstraint(problem.constraints, np.full(m, 1e-7))
    opt.set_maxeval(settings.slsqp_iters)
    opt.set_ftol_rel(1e-7)
    opt.set_xtol_rel(1e-7)
    status = "ok"
    best = x
    try:
        best = opt.optimize(x)
        status = {
            nlopt.FTOL_REACHED: "ftol",
            nlopt.XTOL_REACHED: "xtol",
            nlopt.MAXEVAL_REACHED: "maxeval",
            nlopt.SUCCESS: "success",
        }.get(opt.last_optimize_result(), str(opt.last_optimize_result()))
    except nlopt.RoundoffLimited:
        status = "roundoff-limited"
    except Exception as exc:  # noqa: BLE001 - nlopt's runtime_error is not a RuntimeError
        status = f"failed: {type(exc).__name__}"
    if problem.best_x is not None:
        best = problem.best_x
    return np.asarray(best, dtype=float), status


WP = {
    "m": (1, 2),
    "amp": (0.55, 0.9),
    "r": (0.8, 1.1),
    "y": (0.3, 1.0),
    "x": (-0.5, 0.5),
    "ax": (0.0, 0.3),
}


def seed_curve(
    rng: np.random.Generator,
    kin: PairKinematics,
    cls: str,
    band: tuple[float, float],
    settings: CandidateSettings,
    kind: str,
) -> tuple[np.ndarray, np.ndarray]:
    """Control points of a seed curve c2 in the band, and its frame axis.

    kinds:
    * "wpath" — the contact path p(t) is chosen in W (near a fixed point off the line
      of centres, oscillating vertically m = 2–3 times per period and along x at twice
      that rate), and c2 = M2⁻¹ p. For parallel axes the torque of a conjugate normal
      is ∝ p_y (DESIGN.md notes), so p_y keeps its sign; the vertical motion gives the
      normal room to push, and the x motion closes the path (the x drift that a
      one-way push needs is paid back when the contact moves fast vertically).
    * "loop" — a circle around the follower axis, once per period in either direction,
      tilted and waved so the normal has room (the 3R seed DESIGN.md suggests).
    """
    t = kin.t
    zmid = 0.5 * (band[0] + band[1])
    half = 0.5 * (band[1] - band[0])
    axis = np.array([0.0, 0.0, 1.0])
    if kind == "wpath":
        m = int(rng.integers(WP["m"][0], WP["m"][1] + 1))
        amp = rng.uniform(*WP["amp"]) * half
        r = rng.uniform(*WP["r"]) * settings.length_min / (2 * math.pi)
        y0 = r * rng.uniform(*WP["y"]) * (1.0 if rng.random() < 0.5 else -1.0)
        if settings.arm_min_mm > 0 or settings.radius_min_mm > 0:
            # the torque arm is about |p_y| here: start the path beyond the bounds
            arm = max(settings.arm_min_mm, settings.radius_min_mm) / settings.unit_mm
            y0 = math.copysign(max(abs(y0), arm * rng.uniform(1.1, 1.5)), y0)
        x0 = rng.uniform(*WP["x"]) * r
        ax = rng.uniform(*WP["ax"]) * r / m
        ph, phx = rng.uniform(0, 2 * math.pi, 2)
        z = zmid + amp * np.sin(2 * math.pi * m * t + ph)
        x = x0 + ax * np.cos(4 * math.pi * m * t + phx)
        if cls != "3R" and rng.random() < 0.7:
            # Conjugate torque needs ṗ_x ≈ −α'·p_y where the contact does not move
            # vertically, and lets it run back where it moves fast vertically
            # (cot β = (ṗ_x + α' p_y)/ṗ_z): x = x0 − p_y(α − α0) + λ∫ż², with λ so
            # that the path closes over the period.
            alpha = np.unwrap(np.arctan2(kin.R2[:, 1, 0], kin.R2[:, 0, 0]))
            zd2 = (2 * math.pi * m * amp * np.cos(2 * math.pi * m * t + ph)) ** 2
            drift = 2 * math.pi * kin.motion_turns
            lam = drift * y0 / max(np.mean(zd2), 1e-9)
            x = x0 - y0 * (alpha - alpha[0]) + lam * np.cumsum(zd2) / len(t)
        p = np.stack([x, y0 + 0.0 * t, z], axis=1)
        if cls == "3R":
            # With n ⊥ p (Eq. 30) and n ⊥ T1, T2 must lie in span(p, v1 − v2); off the
            # pivot plane that keeps a contact that slides tangentially near the line of
            # centres (ψ ≈ 0 or 180°). So the contact stays there in W and slides along y
            # (and a little in z); the follower's tilt adds the rest of c2's length.
            # Integrate ṗ = ω2 × p + b(t)·v̂_rel: the contact rides with the follower
            # and slides along the relative velocity, so T2 = ṗ − v2 ∈ span(p, v_rel)
            # and the conjugate normal is ⊥ p as Eq. 30 wants.
            side = 1.0 if rng.random() < 0.75 else -1.0
            psi0 = rng.uniform(-0.3, 0.3)
            rad = r * rng.uniform(0.85, 1.15)
            pc = np.array([side * rad * math.cos(psi0), side * rad * math.sin(psi0), zmid])
            length = rng.uniform(1.0, 1.25) * settings.length_min
            mm = int(rng.integers(1, 3))
            ph_b = rng.uniform(0, 2 * math.pi)
            b = np.sin(2 * math.pi * mm * t + ph_b)
            b *= length / max(np.mean(np.abs(b)), 1e-9)
            dt = 1.0 / len(t)
            pts = np.empty((len(t), 3))
            cur = pc.copy()
            f_pt = np.array([kin.d_x, 0.0, 0.0])
            for i in range(len(t)):
                pts[i] = cur
                w2 = kin.omega2[i]
                v2 = np.cross(w2, cur)
                vrel = 2 * math.pi * np.cross([0.0, 0.0, 1.0], cur - f_pt) - v2
                cur = cur + dt * (v2 + b[i] * vrel / max(np.linalg.norm(vrel), 1e-9))
            c2 = np.einsum("nji,nj->ni", kin.R2, pts)
            gap = np.einsum("ji,j->i", kin.R2[0], cur) - c2[0]
            c2 -= gap[None, :] * t[:, None]
            zr = np.abs(c2[:, 2] - zmid).max()
            if zr > 0.92 * half:
                c2[:, 2] = zmid + (c2[:, 2] - zmid) * 0.92 * half / zr
            cp = bspline.fit(c2, t, N_CTRL_CURVE)
            cp[:, 2] = np.clip(cp[:, 2], band[0] + 1e-3, band[1] - 1e-3)
            return cp, axis
        rel = p - kin.trans
        c2 = np.einsum("nji,nj->ni", kin.R2, rel)
        c2[:, 2] = zmid + (c2[:, 2] - zmid) * min(
            1.0, 0.92 * half / max(np.abs(c2[:, 2] - zmid).max(), 1e-9)
        )
    else:
        r = rng.uniform(settings.length_min, settings.length_max) / (2 * math.pi) * 1.02
        m = int(rng.integers(1, 3))
        zamp = rng.uniform(0.2, 0.75) * half
        ramp = rng.uniform(0.0, 0.2) * r
        ph1, ph2, psi = rng.uniform(0, 2 * math.pi, 3)
        d = 1.0 if rng.random() < 0.5 else -1.0
        ang = d * 2 * math.pi * t + psi
        rad = r + ramp * np.sin(m * ang + ph2)
        z = zamp * np.sin(m * ang + ph1)
        c2 = np.stack([rad * np.cos(ang), rad * np.sin(ang), z], axis=1)
        if cls == "3R" and rng.random() < 0.5:
            # Off the pivot plane a conjugate normal ⊥ p wants the contact near the
            # line of centres: a loop beside the axis (not around it) keeps ψ within
            # about ±45° of the driver side (or of the far side).
            side = 1.0 if rng.random() < 0.7 else -1.0
            c2[:, 0] += side * r * rng.uniform(1.1, 1.5)
        if cls == "3R":
            tilt = rng.uniform(math.radians(5), math.radians(25))
            az = rng.uniform(0, 2 * math.pi)
            k = np.array([math.cos(az), math.sin(az), 0.0])
            kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
            rot = np.eye(3) + math.sin(tilt) * kx + (1 - math.cos(tilt)) * kx @ kx
            c2 = c2 @ rot.T
            axis = rot @ axis
        zr = np.abs(c2[:, 2]).max()
        if zr > 0.92 * half:
            c2[:, 2] *= 0.92 * half / zr
        c2[:, 2] += zmid
    cp = bspline.fit(c2, t, N_CTRL_CURVE)
    cp[:, 2] = np.clip(cp[:, 2], band[0] + 1e-3, band[1] - 1e-3)
    return cp, axis


def frame_reference(kin: PairKinematics, cp: np.ndarray) -> tuple[float, ...]:
    """Reference field of the normal-plane frame: the curve's rotation-minimizing frame,
    fitted by a closed B-spline so the frame is defined (and smooth) at every t and
    stays valid while the final solve changes the curve a little."""
    pts = kin.B0 @ cp
    tan = kin.B1 @ cp
    r = rotation_minimizing_frame(pts, tan)
    ref = bspline.fit(r, kin.t, N_CTRL_FRAME)
    return tuple(float(v) for v in ref.reshape(-1))


def screened_seed(
    rng: np.random.Generator,
    kin: PairKinematics,
    cls: str,
    band: tuple[float, float],
    settings: CandidateSettings,
    n_screen: int = 24,
    want: tuple[int, int] | None = None,
) -> tuple[np.ndarray, PairSpec, str]:
    """The most promising of n_screen random seeds.

    ``want`` = (torque sign, axial sign) asks for a seed of that push type (1R, 1R1T;
    0 = either): form closure needs bands of every type, so the pools ask for each in
    turn. Without a seed of that type the best one of any type is returned.

    Each seed curve gets its frame (rotation-minimizing, `frame_reference`) and θ fitted
    to its conjugate normal (`seed_theta`, both orientations); the seeds are scored in
    one batched call by their worst C_closure value, n·T̂1 and length violation.
    Seeding the solver from the best one is much cheaper than solving many poor seeds.
    """
    xs, specs = [], []
    for _ in range(n_screen):
        if cls == "3R":
            kind = "loop" if rng.random() < 0.5 else "wpath"
        else:
            kind = "wpath" if rng.random() < 0.85 else "loop"
        cp, _axis = seed_curve(rng, kin, cls, band, settings, kind)
        ref = frame_reference(kin, cp)
        modes = ("conjugate", "wobble") if cls == "3R" else ("conjugate",)
        for orient, mode in ((o, md) for o in (1, -1) for md in modes):
            spec = PairSpec(band=band, frame_ref=ref)
            th, winding, _ = seed_theta(kin, cp, spec, orient, mode)
            x = np.concatenate([cp.reshape(-1), th])
            spec = replace(spec, winding=winding)
            if cls != "3R":
                geo = kin.geometry(x, spec)
                tau = np.cross(geo.p[0], geo.n[0])[:, 2]
                spec = replace(spec, torque_sign=1 if np.mean(tau) >= 0 else -1)
                if cls == "1R1T":
                    nz = float(np.mean(geo.n[0][:, 2]))
                    if abs(nz) > 0.1:
                        spec = replace(spec, axial_sign=1 if nz > 0 else -1)
            xs.append(x)
            specs.append((spec, kind))
    scores = []
    for x, (spec, _kind) in zip(xs, specs, strict=True):
        geo = kin.geometry(x, spec)
        e = energies(
            geo,
            spec,
            cls,
            settings.solver_gamma(cls),
            settings.unit_mm,
            settings.axial_min,
            # a seed's contacts far off the driver's circle are the hardest to pull in
            c1_radius_max_mm=settings.c1_radius_max_mm,
        )
        len_pen = max(settings.length_min - float(e.length[0]), 0.0) + max(
            float(e.length[0]) - settings.length_max, 0.0
        )
        scores.append(
            float(np.max(e.closure_c))
            + float(np.max(np.abs(e.n_dot_t1)))
            + 0.2 * len_pen / settings.length_min
        )
    order = np.argsort(scores)
    i = int(order[0])
    if want is not None:
        for j in order:
            sp = specs[int(j)][0]
            if (not want[0] or sp.torque_sign == want[0]) and (
                not want[1] or sp.axial_sign == want[1]
            ):
                i = int(j)
                break
    spec, kind = specs[i]
    return xs[i], replace(spec, axis=(0.0, 0.0, 1.0)), kind


def seed_theta(
    kin: PairKinematics,
    cp: np.ndarray,
    spec: PairSpec,
    orient: int,
    mode: str = "conjugate",
) -> tuple[np.ndarray, int, np.ndarray]:
    """θ control points and winding that reproduce a seed normal in the frame of ``spec``.

    mode "conjugate": orient·unit(T2 × T1), the exact conjugate normal; mode "wobble":
    orient·unit(T2 × p), ⊥ p as Eq. 30 wants (DESIGN.md's 3R seed; it is also the
    conjugate normal where T1 ∥ T2, where unit(T2 × T1) is undefined).
    Returns the θ control points, the winding and the seed normals in W (N,3).
    """
    x = np.concatenate([cp.reshape(-1), np.zeros(N_CTRL_THETA)])
    base = replace(spec, winding=0, exact_normal=0)
    geo = kin.geometry(x, base)
    if mode == "wobble":
        nstar = np.cross(geo.T2[0], geo.p[0])
        nstar *= orient / np.maximum(np.linalg.norm(nstar, axis=1, keepdims=True), 1e-12)
    else:
        nstar = kin.geometry(x, replace(base, exact_normal=orient)).n[0].copy()
    # unit(T2 × T1) flips where T1 ∥ T2 (a removable singularity: there any n ⊥ T2 is
    # conjugate); continue it with a consistent sign instead.
    for i in range(1, len(nstar)):
        if np.dot(nstar[i], nstar[i - 1]) < 0:
            nstar[i] = -nstar[i]
    n2 = np.einsum("nji,nj->ni", kin.R2, nstar)
    # Frame of the spec at θ = 0 (N) and θ = π/2 (B).
    nf = geo.n2[0]
    that = geo.c2d[0] / np.linalg.norm(geo.c2d[0], axis=1, keepdims=True)
    bf = np.cross(that, nf)
    theta = np.unwrap(np.arctan2(np.sum(n2 * bf, 1), np.sum(n2 * nf, 1)))
    step = theta[1] - theta[0]
    winding = int(round((theta[-1] + step - theta[0]) / (2 * math.pi)))
    resid = theta - 2 * math.pi * winding * kin.t
    return bspline.fit(resid, kin.t, N_CTRL_THETA), winding, nstar


def solve_candidate(
    kin: PairKinematics,
    cls: str,
    band: tuple[float, float],
    settings: CandidateSettings,
    rng: np.random.Generator,
    avoid: list[np.ndarray] | None = None,
    want: tuple[int, int] | None = None,
) -> Candidate:
    """Seed and solve one candidate pair in a band.

    The best of several screened seeds (`screened_seed`) starts a penalty pre-solve and
    SLSQP on Eq. 24 with the constraints. The sign constraints of C_closure (torque
    sign for 1R/1R1T, axial sign for 1R1T) come from the seed and hold for the period.
    """
    # Asking for a push type leaves fewer good seeds to choose from: screen more.
    n_screen = 48 if want else 24
    x0, spec, kind = screened_seed(rng, kin, cls, band, settings, n_screen=n_screen, want=want)
    x, status = _solve(PairProblem(kin, spec, cls, settings, avoid), x0, settings)
    return assess(kin, x, spec, cls, settings, status, kind)


def assess(
    kin: PairKinematics,
    x: np.ndarray,
    spec: PairSpec,
    cls: str,
    settings: CandidateSettings,
    status: str = "",
    seed_kind: str = "",
) -> Candidate:
    """Measure a solved candidate (on the kinematics given, usually N = 360)."""
    problem = PairProblem(kin, spec, cls, settings)
    f, c = problem.evaluate(x[None, :])
    geo = kin.geometry(x, spec)
    e = energies(
        geo,
        spec,
        cls,
        settings.gamma0,
        settings.unit_mm,
        settings.axial_min,
        settings.arm_min_mm,
        settings.radius_min_mm,
        settings.c1_radius_max_mm,
    )
    # Relative-velocity constraint is reported separately; feasibility uses the rest
    # plus the acceptance bound of the product (0.05).
    viol = float(np.max(c[0]))
    max_ndt = float(np.max(np.abs(e.n_dot_t1)))
    terms = {
        "E_smth": float(e.smooth[0]),
        "E_tang": float(e.tangent[0]),
        "E_norm": float(e.normal[0]),
        "E_plan": float(e.planar[0]),
        "length": float(e.length[0]),
    }
    # The solver runs with a margin (γ0 + opt_margin); here the plain γ0 must hold.
    ok_other = all(
        float(np.max(part)) <= 1e-4
        for part in (
            (settings.length_min - e.length) / settings.length_min,
            (e.length - settings.length_max) / settings.length_min,
            e.closure_c[0],
            geo.frame_cos[0] ** 2 - settings.frame_cos_max**2,
        )
    )
    z = x[2 : 3 * N_CTRL_CURVE : 3]
    in_band = bool(np.all(z >= spec.band[0] - 1e-6) and np.all(z <= spec.band[1] + 1e-6))
    feasible = ok_other and in_band and max_ndt <= 0.05
    return Candidate(
        x=np.asarray(x, dtype=float),
        spec=spec,
        energy=float(f[0]),
        terms=terms,
        max_violation=viol,
        max_abs_n_dot_t1=max_ndt,
        feasible=feasible,
        status=status,
        seed_kind=seed_kind,
    )
