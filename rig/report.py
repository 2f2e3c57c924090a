"""Rig report: from the streaming log to `OUT/rig/summary.json`, plots and `report.html`.

Everything here works from the log files alone (rig/log.py), so `mpcmech rig report OUT`
rebuilds the same report from any log, complete or cut short: it tracks the saved frames
that have no pose yet, matches every frame to the driver angle at its exposure time and
compares the follower with the target.

Frame ↔ driver angle: exposure time = camera timestamp − camera latency (from the rig
calibration); the servo angle there is interpolated linearly in the servo log of the phase
that contains it (frames outside any phase's servo samples are not used). Motion time
t = direction · (θ − φ0) / 2π with the calibrated phase φ0; the target is M2(t).

Lag and hysteresis: per direction of turning, δ is the driver angle by which the follower
trails the target in the direction of motion (measured(θ) ≈ target(θ − s·δ), s = ±1),
fitted over all frames of that direction. `hysteresis_deg` = δ_forward + δ_backward, the
width of the loop in driver angle (a dead band of b degrees gives b); `phase_lag_deg` is
their mean (the forward δ when only forward was run).
"""

from __future__ import annotations

import html
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig.camera_model import matrix_to_quat_wxyz, matrix_to_rotvec, rotation_angle
from rig.log import POSE_COLUMNS, CsvStream, column, num, read_csv, read_events

TEST_PHASES = ("forward", "backward")
CALIBRATION_PHASES = ("calibration-forward", "calibration-backward", "calibration-slow")
MAX_STAMP_UNCERTAINTY_S = 0.003  # servo samples later than this beyond the usual are dropped
TRANSLATION_SCALE_MM = 20.0  # weight of translation against rotation in pose fits (rad/20 mm)
REVERSAL_CLEARANCE_DEG = 5.0  # more than any dead band the hysteresis threshold lets pass
MAX_GAP_ERROR_DEG = 0.25  # bound on the interpolation error across a gap in the servo log
STAMP_SIGMA_FLOOR_S = 2e-4  # servo_angle_at weighs a sample by 1/max(its half round trip, this)
LAG_FIT_SCALE_DEG = 0.1  # frame residual beyond which the lag fit counts it linearly


@dataclass
class Thresholds:
    """Pass/fail limits of a rig run (configurable: `--thresholds FILE` or the options)."""

    max_orientation_error_deg: float = 3.0
    max_translation_error_mm: float = 1.5
    max_hysteresis_deg: float = 3.0
    max_dropped_fraction: float = 0.1
    min_tracked_fraction: float = 0.8

    def to_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


@dataclass
class Segment:
    phase: str
    time: np.ndarray
    position: np.ndarray
    current: np.ndarray
    load: np.ndarray
    sign: int  # +1 when the servo angle grows
    velocity: np.ndarray | None = None  # reported present velocity (rad/s)
    stamp_sigma: np.ndarray | None = None  # uncertainty of each sample's stamp (s)

    @property
    def t0(self) -> float:
        return float(self.time[0])

    @property
    def t1(self) -> float:
        return float(self.time[-1])


@dataclass
class LogData:
    dir: Path
    events: list[dict[str, Any]]
    segments: list[Segment]
    frames: list[dict[str, str]]
    poses: dict[int, dict[str, str]]
    start: dict[str, Any]
    complete: bool
    aborted: str | None
    servo_rows: int


def segments_of(rows: Sequence[dict[str, str]]) -> list[Segment]:
    """Contiguous runs of one phase in the servo log."""
    out: list[Segment] = []
    i = 0
    while i < len(rows):
        j = i
        while j < len(rows) and rows[j]["phase"] == rows[i]["phase"]:
            j += 1
        chunk = rows[i:j]
        tt, pos = column(chunk, "time"), column(chunk, "position_rad")
        ok = np.isfinite(tt) & np.isfinite(pos)
        # `time` is the middle of the transaction; when the reply (or this process) was
        # held up, the sample's true instant is uncertain by half the round trip. The log
        # has when the sample was written (`logged_time`, right after the reply): drop
        # samples whose half round trip is well above the usual.
        lag = column(chunk, "logged_time") - tt
        sigma = np.full(len(chunk), np.nan)
        if np.isfinite(lag).sum() > 10:
            med = float(np.nanmedian(lag))
            ok &= ~(lag > max(3 * med, med + MAX_STAMP_UNCERTAINTY_S))
            # the kept ones are weighted by how uncertain their stamp is (servo_angle_at)
            sigma = np.maximum(np.nan_to_num(lag, nan=med), STAMP_SIGMA_FLOOR_S)
        if ok.sum() >= 2:
            tt, pos = tt[ok], pos[ok]
            order = np.argsort(tt, kind="stable")
            span = pos[order][-1] - pos[order][0]
            out.append(
                Segment(
                    rows[i]["phase"],
                    tt[order],
                    pos[order],
                    column(chunk, "current_a")[ok][order],
                    column(chunk, "load_fraction")[ok][order],
                    1 if span >= 0 else -1,
                    column(chunk, "velocity_rad_s")[ok][order],
                    sigma[ok][order],
                )
            )
        i = j
    return out


def load_log(logdir: str | Path) -> LogData:
    d = Path(logdir)
    events = read_events(d / "events.jsonl")
    servo = read_csv(d / "servo.csv")
    frames = read_csv(d / "frames.csv")
    poses = {int(num(r["frame"])): r for r in read_csv(d / "poses.csv") if r.get("frame")}
    start = next((e for e in events if e.get("event") == "start"), {})
    complete = any(e.get("event") == "complete" for e in events)
    ab = [e for e in events if e.get("event") == "aborted"]
    aborted = str(ab[-1].get("reason", "aborted")) if ab else None
    return LogData(
        d, events, segments_of(servo), frames, poses, start, complete, aborted, len(servo)
    )


# ---------------------------------------------------------------- tracking the frames


def track_log(
    logdir: str | Path,
    tracker: Any,
    *,
    phases: Sequence[str] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Track every saved frame without a row in `poses.csv` (appending to it); returns the
    number tracked. Frames of other phases than `phases` (if given) are left for later."""
    import cv2

    d = Path(logdir)
    done = {int(num(r["frame"])) for r in read_csv(d / "poses.csv") if r.get("frame")}
    todo = [
        r
        for r in read_csv(d / "frames.csv")
        if r.get("file")
        and int(num(r["frame"])) not in done
        and (phases is None or r.get("phase") in phases)
    ]
    out = CsvStream(d / "poses.csv", POSE_COLUMNS)
    try:
        tracker.reset()
        for k, r in enumerate(todo):
            img = cv2.imread(str(d / r["file"]), cv2.IMREAD_GRAYSCALE)
            res = tracker.track(img)
            row: list[Any] = [int(num(r["frame"])), res.found]
            if res.found:
                q = matrix_to_quat_wxyz(res.pose_W[:3, :3])
                row += [*q, *res.pose_W[:3, 3], res.n_tags, res.reproj_px]
            else:
                row += [None] * 9
            if res.joint_pose_W is not None:
                q = matrix_to_quat_wxyz(res.joint_pose_W[:3, :3])
                row += [True, *q, *res.joint_pose_W[:3, 3], res.joint_reproj_px]
            else:
                row += [False] + [None] * 8
            row.append(res.reason.replace(",", ";") if res.reason else "")
            out.append(row)
            if progress is not None:
                progress(k + 1, len(todo))
    finally:
        out.close()
    return len(todo)


def _pose_from(r: dict[str, str], prefix: str) -> np.ndarray | None:
    from scipy.spatial.transform import Rotation

    keys = [f"{prefix}q{c}" for c in "wxyz"] + [f"{prefix}{c}" for c in "xyz"]
    if prefix == "true_":
        keys = [f"true_q{c}" for c in "wxyz"] + [f"true_{c}" for c in "xyz"]
    v = np.array([num(r.get(k)) for k in keys])
    if not np.all(np.isfinite(v)):
        return None
    m = np.eye(4)
    m[:3, :3] = Rotation.from_quat(v[[1, 2, 3, 0]]).as_matrix()
    m[:3, 3] = v[4:]
    return m


# ---------------------------------------------------------------- frame matching


@dataclass
class Matched:
    """Frames of some phases matched to the driver angle (arrays of equal length)."""

    frame: np.ndarray
    stamp: np.ndarray
    sign: np.ndarray  # direction of the servo in the frame's phase
    phase: list[str]
    measured: np.ndarray  # N×4×4
    truth: np.ndarray | None  # N×4×4 on a simulated rig
    free: np.ndarray  # N×4×4 free (not joint-constrained) estimates
    segs: list[Segment] = field(default_factory=list)
    seg_index: np.ndarray = field(default_factory=lambda: np.zeros(0, int))

    def theta(self, latency_s: float) -> np.ndarray:
        """Servo angle at each frame's exposure (NaN outside its phase's servo samples, and
        where it had to be interpolated linearly across a gap of the servo log over which the
        speed changed so much that the angle there is not known to MAX_GAP_ERROR_DEG; see
        `gap_error_rad`)."""
        out = np.full(len(self.stamp), np.nan)
        for k, s in enumerate(self.segs):
            sel = self.seg_index == k
            te = self.stamp[sel] - latency_s
            v, linear = servo_angle_fit(s, te)
            v[(te < s.t0) | (te > s.t1)] = np.nan
            # the quadratic fit follows a ramp across a short gap; the linear fallback not
            v[linear & (gap_error_rad(s, te) > math.radians(MAX_GAP_ERROR_DEG))] = np.nan
            out[sel] = v
        return out

    def clear_of_reversal(
        self, theta: np.ndarray, latency_s: float, clearance_deg: float = REVERSAL_CLEARANCE_DEG
    ) -> np.ndarray:
        """Frames whose shaft has turned at least `clearance_deg` in its phase's direction
        since it last reversed. A phase begins while the shaft may still be coasting the
        old way, and right after a reversal the driver is crossing any dead band: neither
        shows the steady lag of that direction, so lag fits leave those frames out."""
        out = np.zeros(len(self.stamp), bool)
        for k, s in enumerate(self.segs):
            sel = np.flatnonzero(self.seg_index == k)
            if not len(sel):
                continue
            te = self.stamp[sel] - latency_s
            i = np.clip(np.searchsorted(s.time, te), 0, len(s.time) - 1)
            run = (
                np.minimum.accumulate(s.position)
                if s.sign > 0
                else np.maximum.accumulate(s.position)
            )
            turned = s.sign * (theta[sel] - run[i])
            out[sel] = np.nan_to_num(turned, nan=-1.0) >= math.radians(clearance_deg)
        return out


def gap_error_rad(seg: Segment, te: np.ndarray) -> np.ndarray:
    """Bound on the error of the servo angle interpolated at `te` across the gap between
    the two valid samples around it: Δv·T/8 (constant acceleration over a gap of T seconds
    with the reported speeds differing by Δv). In cruise Δv ≈ 0 and a gap costs nothing; in
    a start-up ramp a 0.17 s hole (a starved control loop) was measured at 3° of error."""
    te = np.asarray(te, float)
    if seg.velocity is None or len(seg.time) < 2:
        return np.zeros(len(te))
    i = np.clip(np.searchsorted(seg.time, te), 1, len(seg.time) - 1)
    gap = seg.time[i] - seg.time[i - 1]
    dv = np.abs(seg.velocity[i] - seg.velocity[i - 1])
    return np.nan_to_num(dv * gap / 8.0, nan=0.0)


SMOOTH_WINDOW_S = 0.06  # half-width of the local fit of the servo log around an exposure


def servo_angle_at(seg: Segment, te: np.ndarray) -> np.ndarray:
    """Servo angle at times `te`: a local quadratic least-squares fit over the samples within
    ±SMOOTH_WINDOW_S (≈ 12 samples at 100 Hz), linear interpolation where there are too few.
    Each sample's stamp is uncertain by a millisecond or so (the middle of its transaction);
    interpolating between the two nearest samples passes that jitter on, the fit averages
    it while following the acceleration ramps."""
    return servo_angle_fit(seg, te)[0]


def servo_angle_fit(seg: Segment, te: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`servo_angle_at` and, per time, whether it fell back to linear interpolation."""
    te = np.asarray(te, float)
    out = np.interp(te, seg.time, seg.position)
    linear = np.ones(len(te), bool)
    lo = np.searchsorted(seg.time, te - SMOOTH_WINDOW_S)
    hi = np.searchsorted(seg.time, te + SMOOTH_WINDOW_S)
    for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
        if b - a < 6:
            continue
        dt = seg.time[a:b] - te[i]
        if dt[0] > -0.3 * SMOOTH_WINDOW_S or dt[-1] < 0.3 * SMOOTH_WINDOW_S:
            continue  # one-sided window (phase start/end): keep the interpolation
        w = None
        if seg.stamp_sigma is not None and np.isfinite(seg.stamp_sigma[a:b]).all():
            w = 1.0 / seg.stamp_sigma[a:b]
        coef = np.polyfit(dt, seg.position[a:b], 2, w=w)
        out[i] = coef[-1]
        linear[i] = False
    return out, linear


def match_frames(
    log: LogData, phases: Sequence[str], latency_s: float, use_joint: bool = True
) -> Matched:
    segs = [s for s in log.segments if s.phase in phases]
    fr, st, sg, ph, meas, tru, free, si = [], [], [], [], [], [], [], []
    have_truth = True
    for r in log.frames:
        if not r.get("file"):
            continue
        idx = int(num(r["frame"]))
        p = log.poses.get(idx)
        if p is None or p.get("found") != "1":
            continue
        stamp = num(r["time"])
        te = stamp - latency_s
        # the phase whose servo samples span the exposure (phases follow each other
        # closely, so a tolerance here would hand a frame to the wrong neighbour)
        k = next((i for i, s in enumerate(segs) if s.t0 <= te <= s.t1), None)
        if k is None:
            continue
        pose_free = _pose_from(p, "")
        pose_joint = _pose_from(p, "j") if p.get("joint_found") == "1" else None
        m = pose_joint if (use_joint and pose_joint is not None) else pose_free
        if m is None:
            continue
        truth = _pose_from(r, "true_")
        have_truth &= truth is not None
        fr.append(idx)
        st.append(stamp)
        sg.append(segs[k].sign)
        ph.append(segs[k].phase)
        meas.append(m)
        free.append(pose_free)
        tru.append(truth)
        si.append(k)
    n = len(fr)
    return Matched(
        np.array(fr, int),
        np.array(st, float),
        np.array(sg, int),
        ph,
        np.array(meas).reshape(n, 4, 4),
        np.array(tru).reshape(n, 4, 4) if (have_truth and n) else None,
        np.array(free).reshape(n, 4, 4),
        segs,
        np.array(si, int),
    )


def pose_residual(meas: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per-frame 6-vector: rotation vector of meas·targetᵀ (rad), translation / 20 mm."""
    rv = matrix_to_rotvec(meas[:, :3, :3] @ np.swapaxes(target[:, :3, :3], -1, -2))
    dt = (meas[:, :3, 3] - target[:, :3, 3]) / TRANSLATION_SCALE_MM
    return np.concatenate([rv, dt], axis=1)


def errors(meas: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orientation error (deg) and translation error (mm) per frame."""
    rot = rotation_angle(meas[:, :3, :3] @ np.swapaxes(target[:, :3, :3], -1, -2))
    return np.degrees(rot), np.linalg.norm(meas[:, :3, 3] - target[:, :3, 3], axis=1)


# ---------------------------------------------------------------- timing calibration


@dataclass
class Timing:
    phase_offset_rad: float  # φ0: servo angle at motion t = 0
    direction: int  # t = direction·(θ − φ0)/2π
    latency_s: float  # camera timestamp − exposure
    backlash_deg: float = 0.0  # dead band seen during the calibration sweeps
    rms_rotation_deg: float = float("nan")
    rms_translation_mm: float = float("nan")
    n_frames: int = 0

    def motion_time(self, theta: np.ndarray) -> np.ndarray:
        return self.direction * (np.asarray(theta) - self.phase_offset_rad) / (2 * math.pi)


def fit_timing(motion: Any, m: Matched, *, latency_guess_s: float = 0.03) -> Timing:
    """φ0, direction, camera latency and dead band from calibration sweeps (forward and
    backward at one speed, forward at another): φ0 from the direction flip, the latency from
    the speed change (its lag grows with speed, a dead band's does not)."""
    from scipy.optimize import least_squares

    from calibration.rig import servo_phase

    if len(m.frame) < 10:
        raise ValueError(f"only {len(m.frame)} tracked calibration frames")
    th0 = m.theta(latency_guess_s)
    ok = np.isfinite(th0)
    if ok.sum() < 10:
        raise ValueError(f"only {int(ok.sum())} calibration frames inside the servo log")
    th0, sign, meas = th0[ok], m.sign[ok], m.measured[ok]
    samples = motion.poses(np.arange(720) / 720)
    ph = servo_phase(meas, th0, samples)
    d = ph.direction

    def resid(x: np.ndarray) -> np.ndarray:
        phi0, half, lat = x
        th = m.theta(lat)[ok]
        th = np.where(np.isfinite(th), th, th0)
        phi = th - sign * half
        tgt = motion.poses(d * (phi - phi0) / (2 * math.pi))
        return pose_residual(meas, tgt).ravel()

    # Per phase i, the lag δ_i (fit_lag) at the first guess is h + v_i·ΔL + s_i·Δφ0 with
    # v_i the phase's speed and s_i its direction: three phases, three unknowns, solved
    # linearly. (One joint least-squares fit over all frames was tried first: with a dead
    # band present it traded the dead band for latency — 1° read as 0.3° — because the
    # frames of the start-up ramps, where the band is being crossed, pulled it.)
    # Iterated: v_i is the cruise speed, and a phase's frames include its ramps, so ΔL comes
    # out a little short; from a closer guess the shortfall shrinks with ΔL.
    phases = np.array(m.phase)[ok]
    phi0, lat, half = ph.offset_rad, latency_guess_s, 0.0
    solved = False
    for _ in range(3):
        guess = Timing(phi0, d, lat)
        th_all = m.theta(lat)
        clear = m.clear_of_reversal(th_all, lat)[ok]
        th = np.where(np.isfinite(th_all[ok]), th_all[ok], th0)
        rows, lags = [], []
        for k, seg in enumerate(m.segs):
            sel = (m.seg_index[ok] == k) & (phases == seg.phase) & clear
            if sel.sum() < 5:
                continue
            v = np.abs(np.diff(seg.position) / np.maximum(np.diff(seg.time), 1e-6))
            lags.append(math.radians(fit_lag(motion, meas[sel], th[sel], sign[sel], guess)))
            rows.append([1.0, float(np.median(v)), float(seg.sign)])
        a = np.array(rows)
        if len(rows) < 3 or np.linalg.matrix_rank(a) < 3:
            break
        half, dlat, dphi = np.linalg.lstsq(a, np.array(lags), rcond=None)[0]
        phi0, lat, solved = phi0 + dphi, lat + dlat, True
    if solved:
        r = np.asarray(resid(np.array([phi0, half, lat]))).reshape(-1, 6)
    else:  # not the three calibration sweeps: one joint fit
        x0 = np.array([ph.offset_rad, 0.0, latency_guess_s])
        sol = least_squares(
            resid,
            x0,
            bounds=([x0[0] - 0.5, -0.2, -0.2], [x0[0] + 0.5, 0.2, 0.5]),
            x_scale=[0.01, 0.01, 0.01],
            loss="soft_l1",
            f_scale=0.01,
        )
        phi0, half, lat = (float(v) for v in sol.x)
        r = sol.fun.reshape(-1, 6)
    phi0, half, lat = float(phi0), float(half), float(lat)
    return Timing(
        float(np.mod(phi0, 2 * math.pi)),
        d,
        lat,
        math.degrees(2 * half),
        math.degrees(float(np.sqrt(np.mean(np.sum(r[:, :3] ** 2, 1))))),
        float(np.sqrt(np.mean(np.sum(r[:, 3:] ** 2, 1)))) * TRANSLATION_SCALE_MM,
        int(ok.sum()),
    )


def fit_lag(
    motion: Any,
    meas: np.ndarray,
    theta: np.ndarray,
    sign: np.ndarray,
    timing: Timing,
    span_deg: float = 10.0,
) -> float:
    """δ (deg): the follower trails the target by δ of driver angle in the direction of
    motion, measured(θ) ≈ target(θ − sign·δ)."""
    from scipy.optimize import minimize_scalar

    c2 = math.radians(LAG_FIT_SCALE_DEG) ** 2

    def cost(delta_deg: float) -> float:
        tgt = motion.poses(timing.motion_time(theta - sign * math.radians(delta_deg)))
        r2 = np.sum(pose_residual(meas, tgt) ** 2, axis=1)
        # soft-L1: quadratic for the usual frame, linear for a frame whose servo angle is
        # off (a held-up sample in a gap of the log): one such frame cannot move δ much
        return float(np.mean(2.0 * c2 * (np.sqrt(1.0 + r2 / c2) - 1.0)))

    grid = np.arange(-span_deg, span_deg + 1e-9, 0.25)
    k = int(np.argmin([cost(g) for g in grid]))
    r = minimize_scalar(
        cost, bounds=(grid[k] - 0.3, grid[k] + 0.3), method="bounded", options={"xatol": 1e-4}
    )
    return float(r.x)


# ---------------------------------------------------------------- the analysis


def _stats(x: np.ndarray) -> tuple[float | None, float | None]:
    x = x[np.isfinite(x)]
    if not len(x):
        return None, None
    return float(np.sqrt(np.mean(x**2))), float(np.max(x))


def _r(v: float | None, nd: int = 4) -> float | None:
    return None if v is None or not math.isfinite(v) else round(float(v), nd)


def analyze(
    log: LogData,
    mech: dict[str, Any],
    timing: Timing | None,
    thresholds: Thresholds,
    jam_current_a: float | None = None,
) -> tuple[dict, dict]:
    """Summary dict (DESIGN.md rig/summary.json keys and more) and arrays for the plots."""
    from synth.mechanism_io import mechanism_motion

    motion = mechanism_motion(mech)
    phases_run = [s.phase for s in log.segments if s.phase in TEST_PHASES]
    frames_test = [r for r in log.frames if r.get("phase") in TEST_PHASES]
    dropped = sum(1 for r in frames_test if r.get("dropped") == "1")
    samples = int(sum(len(s.time) for s in log.segments if s.phase in TEST_PHASES))
    summary: dict[str, Any] = {
        "status": "aborted",
        "reason": "",
        "complete": log.complete,
        "mechanism": log.start.get("mechanism"),
        "class": mech.get("class"),
        "sim": bool(log.start.get("sim")),
        "rpm": log.start.get("rpm"),
        "periods": log.start.get("periods"),
        "direction": log.start.get("direction"),
        "phases": sorted(set(phases_run), key=TEST_PHASES.index),
        "frames": len(frames_test),
        "dropped_frames": dropped,
        "samples": samples,
        "thresholds": thresholds.to_dict(),
    }
    plots: dict[str, Any] = {}
    if timing is None:
        summary["reason"] = log.aborted or "no rig calibration (phase/latency): nothing to compare"
        summary["complete"] = log.complete
        return _finish(summary, log, thresholds, None), plots
    summary["calibration"] = {
        "phase_offset_deg": math.degrees(timing.phase_offset_rad),
        "direction": timing.direction,
        "camera_latency_ms": 1000 * timing.latency_s,
        "backlash_deg": timing.backlash_deg,
    }
    m = match_frames(log, TEST_PHASES, timing.latency_s)
    theta = m.theta(timing.latency_s)
    ok = np.isfinite(theta)
    summary["tracked_frames"] = int(ok.sum())
    summary["untracked_frames"] = int(len(frames_test) - dropped - ok.sum())
    if ok.sum():
        meas, th, sign = m.measured[ok], theta[ok], m.sign[ok]
        t = timing.motion_time(th)
        target = motion.poses(t)
        rot, tr = errors(meas, target)
        drv = np.mod(t, 1.0) * 360.0
        summary["rms_orientation_error_deg"], summary["max_orientation_error_deg"] = _stats(rot)
        summary["rms_translation_error_mm"], summary["max_translation_error_mm"] = _stats(tr)
        rot_f, tr_f = errors(m.free[ok], target)
        summary["free_pose"] = {
            "rms_orientation_error_deg": _stats(rot_f)[0],
            "max_orientation_error_deg": _stats(rot_f)[1],
            "max_translation_error_mm": _stats(tr_f)[1],
        }
        plots.update(
            driver_deg=drv,
            rot_err=rot,
            tr_err=tr,
            sign=sign,
            measured=meas,
            target=target,
            cls=mech.get("class"),
        )
        per_dir: dict[str, Any] = {}
        lags: dict[int, float] = {}
        clear = m.clear_of_reversal(theta, timing.latency_s)[ok]
        for s, name in ((1, "forward"), (-1, "backward")):
            in_dir = np.array([p == name for p in np.array(m.phase)[ok]])
            sel = in_dir & clear  # the lag fit: frames past the reversal
            if sel.sum() < 3:
                continue
            lag = fit_lag(motion, meas[sel], th[sel], sign[sel], timing)
            lags[s] = lag
            sel = in_dir
            per_dir[name] = {
                "frames": int(sel.sum()),
                "lag_frames": int((in_dir & clear).sum()),
                "rms_orientation_error_deg": _stats(rot[sel])[0],
                "max_orientation_error_deg": _stats(rot[sel])[1],
                "max_translation_error_mm": _stats(tr[sel])[1],
                "lag_deg": lag,
            }
        summary["per_direction"] = per_dir
        summary["hysteresis_deg"] = (lags[1] + lags[-1]) if len(lags) == 2 else None
        summary["phase_lag_deg"] = (
            0.5 * (lags[1] + lags[-1]) if len(lags) == 2 else next(iter(lags.values()), None)
        )
        if m.truth is not None:
            truth = m.truth[ok]
            rot_t, tr_t = errors(truth, target)
            rot_k, tr_k = errors(meas, truth)
            summary["truth"] = {
                "rms_orientation_error_deg": _stats(rot_t)[0],
                "max_orientation_error_deg": _stats(rot_t)[1],
                "rms_translation_error_mm": _stats(tr_t)[0],
                "max_translation_error_mm": _stats(tr_t)[1],
                "tracking_rms_orientation_deg": _stats(rot_k)[0],
                "tracking_max_orientation_deg": _stats(rot_k)[1],
                "tracking_rms_translation_mm": _stats(tr_k)[0],
                "tracking_max_translation_mm": _stats(tr_k)[1],
            }
            plots.update(truth=truth, rot_err_true=rot_t, tr_err_true=tr_t)
    else:
        summary.update(
            rms_orientation_error_deg=None,
            max_orientation_error_deg=None,
            max_translation_error_mm=None,
            hysteresis_deg=None,
            phase_lag_deg=None,
        )
    # servo current (or load) against driver angle: the jam margin
    cur_x, cur_y, cur_s = [], [], []
    for s in log.segments:
        if s.phase not in TEST_PHASES:
            continue
        y = s.current if np.isfinite(s.current).any() else s.load
        cur_x.append(np.mod(timing.motion_time(s.position), 1.0) * 360.0)
        cur_y.append(y)
        cur_s.append(np.full(len(y), s.sign))
    if cur_x:
        x, y, sg = np.concatenate(cur_x), np.concatenate(cur_y), np.concatenate(cur_s)
        finite = np.isfinite(y)
        peak = float(np.max(np.abs(y[finite]))) if finite.any() else None
        summary["max_current_a"] = peak
        summary["jam_threshold_a"] = jam_current_a
        summary["jam_margin_a"] = (
            jam_current_a - peak if (peak is not None and jam_current_a) else None
        )
        if peak is not None and len(x) > 10:
            order = np.argsort(x)
            summary["driver_angle_of_max_current_deg"] = float(
                x[np.argmax(np.abs(np.where(finite, y, 0)))]
            )
            del order
        plots.update(cur_x=x, cur_y=y, cur_s=sg)
    return _finish(summary, log, thresholds, jam_current_a), plots


def _finish(summary: dict, log: LogData, th: Thresholds, jam: float | None) -> dict:
    for k in (
        "rms_orientation_error_deg",
        "max_orientation_error_deg",
        "max_translation_error_mm",
        "hysteresis_deg",
    ):
        summary.setdefault(k, None)
    if log.aborted or not log.complete:
        summary["status"] = "aborted"
        summary["reason"] = log.aborted or "the log is incomplete (the run did not finish)"
        return summary
    fails = []
    frames = summary.get("frames") or 0
    if summary.get("max_orientation_error_deg") is None:
        fails.append("no tracked frames to compare")
    else:
        if summary["max_orientation_error_deg"] > th.max_orientation_error_deg:
            fails.append(
                f"max orientation error {summary['max_orientation_error_deg']:.2f}° > "
                f"{th.max_orientation_error_deg:g}°"
            )
        if summary["max_translation_error_mm"] > th.max_translation_error_mm:
            fails.append(
                f"max translation error {summary['max_translation_error_mm']:.2f} mm"
                f" > {th.max_translation_error_mm:g} mm"
            )
        h = summary.get("hysteresis_deg")
        if h is not None and abs(h) > th.max_hysteresis_deg:
            fails.append(f"hysteresis {h:.2f}° > {th.max_hysteresis_deg:g}°")
    if frames and summary["dropped_frames"] / frames > th.max_dropped_fraction:
        fails.append(f"{summary['dropped_frames']} of {frames} frames dropped")
    tracked = summary.get("tracked_frames") or 0
    live = frames - summary["dropped_frames"]
    if live and tracked / live < th.min_tracked_fraction:
        fails.append(f"only {tracked} of {live} frames tracked")
    margin = summary.get("jam_margin_a")
    if margin is not None and margin <= 0:
        fails.append(f"servo current reached the jam threshold ({jam:.2f} A)")
    summary["status"] = "fail" if fails else "pass"
    summary["reason"] = "; ".join(fails) if fails else "all within thresholds"
    return summary


# ---------------------------------------------------------------- physics check beside it


SIM_SERIES_FILE = "trajectory.csv"  # written by sim/report.py (`write_series`)
UPRIGHT_GRAVITY = (0.0, 0.0, -9.81)  # the rig stands upright: compare with this sim run


def _sim_run_status(rec: dict[str, Any] | None) -> tuple[str, str]:
    """("pass" | "jam" | "fail" | "unknown", detail) of one sim run record (summary.json)."""
    if not rec:
        return "unknown", "no run record in OUT/sim/summary.json"
    fails = rec.get("failures") or []
    if rec.get("jam"):
        jd = rec.get("jam_detail") or {}
        where = jd.get("driver_angle_deg")
        return "jam", (
            f"jammed at driver angle {where:.1f}°"
            if isinstance(where, float | int)
            else (fails[0] if fails else "jammed")
        )
    if rec.get("pass"):
        return "pass", "within the sim's limits"
    return "fail", fails[0] if fails else "failed"


def read_sim(out_dir: Path) -> dict[str, Any] | None:
    """`OUT/sim/summary.json` and the error series of its runs: `OUT/sim/trajectory.csv`
    (sim/report.py, one row per recorded sample of each gravity run), else any CSV in
    OUT/sim/ with a driver-angle and an orientation-error column. None without OUT/sim/.

    `runs`: per gravity run {run, gravity, status, status_detail, driver_deg (unwrapped),
    rot_err, tr_err}; `series`: the run compared with the rig (gravity closest to upright)."""
    import csv

    sim = out_dir / "sim"
    path = sim / "summary.json"
    if not path.exists():
        return None
    try:
        summ = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return {"summary": None, "series": None, "runs": [], "note": f"{path} is not readable JSON"}
    res: dict[str, Any] = {"summary": summ, "series": None, "runs": [], "note": None}
    files = sorted(sim.glob("*.csv"), key=lambda f: (f.name != SIM_SERIES_FILE, f.name))
    recs = summ.get("runs") or []
    for f in files:
        try:
            with open(f, newline="") as fh:
                rows = list(csv.DictReader(fh))
        except (OSError, UnicodeDecodeError, csv.Error):
            continue
        if not rows:
            continue
        cols = list(rows[0].keys())
        xa = next((c for c in cols if c and "driver" in c and "deg" in c), None)
        ya = next((c for c in cols if c and "orientation" in c and "err" in c), None)
        if not (xa and ya):
            continue
        ta = next((c for c in cols if c and "translation" in c and "err" in c), None)
        idx = column(rows, "run") if "run" in cols else np.zeros(len(rows))
        x, y = column(rows, xa), column(rows, ya)
        z = column(rows, ta) if ta else np.full(len(rows), np.nan)
        for i in sorted({int(v) for v in idx[np.isfinite(idx)]}):
            sel = idx == i
            rec = recs[i] if i < len(recs) else None
            grav = (
                [num(rows[int(np.argmax(sel))].get(f"gravity_{c}")) for c in "xyz"]
                if "gravity_x" in cols
                else (rec or {}).get("gravity")
            )
            status, detail = _sim_run_status(rec)
            res["runs"].append(
                {
                    "run": i,
                    "gravity": grav,
                    "status": status,
                    "status_detail": detail,
                    "driver_deg": x[sel],
                    "rot_err": y[sel],
                    "tr_err": z[sel],
                    "file": f.name,
                }
            )
        break
    if res["runs"]:

        def off_upright(r: dict[str, Any]) -> float:
            g = r.get("gravity")
            if not g or not np.all(np.isfinite(g)):
                return math.inf
            return float(np.linalg.norm(np.asarray(g, float) - UPRIGHT_GRAVITY))

        res["series"] = min(res["runs"], key=off_upright)
    else:
        res["note"] = "OUT/sim/ has no error-vs-driver-angle series (run mpcmech sim again)"
    return res


def _err_stats(rot: np.ndarray, tr: np.ndarray) -> dict[str, Any]:
    ro, tr_ = _stats(np.asarray(rot, float)), _stats(np.asarray(tr, float))
    return {
        "samples": int(np.isfinite(rot).sum()),
        "rms_orientation_error_deg": ro[0],
        "max_orientation_error_deg": ro[1],
        "rms_translation_error_mm": tr_[0],
        "max_translation_error_mm": tr_[1],
    }


def _in_range_mod_360(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Driver angles x (deg, in [0, 360)) inside the unwrapped range [lo, hi]."""
    if hi - lo >= 360.0:
        return np.ones(len(x), bool)
    a, b = lo % 360.0, hi % 360.0
    return (x >= a) & (x <= b) if a <= b else (x >= a) | (x <= b)


def sim_comparison(
    sim: dict[str, Any] | None, plots: dict[str, Any]
) -> tuple[dict[str, Any] | None, str | None]:
    """The MuJoCo prediction beside the measurement: (block, None) or (None, why not).

    Errors of the sim run closest to upright over its samples, of the measured frames over
    the whole run and over the driver angles the sim run covered (a jammed sim run stops
    early), and `difference` = measured − sim (positive: the rig is worse than predicted)."""
    if sim is None:
        return None, "no OUT/sim/ (run mpcmech sim OUT)"
    ser = sim.get("series")
    if ser is None:
        return None, sim.get("note") or "OUT/sim/ has no error series"
    if "driver_deg" not in plots:
        return None, "no tracked frames to compare with the sim"
    x_sim = np.asarray(ser["driver_deg"], float)
    fin = np.isfinite(x_sim)
    lo, hi = (float(x_sim[fin].min()), float(x_sim[fin].max())) if fin.any() else (0.0, 0.0)
    s_stats = _err_stats(ser["rot_err"], ser["tr_err"])
    m_stats = _err_stats(plots["rot_err"], plots["tr_err"])
    m_stats["frames"] = m_stats.pop("samples")
    inside = _in_range_mod_360(np.asarray(plots["driver_deg"], float), lo, hi)
    m_in = _err_stats(plots["rot_err"][inside], plots["tr_err"][inside])
    m_in["frames"] = m_in.pop("samples")

    def diff(a: dict[str, Any]) -> dict[str, float | None]:
        return {
            k: (None if a.get(k) is None or s_stats.get(k) is None else a[k] - s_stats[k])
            for k in (
                "rms_orientation_error_deg",
                "max_orientation_error_deg",
                "rms_translation_error_mm",
                "max_translation_error_mm",
            )
        }

    block = {
        "file": f"sim/{ser['file']}",
        "run": ser["run"],
        "gravity": ser["gravity"],
        "sim_status": ser["status"],
        "sim_status_detail": ser["status_detail"],
        "sim_driver_angle_range_deg": [lo, hi],
        "sim": s_stats,
        "measured": m_stats,
        "difference": diff(m_stats),
        "measured_in_sim_range": m_in,
        "difference_in_sim_range": diff(m_in),
    }
    return block, None


# ---------------------------------------------------------------- plots and HTML


def _angle_about_z(m: np.ndarray) -> np.ndarray:
    return np.unwrap(np.arctan2(m[:, 1, 0], m[:, 0, 0]))


def make_plots(
    rig_dir: Path, plots: dict[str, Any], summary: dict, sim: dict | None
) -> list[tuple[str, str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    made: list[tuple[str, str]] = []
    dirs = ((1, "forward", "C0"), (-1, "backward", "C3"))

    def save(fig: Any, name: str, title: str) -> None:
        fig.tight_layout()
        fig.savefig(rig_dir / name, dpi=90)
        plt.close(fig)
        made.append((name, title))

    if "driver_deg" in plots:
        x, sg = plots["driver_deg"], plots["sign"]
        meas, tgt = plots["measured"], plots["target"]
        order = np.argsort(x)
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        if plots.get("cls") in ("1R", "1R1T"):
            a_t = np.degrees(_angle_about_z(tgt[order]))
            a_m = np.degrees(np.arctan2(meas[:, 1, 0], meas[:, 0, 0]))
            a_t_all = np.degrees(_angle_about_z(tgt))
            a_m = a_m + 360.0 * np.round((a_t_all - a_m) / 360.0)
            axes[0].plot(x[order], a_t, "k-", lw=1, label="target")
            for s, name, c in dirs:
                sel = sg == s
                axes[0].plot(x[sel], a_m[sel], ".", color=c, ms=4, label=f"measured {name}")
            axes[0].set_ylabel("follower angle (deg)")
            axes[1].plot(x[order], tgt[order, 2, 3], "k-", lw=1, label="target")
            for s, name, c in dirs:
                sel = sg == s
                axes[1].plot(x[sel], meas[sel, 2, 3], ".", color=c, ms=4, label=name)
            axes[1].set_ylabel("translation z (mm)")
        else:
            rv_t = np.degrees(matrix_to_rotvec(tgt[order, :3, :3]))
            rv_m = np.degrees(matrix_to_rotvec(meas[:, :3, :3]))
            for i, c in enumerate("xyz"):
                axes[0].plot(x[order], rv_t[:, i], "-", color=f"C{i}", lw=1, label=f"target r{c}")
                axes[0].plot(x, rv_m[:, i], ".", color=f"C{i}", ms=3)
            axes[0].set_ylabel("rotation vector (deg)")
            for i, c in enumerate("xyz"):
                axes[1].plot(
                    x[order], tgt[order, i, 3], "-", color=f"C{i}", lw=1, label=f"target {c}"
                )
                axes[1].plot(x, meas[:, i, 3], ".", color=f"C{i}", ms=3)
            axes[1].set_ylabel("translation (mm)")
        axes[0].legend(fontsize=7)
        axes[1].set_xlabel("driver angle (deg)")
        axes[0].set_title("target (line) vs measured (dots)")
        save(fig, "trajectory.png", "Target vs measured follower trajectory")

        fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
        for s, name, c in dirs:
            sel = sg == s
            if sel.any():
                axes[0].plot(x[sel], plots["rot_err"][sel], ".", color=c, ms=4, label=name)
                axes[1].plot(x[sel], plots["tr_err"][sel], ".", color=c, ms=4, label=name)
        if "rot_err_true" in plots:
            axes[0].plot(x, plots["rot_err_true"], "x", color="0.4", ms=3, label="plant truth")
            axes[1].plot(x, plots["tr_err_true"], "x", color="0.4", ms=3, label="plant truth")
        axes[0].set_ylabel("orientation error (deg)")
        axes[1].set_ylabel("translation error (mm)")
        axes[1].set_xlabel("driver angle (deg)")
        axes[0].legend(fontsize=7)
        save(fig, "error.png", "Error against driver angle")

        fig, axes = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
        for s, name, c in dirs:
            sel = sg == s
            if sel.any():
                axes[0].plot(
                    x[sel], plots["rot_err"][sel], ".", color=c, ms=4, label=f"measured {name}"
                )
                axes[1].plot(
                    x[sel], plots["tr_err"][sel], ".", color=c, ms=4, label=f"measured {name}"
                )
        runs = (sim or {}).get("runs") or []
        chosen = (sim or {}).get("series")
        for r in runs:
            # the sim's driver angle is unwrapped over its periods: break the line at each
            # turn so that it is drawn over [0, 360) like the measurement
            xs = np.mod(r["driver_deg"], 360.0)
            brk = np.r_[False, np.diff(xs) < -180.0]
            xs, ys_r, ys_t = (
                np.where(brk, np.nan, v).astype(float) for v in (xs, r["rot_err"], r["tr_err"])
            )
            g = r.get("gravity") or []
            lab = f"MuJoCo g=({', '.join(f'{v:+.1f}' for v in g)}): {r['status']}" + (
                f" ({r['status_detail']})" if r["status"] != "pass" else ""
            )
            bold = r is chosen
            for ax, ys in ((axes[0], ys_r), (axes[1], ys_t)):
                ax.plot(
                    xs, ys, "-", color="C2" if bold else "0.6", lw=1.4 if bold else 0.8, label=lab
                )
                if r["status"] == "jam" and np.isfinite(xs).any():
                    k = int(np.flatnonzero(np.isfinite(xs))[-1])
                    ax.plot(xs[k], ys[k], "X", color="C3", ms=8)
        if chosen is not None:
            cmp_ = summary.get("sim_comparison") or {}
            d = (cmp_.get("difference") or {}).get("rms_orientation_error_deg")
            axes[0].set_title(
                f"MuJoCo ({chosen['status']}) vs measured"
                + (f": RMS orientation error measured − sim {d:+.3f}°" if d is not None else ""),
                fontsize=9,
            )
        else:
            note = (
                "no simulation found, run mpcmech sim"
                if sim is None
                else "OUT/sim has no error-vs-driver-angle series"
            )
            axes[0].set_title(f"sim vs measured ({note})", fontsize=9)
        axes[0].set_ylabel("orientation error (deg)")
        axes[1].set_ylabel("translation error (mm)")
        axes[1].set_xlabel("driver angle (deg)")
        axes[0].legend(fontsize=7)
        save(fig, "sim_vs_measured.png", "MuJoCo prediction vs measured")

    if "cur_x" in plots:
        fig, ax = plt.subplots(figsize=(8, 3.5))
        for s, name, c in dirs:
            sel = plots["cur_s"] == s
            if sel.any():
                ax.plot(
                    plots["cur_x"][sel], np.abs(plots["cur_y"][sel]), ".", color=c, ms=2, label=name
                )
        if summary.get("jam_threshold_a"):
            ax.axhline(summary["jam_threshold_a"], color="r", ls="--", label="jam threshold")
        ax.set_xlabel("driver angle (deg)")
        ax.set_ylabel("|servo current| (A)")
        ax.legend(fontsize=7)
        save(fig, "current.png", "Servo current against driver angle (jam margin)")
    return made


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict):
        return ", ".join(f"{k}: {_fmt(x)}" for k, x in v.items())
    return html.escape(str(v))


def _comparison_html(c: dict[str, Any] | None, why: str | None) -> str:
    """The sim_comparison block as a table, with the sim run's status beside it."""
    if c is None:
        return f"<p>No sim-vs-measured comparison: {html.escape(str(why))}.</p>"
    colour = {"pass": "#2a7", "jam": "#c22"}.get(c["sim_status"], "#c60")
    head = (
        f"<p id='sim-comparison'>MuJoCo run {c['run']} (g = {_fmt(c['gravity'])} m/s², "
        f"{html.escape(c['file'])}): <b style='color:{colour}'>"
        f"{html.escape(c['sim_status'])}</b> — {html.escape(c['sim_status_detail'])}; "
        f"it covers driver angles {c['sim_driver_angle_range_deg'][0]:.1f}° to "
        f"{c['sim_driver_angle_range_deg'][1]:.1f}°.</p>"
    )
    keys = (
        "rms_orientation_error_deg",
        "max_orientation_error_deg",
        "rms_translation_error_mm",
        "max_translation_error_mm",
    )
    rows = "".join(
        f"<tr><th>{k}</th><td>{_fmt(c['sim'].get(k))}</td><td>{_fmt(c['measured'].get(k))}"
        f"</td><td>{_fmt(c['difference'].get(k))}</td>"
        f"<td>{_fmt(c['measured_in_sim_range'].get(k))}</td>"
        f"<td>{_fmt(c['difference_in_sim_range'].get(k))}</td></tr>"
        for k in keys
    )
    return (
        head + "<table><tr><th></th><th>MuJoCo</th><th>measured</th>"
        "<th>measured − MuJoCo</th><th>measured, in the sim's range</th>"
        "<th>difference there</th></tr>" + rows + "</table>"
    )


def write_html(
    rig_dir: Path,
    summary: dict,
    images: list[tuple[str, str]],
    sim: dict | None,
    events: list[dict[str, Any]],
) -> Path:
    status = summary["status"]
    colour = {"pass": "#2a7", "fail": "#c60", "aborted": "#c22"}.get(status, "#555")
    rows = "".join(
        f"<tr><th>{html.escape(k)}</th><td>{_fmt(v)}</td></tr>" for k, v in summary.items()
    )
    if sim is None:
        sim_html = "<p>No simulation found, run <code>mpcmech sim OUT</code>.</p>"
    else:
        s = sim.get("summary") or {}
        keys = (
            "pass",
            "max_orientation_error_deg",
            "max_translation_error_mm",
            "jam",
            "periods",
            "real_time_factor",
        )
        sim_html = (
            "<table><tr><th></th><th>MuJoCo (OUT/sim)</th><th>rig</th></tr>"
            + "".join(
                f"<tr><th>{k}</th><td>{_fmt(s.get(k))}</td><td>{_fmt(summary.get(k, ''))}</td></tr>"
                for k in keys
            )
            + "</table>"
        )
        sim_html += _comparison_html(
            summary.get("sim_comparison"), summary.get("sim_comparison_reason")
        )
        for name in ("error.png", "trajectory.png"):
            if (rig_dir.parent / "sim" / name).exists():
                sim_html += (
                    f"<h3>MuJoCo: {name[:-4]} (OUT/sim/{name})</h3>"
                    f"<img src='../sim/{name}' style='max-width:100%'>"
                )
    faults = [e for e in events if e.get("event") in ("fault", "aborted")]
    fault_html = "".join(
        f"<li>{html.escape(e['event'])}: "
        f"{html.escape(str(e.get('reason') or e.get('what') or ''))}</li>"
        for e in faults
    )
    imgs = "".join(
        f"<h3>{html.escape(t)}</h3><img src='{n}' style='max-width:100%'>" for n, t in images
    )
    logs = "".join(
        f"<li><a href='log/{n}'>{n}</a></li>"
        for n in ("events.jsonl", "servo.csv", "frames.csv", "poses.csv")
    )
    page = f"""<!doctype html><html><head><meta charset="utf-8"><title>mpcmech rig report</title>
<style>body{{font-family:sans-serif;max-width:980px;margin:auto}}
td,th{{text-align:left;padding:2px 8px;border-bottom:1px solid #ddd;font-size:13px}}</style>
</head><body><h1>Rig run: <span style="color:{colour}">{html.escape(status)}</span></h1>
<p>{html.escape(str(summary.get("reason", "")))}</p>
{"<h2>Faults</h2><ul>" + fault_html + "</ul>" if fault_html else ""}
<h2>Summary</h2><table>{rows}</table>
<h2>Physics check beside it</h2>{sim_html}
<h2>Plots</h2>{imgs or "<p>No tracked frames to plot.</p>"}
<h2>Raw logs</h2><ul>{logs}<li><a href='log/frames/'>frames/</a></li></ul>
</body></html>"""
    path = rig_dir / "report.html"
    path.write_text(page)
    return path


def build_report(
    out_dir: str | Path,
    mech: dict[str, Any],
    timing: Timing | None,
    thresholds: Thresholds | None = None,
    jam_current_a: float | None = None,
) -> dict[str, Any]:
    """Analyze `OUT/rig/log`, write summary.json, the plots and report.html; the summary."""
    out = Path(out_dir)
    rig_dir = out / "rig"
    log = load_log(rig_dir / "log")
    thresholds = thresholds or Thresholds()
    if jam_current_a is None:
        jam_current_a = log.start.get("jam_current_a")
    summary, plots = analyze(log, mech, timing, thresholds, jam_current_a)
    sim = read_sim(out)
    summary["sim"] = bool(log.start.get("sim"))
    summary["simulation"] = (
        None
        if sim is None
        else {
            k: (sim.get("summary") or {}).get(k)
            for k in ("pass", "max_orientation_error_deg", "max_translation_error_mm", "jam")
        }
    )
    if sim is None:
        summary["simulation_note"] = "no simulation found, run mpcmech sim"
    summary["sim_comparison"], why = sim_comparison(sim, plots)
    if why is not None:
        summary["sim_comparison_reason"] = why
    images = make_plots(rig_dir, plots, summary, sim)
    clean = json.loads(json.dumps(summary, default=_jsonable))
    clean = _round(clean)
    (rig_dir / "summary.json").write_text(json.dumps(clean, indent=2) + "\n")
    write_html(rig_dir, clean, images, sim, log.events)
    return clean


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    return str(o)


def _round(o: Any) -> Any:
    if isinstance(o, float):
        return _r(o, 5)
    if isinstance(o, dict):
        return {k: _round(v) for k, v in o.items()}
    if isinstance(o, list):
        return [_round(v) for v in o]
    return o
