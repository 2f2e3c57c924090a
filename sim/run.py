"""Running a built model: a stepping plant (for scripts and a rig plant) and the
constant-speed check against the target motion.

The target is a function of the driver angle, not of time: each recorded follower
pose is compared with M2(φ/2π) at the driver angle φ measured at that instant.
SI inside MuJoCo; results in mm and degrees.
"""

from __future__ import annotations

import gc
import math
import os
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from sim.jam_hold import hold_note, jam_hold
from sim.model import MM, BuiltModel
from synth.friction import force_gain, friction_angle_deg, push_angle_deg
from synth.geometry.forking import fork_context
from synth.mechanism_io import follower_poses, mechanism_motion, pair_samples
from synth.play import ORIENTATION_LIMIT_DEG, TRANSLATION_LIMIT_MM

_VOIDING_WARNINGS = ("mjWARN_CONTACTFULL", "mjWARN_CNSTRFULL", "mjWARN_BADQACC")


class Plant:
    """A MuJoCo mechanism that can be stepped: set the servo goal, step, read back.

    Angles in rad, torque in N·m, poses in mm (4×4, follower frame → W).
    """

    def __init__(self, built: BuiltModel, gravity: tuple[float, float, float] | None = None):
        self.built = built
        self.model = built.model
        if gravity is not None:
            self.model.opt.gravity[:] = gravity
        self.data = mujoco.MjData(self.model)
        self._jd = self.model.joint("driver")
        self._qd = int(self.model.jnt_qposadr[self._jd.id])
        self._vd = int(self.model.jnt_dofadr[self._jd.id])
        self._servo = self.model.actuator("servo").id
        self._fid = self.model.body("follower").id
        self.reset()

    def reset(self) -> None:
        """Driver at φ = 0, follower at the target pose of t = 0, at rest."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self.built.qpos0
        self.data.ctrl[self._servo] = 0.0
        mujoco.mj_forward(self.model, self.data)

    @property
    def timestep_s(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def set_goal(self, angle_rad: float) -> None:
        """Servo goal position (rad, unwrapped: multi-turn like extended position mode)."""
        self.data.ctrl[self._servo] = angle_rad

    def step(self, n: int = 1) -> None:
        mujoco.mj_step(self.model, self.data, nstep=n)

    @property
    def driver_angle_rad(self) -> float:
        return float(self.data.qpos[self._qd])

    @property
    def driver_velocity_rad_s(self) -> float:
        return float(self.data.qvel[self._vd])

    @property
    def driver_torque_nm(self) -> float:
        """Servo output torque (N·m), clipped at the stall torque like the real servo."""
        return float(self.data.actuator_force[self._servo])

    def follower_pose(self) -> np.ndarray:
        """Follower frame → W, mm."""
        m = np.eye(4)
        m[:3, :3] = self.data.xmat[self._fid].reshape(3, 3)
        m[:3, 3] = self.data.xpos[self._fid] / MM
        return m

    def solver_warnings(self) -> dict[str, int]:
        """MuJoCo's warnings that void a run, with their counts: the arena full (contacts
        or constraint rows dropped) or unstable accelerations (mjWARN_BADQACC)."""
        out = {}
        for name in _VOIDING_WARNINGS:
            n = int(self.data.warning[getattr(mujoco.mjtWarning, name)].number)
            if n:
                out[name] = n
        return out

    def contacts_per_pair(self) -> np.ndarray:
        """Number of active driver–follower contacts of each pair (K,)."""
        k = len(self.built.geometry.pairs)
        ncon = self.data.ncon
        if ncon == 0:
            return np.zeros(k, dtype=int)
        g = self.data.contact.geom[:ncon, 0]
        pair = self.built.geom_pair[g]
        pair = pair[pair >= 0]
        return np.bincount(pair, minlength=k)

    def contacts_mm(self) -> tuple[np.ndarray, np.ndarray]:
        """The active driver–follower contacts: positions (N,3) in W and penetration
        depths (N,), mm (MuJoCo's contact distance, negated: > 0 where the geoms overlap)."""
        ncon = self.data.ncon
        if ncon == 0:
            return np.zeros((0, 3)), np.zeros(0)
        con = self.data.contact
        g = con.geom[:ncon]
        # a driver-side and a follower-side geom (the model excludes every other pair)
        ours = (self.built.geom_side[g[:, 0]] >= 0) & (self.built.geom_side[g[:, 1]] >= 0)
        return con.pos[:ncon][ours] / MM, -con.dist[:ncon][ours] / MM

    def strongest_contacts(self, top: int = 8) -> list[dict[str, Any]]:
        """The `top` driver–follower contacts carrying the largest normal force (N), with
        position in W (mm), penetration (mm), the designed pair of each side's geom (None
        for a printed piece that is no pair's) and the geoms' names: what a jam presses."""
        ncon = self.data.ncon
        cls = self.built.mech["class"]
        out = []
        f6 = np.zeros(6)
        for i in range(ncon):
            con = self.data.contact[i]
            g0, g1 = int(con.geom[0]), int(con.geom[1])
            if self.built.geom_side[g0] < 0 and self.built.geom_side[g1] < 0:
                continue
            mujoco.mj_contactForce(self.model, self.data, i, f6)
            pairs = [int(self.built.geom_pair[g]) for g in (g0, g1)]
            pos = np.asarray(con.pos) / MM
            normal = np.asarray(con.frame[:3])  # from geom 0 towards geom 1
            out.append(
                {
                    "normal_force_n": float(f6[0]),
                    "position_mm": [round(float(v), 3) for v in pos],
                    "normal": [round(float(v), 4) for v in normal],
                    # how this contact's normal force loads the follower's motion: near 0
                    # it presses into the joint, and friction holds it (synth.friction)
                    "push_angle_deg": round(float(push_angle_deg(cls, pos, normal)), 2),
                    "penetration_mm": float(-con.dist / MM),
                    "pairs": [p if p >= 0 else None for p in pairs],
                    "geoms": [self.model.geom(g).name for g in (g0, g1)],
                }
            )
        out.sort(key=lambda c: -c["normal_force_n"])
        return out[:top]

    def what_holds(self) -> dict[str, Any]:
        """What holds the follower in the current contacts: a clamp, a wedge, a friction
        lock or none of them (an overload), with the least friction at which the
        contacts hold it by themselves (`sim.jam_hold`)."""
        return jam_hold(
            self.model,
            self.data,
            self._fid,
            int(self.model.jnt_bodyid[self._jd.id]),
            self.built.mech["class"],
            self.built.physics.friction,
            self.built.geom_pair,
        )

    def set_configuration(self, qpos: np.ndarray) -> None:
        """Put the joints at `qpos` (a recorded configuration) and recompute the contacts."""
        self.data.qpos[:] = qpos
        self.data.qvel[:] = 0.0
        mujoco.mj_forward(self.model, self.data)


@dataclass(frozen=True)
class RunSettings:
    periods: int = 5
    rpm: float = 10.0
    ramp_s: float = 0.3  # goal speed ramps up like a profile acceleration
    record_deg: float = 1.0  # record every ~1° of driver angle
    jam_hold_s: float = 0.2  # torque at the limit this long (or lag) = jam
    jam_lag_deg: float = 10.0
    orientation_limit_deg: float | None = None  # default per class
    translation_limit_mm: float = TRANSLATION_LIMIT_MM
    stop_on_jam: bool = True  # False: keep driving (benchmarks), the jam is still reported


def rotation_angle_deg(r: np.ndarray) -> np.ndarray:
    """Angle of rotation matrices (…,3,3), degrees."""
    tr = np.trace(r, axis1=-2, axis2=-1)
    return np.degrees(np.arccos(np.clip((tr - 1) / 2, -1.0, 1.0)))


def _lock_note(mech: dict[str, Any], jam: dict[str, Any], mu: float) -> str:
    """The designed contacts' push angles at the jam (synth.friction), recorded in `jam`,
    and a clause for the message: every one inside the friction cone is a friction lock."""
    n_s = 360
    i = int(round(jam["driver_angle_deg"] / 360.0 * n_s)) % n_s
    ps = pair_samples(mech, n_s)
    beta = [float(push_angle_deg(mech["class"], s.p[i], s.n[i])) for s in ps]
    phi = friction_angle_deg(mu)
    jam["push_angle_deg"] = beta
    jam["friction_angle_deg"] = phi
    angles = " / ".join(f"{b:.1f}°" for b in beta)
    inside = [k for k, b in enumerate(beta) if b < phi]
    head = f"; the designed contacts push at {angles} from the joint's load-only directions there"
    cone = f"the friction cone ({phi:.1f}° at μ {mu:g})"
    if beta and len(inside) == len(beta):
        return f"{head}, all inside {cone}: a friction lock"
    if inside:
        which = ", ".join(str(k) for k in inside)
        return f"{head}, pair {which} inside {cone}: it can wedge"
    gain = float(force_gain(min(beta), mu)) if beta else 0.0
    return (
        f"; push angles there {angles} (friction angle {phi:.1f}° at μ {mu:g}; the"
        f" smallest needs {gain:.0f}× the normal force of a push along the motion, synth.friction)"
    )


def _hardest_contact_note(jam: dict[str, Any]) -> str:
    """Where the jam presses hardest, as a clause for the message (empty if nothing
    touches): position, force, and that contact's own push angle."""
    if not jam.get("contacts"):
        return ""
    c = jam["contacts"][0]
    x, y, z = c["position_mm"]
    return (
        f"; pressed hardest at ({x:.1f}, {y:.1f}, {z:.1f}) mm, {c['normal_force_n']:.1f} N,"
        f" push angle {c['push_angle_deg']:.1f}° ({' / '.join(c['geoms'])})"
    )


def run_check(
    built: BuiltModel,
    gravity: tuple[float, float, float],
    settings: RunSettings | None = None,
    progress: Callable[[float], None] | None = None,
) -> dict[str, Any]:
    """Drive at constant speed for `periods`, compare with the target at the same driver
    angle, detect jams and a lost follower. Returns the run record (arrays + verdict)."""
    s = settings or RunSettings()
    mech = built.mech
    cls = mech["class"]
    motion = mechanism_motion(mech)
    o_lim = s.orientation_limit_deg or ORIENTATION_LIMIT_DEG[cls]
    plant = Plant(built, gravity)
    omega = s.rpm * 2 * math.pi / 60  # rad/s
    dt = plant.timestep_s
    total = 2 * math.pi * s.periods
    t_end = total / omega + s.ramp_s / 2  # goal reaches `total` here
    # record every ~record_deg of the goal
    every = max(1, int(round(math.radians(s.record_deg) / omega / dt)))
    limit = built.servo.stall_torque_nm
    recs: dict[str, list] = {
        k: [] for k in ("time", "phi", "goal", "torque", "contacts", "penetration", "qpos")
    }
    poses = []
    jam = None
    solver_fault: dict[str, Any] | None = None
    sat_since = None
    wall0 = time.perf_counter()
    n_steps = 0
    while True:
        t = plant.time_s
        # goal: constant speed after a smooth start (profile acceleration)
        goal = omega * (t * t / (2 * s.ramp_s) if t < s.ramp_s else t - s.ramp_s / 2)
        plant.set_goal(min(goal, total + math.radians(2)))
        try:
            plant.step(every)
        except (mujoco.FatalError, ValueError) as e:  # MuJoCo's engine error (arena full)
            solver_fault = {
                "driver_angle_deg": math.degrees(plant.driver_angle_rad),
                "error": str(e).splitlines()[0],
            }
            break
        n_steps += every
        phi = plant.driver_angle_rad
        tau = plant.driver_torque_nm
        recs["time"].append(plant.time_s)
        recs["phi"].append(phi)
        recs["goal"].append(goal)
        recs["torque"].append(tau)
        recs["contacts"].append(plant.contacts_per_pair())
        depth = plant.contacts_mm()[1]
        recs["penetration"].append(float(depth.max()) if len(depth) else 0.0)
        recs["qpos"].append(plant.data.qpos.copy())  # to pose the model again (print_overlap)
        poses.append(plant.follower_pose())
        if abs(tau) >= 0.98 * limit:
            sat_since = plant.time_s if sat_since is None else sat_since
        else:
            sat_since = None
        lag = math.degrees(goal - phi)
        if jam is None and (
            (sat_since is not None and plant.time_s - sat_since >= s.jam_hold_s)
            or (lag > s.jam_lag_deg and plant.time_s > s.ramp_s)
        ):
            jam = {
                "driver_angle_deg": math.degrees(phi),
                "torque_nm": tau,
                "lag_deg": lag,
                "time_s": plant.time_s,
                # where it presses: the designed contacts, or other printed material
                "contacts": plant.strongest_contacts(),
                # and whether those contacts alone can hold the follower
                "hold": plant.what_holds(),
            }
            if s.stop_on_jam:
                break
        if not np.all(np.isfinite(plant.data.qpos)):
            jam = {"driver_angle_deg": math.degrees(phi), "diverged": True}
            break
        if solver_fault is None and (w := plant.solver_warnings()):
            # MuJoCo ran out of room for contacts or constraints, or its accelerations
            # blew up: from here it dropped contacts the parts have
            solver_fault = {"driver_angle_deg": math.degrees(phi), "warnings": w}
        if phi >= total or plant.time_s > t_end + 2.0:
            break
        if progress is not None:
            progress(min(1.0, phi / total))
    wall = time.perf_counter() - wall0
    phi = np.asarray(recs["phi"])
    tt = np.mod(phi / (2 * math.pi), 1.0)
    target = follower_poses(mech, tt, motion)
    sim = np.asarray(poses).reshape(-1, 4, 4)  # none when MuJoCo stopped at once
    rel = np.einsum("nji,njk->nik", target[:, :3, :3], sim[:, :3, :3])
    ori = rotation_angle_deg(rel)
    trans = np.linalg.norm(sim[:, :3, 3] - target[:, :3, 3], axis=1)
    contacts = np.asarray(recs["contacts"])
    k = contacts.shape[1] if contacts.ndim == 2 else len(built.geometry.pairs)
    active = (contacts > 0).sum(axis=1) if contacts.size else np.zeros(len(phi))
    fails = []
    if jam is not None:
        what = (
            "diverged"
            if jam.get("diverged")
            else (
                f"torque {jam['torque_nm']:.2f} N·m (limit {limit:.2f}), lag {jam['lag_deg']:.1f}°"
                + _lock_note(mech, jam, built.physics.friction)
                + _hardest_contact_note(jam)
                + hold_note(jam["hold"])
            )
        )
        fails.append(f"jam at driver angle {jam['driver_angle_deg']:.1f}°: {what}")
    if solver_fault is not None and "error" in solver_fault:
        fails.append(
            f"MuJoCo stopped at driver angle {solver_fault['driver_angle_deg']:.1f}°:"
            f" {solver_fault['error']}"
        )
    elif solver_fault is not None:
        fails.append(
            f"MuJoCo warned at driver angle {solver_fault['driver_angle_deg']:.1f}°: "
            + ", ".join(f"{k} ×{n}" for k, n in solver_fault["warnings"].items())
            + " (contacts or constraints dropped: the run is not the parts')"
        )
    bad_o = np.nonzero(ori > o_lim)[0]
    bad_t = np.nonzero(trans > s.translation_limit_mm)[0] if cls == "1R1T" else np.array([])
    for idx, what, val, lim, unit in (
        (bad_o, "orientation error", ori, o_lim, "°"),
        (bad_t, "translation error", trans, s.translation_limit_mm, " mm"),
    ):
        if len(idx):
            i = int(idx[0])
            lost = int(active[i]) < k
            kind = "follower free (contacts lost)" if lost else "follower off target"
            fails.append(
                f"{kind}: {what} {val[i]:.2f}{unit} > {lim:g}{unit} at driver angle"
                f" {math.degrees(phi[i]):.1f}° ({int(active[i])} of {k} pairs in contact)"
            )
    sim_time = plant.time_s
    return {
        "gravity": list(map(float, gravity)),
        "pass": not fails,
        "failures": fails,
        "jam": jam is not None,
        "jam_detail": jam,
        "solver_warnings": solver_fault,
        "periods": s.periods,
        "periods_completed": float(phi[-1] / (2 * math.pi)) if len(phi) else 0.0,
        "rpm": s.rpm,
        "max_orientation_error_deg": float(ori.max()) if len(ori) else math.nan,
        "rms_orientation_error_deg": float(np.sqrt((ori**2).mean())) if len(ori) else math.nan,
        "max_translation_error_mm": float(trans.max()) if len(trans) else math.nan,
        "max_abs_torque_nm": float(np.abs(recs["torque"]).max()) if recs["torque"] else 0.0,
        # how deep the soft contacts let the parts into each other (MuJoCo's penetration)
        "max_contact_penetration_mm": float(max(recs["penetration"], default=0.0)),
        "contact_fraction_per_pair": (contacts > 0).mean(axis=0).tolist() if contacts.size else [],
        "min_pairs_in_contact": int(active.min()) if len(active) else 0,
        "sim_time_s": sim_time,
        "wall_time_s": wall,
        "real_time_factor": sim_time / wall if wall > 0 else math.nan,
        "steps": n_steps,
        "_arrays": {
            "phi": phi,
            "t": tt,
            "torque": np.asarray(recs["torque"]),
            "orientation_error_deg": ori,
            "translation_error_mm": trans,
            "contacts": contacts,
            "penetration_mm": np.asarray(recs["penetration"]),
            "qpos": np.asarray(recs["qpos"]),
            "sim_pose": sim,
            "target_pose": target,
        },
    }


# --- every gravity direction, in parallel where the platform forks -------------------

_WORKER: tuple[BuiltModel, RunSettings, Callable[[int, float], None] | None] | None = None


def _init_run_worker(
    built: BuiltModel, settings: RunSettings, progress: Callable[[int, float], None] | None
) -> None:
    global _WORKER
    _WORKER = (built, settings, progress)


def _progress_of(
    progress: Callable[[int, float], None] | None, i: int
) -> Callable[[float], None] | None:
    """The run-level progress callback of run i."""
    return (lambda f: progress(i, f)) if progress else None


def _run_one(job: tuple[int, tuple[float, float, float]]) -> dict[str, Any]:
    assert _WORKER is not None
    built, settings, progress = _WORKER
    i, g = job
    return run_check(built, g, settings, _progress_of(progress, i))


def parallel_runs(n_runs: int, workers: int) -> int:
    """How many runs `run_checks` runs at once: 1 (here, one after another) where the
    platform does not fork."""
    if fork_context() is None:
        return 1
    return max(1, min(workers, n_runs, os.cpu_count() or 1))


def run_checks(
    built: BuiltModel,
    gravities: list[tuple[float, float, float]],
    settings: RunSettings | None = None,
    progress: Callable[[int, float], None] | None = None,
    workers: int = 2,
) -> Iterator[dict[str, Any]]:
    """`run_check` in every gravity direction, yielded in the given order. The runs are
    independent, so up to `workers` run at once, each in a forked process that inherits
    the compiled model (a large model is never pickled, and its memory is shared until
    written; each run makes its own MjData). `progress(i, fraction)` is called from the
    run of gravities[i]. Where the platform does not fork, or for one run, they run here
    one after another. Stopping the iteration early cancels the runs not yet started."""
    s = settings or RunSettings()
    n = parallel_runs(len(gravities), workers)
    if n < 2:
        for i, g in enumerate(gravities):
            yield run_check(built, g, s, _progress_of(progress, i))
        return
    gc.collect()
    gc.freeze()  # the children's reference counting leaves the parent's objects shared
    try:
        with ProcessPoolExecutor(
            n,
            mp_context=fork_context(),
            initializer=_init_run_worker,
            initargs=(built, s, progress),
        ) as pool:
            futures = [pool.submit(_run_one, (i, g)) for i, g in enumerate(gravities)]
            try:
                for f in futures:
                    yield f.result()
            finally:
                for f in futures:
                    f.cancel()
    finally:
        gc.unfreeze()
