"""Rig calibration from one tracked sweep: joint pivot/axis, servo phase, follower tag offsets.

- Pivot (3R): the ball centre c is fixed in W and in the follower frame, R_i c_F + t_i = c_W
  for every measured pose M2_i = (R_i, t_i): one linear least-squares problem in (c_F, c_W).
- Axis (1R, 1R1T): every R_i turns about the same axis a (R_i a = a): a is the null vector
  of the stacked (R_i − I); a point c on the axis solves P(I − R_i) c = P t_i with P the
  projector orthogonal to a (1R1T slides along a, which P removes).
- Servo phase: the follower at servo angle θ is at motion time t = (θ − φ0)/2π; φ0 minimizes
  the pose distance between the measured trajectory and the target samples, over a fine
  grid then a bounded scalar search.
- Tag offsets: with the frame poses fixed, each follower tag's pose in the follower frame is
  refined by multi-view PnP over the sweep, then the common part of the corrections (a gauge:
  moving every tag by G is the same as moving the follower frame) is removed, so the
  refinement fixes tags relative to each other and keeps the design's follower frame.

All saved to `rig_calibration.yaml` (docs/vision.md).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml
from scipy.optimize import least_squares, minimize_scalar

from mpcmech.errors import InputError
from rig.camera_model import (
    CameraIntrinsics,
    invert_pose,
    make_pose,
    matrix_to_rotvec,
    rotation_angle,
    rotvec_to_matrix,
)
from rig.tracking import JointConstraint, TagSpec, Tracker, parse_tags

FORMAT = "mpcmech.rig_calibration/1"


# ---------------------------------------------------------------- pivot / axis


@dataclass
class PivotResult:
    joint: JointConstraint  # calibrated, in W
    center_follower: np.ndarray  # the joint centre in the follower frame (3R) / axis point
    rms_mm: float  # residual of the joint model over the sweep
    n_poses: int
    offset_from_design_mm: float | None = None  # centre distance (3R) / axis-line distance (1R)
    axis_error_deg: float | None = None  # 1R/1R1T: angle between fitted and design axes

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "type": self.joint.type,
            "center": [float(v) for v in self.joint.center],
            "axis": [float(v) for v in self.joint.axis],
            "center_follower": [float(v) for v in self.center_follower],
            "rms_mm": float(self.rms_mm),
            "n_poses": int(self.n_poses),
        }
        if self.offset_from_design_mm is not None:
            d["offset_from_design_mm"] = float(self.offset_from_design_mm)
        if self.axis_error_deg is not None:
            d["axis_error_deg"] = float(self.axis_error_deg)
        return d


def pivot_calibration(
    poses_W: np.ndarray, joint_type: str, design: JointConstraint | None = None
) -> PivotResult:
    """Fit the follower joint (centre for `ball`, axis for `revolute`/`cylindrical`) in W to
    tracked follower poses (N×4×4). Needs rotations that span the joint's freedom."""
    p = np.asarray(poses_W, float)
    n = len(p)
    if n < 3:
        raise InputError("pivot calibration", None, f"need at least 3 poses, got {n}")
    r, t = p[:, :3, :3], p[:, :3, 3]
    if joint_type == "ball":
        a_mat = np.concatenate([r, -np.broadcast_to(np.eye(3), r.shape)], axis=2).reshape(-1, 6)
        x, *_ = np.linalg.lstsq(a_mat, -t.reshape(-1), rcond=None)
        c_f, c_w = x[:3], x[3:]
        res = np.einsum("nij,j->ni", r, c_f) + t - c_w
        rms = float(np.sqrt(np.mean(np.sum(res**2, 1))))
        axis = design.axis if design is not None else np.array([0.0, 0.0, 1.0])
        joint = JointConstraint("ball", c_w, axis)
        off = None if design is None else float(np.linalg.norm(c_w - design.center))
        return PivotResult(joint, c_f, rms, n, off)
    if joint_type not in ("revolute", "cylindrical"):
        raise ValueError(f"unknown joint type {joint_type!r}")
    m = (r - np.eye(3)).reshape(-1, 3)
    _, _, vt = np.linalg.svd(m)
    axis = vt[-1]
    ref = design.axis if design is not None else np.array([0.0, 0.0, 1.0])
    if axis @ ref < 0:
        axis = -axis
    proj = np.eye(3) - np.outer(axis, axis)
    a_mat = np.einsum("ij,njk->nik", proj, np.eye(3) - r).reshape(-1, 3)
    b = np.einsum("ij,nj->ni", proj, t).reshape(-1)
    c_perp, *_ = np.linalg.lstsq(a_mat, b, rcond=None)
    c_perp = proj @ c_perp  # the minimum-norm solution already is; keep it exact
    c_ref = design.center if design is not None else np.zeros(3)
    center = c_perp + (axis @ c_ref) * axis
    slide = t @ axis if joint_type == "cylindrical" else np.zeros(n)
    model = center[None] - np.einsum("nij,j->ni", r, center) + slide[:, None] * axis
    res = t - model
    # the rotation part also has a residual: how far each R_i is from a turn about `axis`
    rms = float(np.sqrt(np.mean(np.sum(res**2, 1))))
    joint = JointConstraint(joint_type, center, axis)  # type: ignore[arg-type]
    off = ang = None
    if design is not None:
        d = c_ref - center
        off = float(np.linalg.norm(d - (d @ axis) * axis))
        ang = float(np.rad2deg(np.arccos(np.clip(axis @ design.axis, -1, 1))))
    return PivotResult(joint, center.copy(), rms, n, off, ang)


# ---------------------------------------------------------------- servo phase


def interpolate_poses(samples: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Periodic interpolation of target samples (M×4×4 at t_i = i/M) at times t (any real):
    geodesic between neighbouring rotations, linear in translation."""
    s = np.asarray(samples, float)
    m = len(s)
    x = np.mod(np.asarray(t, float), 1.0) * m
    i = np.floor(x).astype(int) % m
    f = x - np.floor(x)
    j = (i + 1) % m
    rel = matrix_to_rotvec(np.swapaxes(s[i, :3, :3], -1, -2) @ s[j, :3, :3])
    out = np.zeros((len(x), 4, 4))
    out[:, :3, :3] = s[i, :3, :3] @ rotvec_to_matrix(f[:, None] * rel)
    out[:, :3, 3] = (1 - f)[:, None] * s[i, :3, 3] + f[:, None] * s[j, :3, 3]
    out[:, 3, 3] = 1.0
    return out


@dataclass
class PhaseResult:
    offset_rad: float  # φ0: servo angle at motion t = 0
    direction: int  # +1: servo angle increases with t
    rms_rotation_deg: float  # remaining pose error after alignment
    rms_translation_mm: float
    n_frames: int

    def to_dict(self) -> dict[str, Any]:
        return {
            "offset_deg": float(np.rad2deg(self.offset_rad)),
            "direction": self.direction,
            "rms_rotation_deg": float(self.rms_rotation_deg),
            "rms_translation_mm": float(self.rms_translation_mm),
            "n_frames": self.n_frames,
        }


def servo_phase(
    measured_W: np.ndarray,
    servo_angle_rad: np.ndarray,
    target_samples: np.ndarray,
    *,
    translation_scale_mm: float = 20.0,
    directions: Sequence[int] = (1, -1),
    grid: int = 1440,
) -> PhaseResult:
    """Phase offset φ0 between servo zero and motion t = 0 (t = direction·(θ − φ0)/2π).

    Distance per frame: rotation angle² + (translation / `translation_scale_mm`)². The grid
    search avoids the local minima of periodic motions; the bounded search refines it.
    """
    meas = np.asarray(measured_W, float)
    theta = np.asarray(servo_angle_rad, float).ravel()
    if len(meas) != len(theta) or len(meas) < 3:
        raise InputError("servo phase", None, "need ≥ 3 measured poses with one servo angle each")

    def cost_terms(phi0: float, direction: int) -> tuple[np.ndarray, np.ndarray]:
        tgt = interpolate_poses(target_samples, direction * (theta - phi0) / (2 * np.pi))
        rot = rotation_angle(meas[:, :3, :3] @ np.swapaxes(tgt[:, :3, :3], -1, -2))
        tr = np.linalg.norm(meas[:, :3, 3] - tgt[:, :3, 3], axis=1)
        return rot, tr

    def cost(phi0: float, direction: int) -> float:
        rot, tr = cost_terms(phi0, direction)
        return float(np.mean(rot**2 + (tr / translation_scale_mm) ** 2))

    best = None
    step = 2 * np.pi / grid
    for direction in directions:
        costs = [cost(k * step, direction) for k in range(grid)]
        k = int(np.argmin(costs))
        r = minimize_scalar(
            lambda p, d=direction: cost(p, d),
            bounds=((k - 1.5) * step, (k + 1.5) * step),
            method="bounded",
            options={"xatol": 1e-7},
        )
        if best is None or r.fun < best[0]:
            best = (float(r.fun), float(np.mod(r.x, 2 * np.pi)), direction)
    assert best is not None
    rot, tr = cost_terms(best[1], best[2])
    return PhaseResult(
        best[1],
        best[2],
        float(np.rad2deg(np.sqrt(np.mean(rot**2)))),
        float(np.sqrt(np.mean(tr**2))),
        len(meas),
    )


# ---------------------------------------------------------------- tag offsets


@dataclass
class TagOffsetResult:
    tags: list[TagSpec]  # refined layout (support tags and rarely seen tags unchanged)
    corrections: dict[int, tuple[float, float]]  # refined id → (rotation deg, translation mm)
    rms_before_px: float
    rms_after_px: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "rms_before_px": float(self.rms_before_px),
            "rms_after_px": float(self.rms_after_px),
            "tags": [
                dict(
                    t.to_dict(),
                    correction_deg=float(self.corrections[t.id][0]),
                    correction_mm=float(self.corrections[t.id][1]),
                )
                for t in self.tags
                if t.id in self.corrections
            ],
        }


def _se3_mean(poses: np.ndarray) -> np.ndarray:
    u, _, vt = np.linalg.svd(poses[:, :3, :3].sum(0))
    r = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
    return make_pose(r, poses[:, :3, 3].mean(0))


def refine_tag_offsets(
    images: Sequence[np.ndarray | None],
    camera: CameraIntrinsics,
    tags: Sequence[TagSpec],
    *,
    min_frames: int = 5,
) -> TagOffsetResult:
    """Refine follower tag poses (in the follower frame) from a sweep of frames.

    One sparse bundle adjustment over the follower pose of every frame and the pose of every
    follower tag seen in ≥ `min_frames` frames, the most-seen tag held at its design pose
    during the solve; afterwards the gauge is fixed so the mean correction is zero.
    """
    from scipy.sparse import lil_matrix

    tracker = Tracker(camera, tags)
    k, d = camera.camera_matrix, camera.dist_coeffs
    design = {t.id: t.pose for t in tags if t.body == "follower"}
    frames: list[tuple[dict[int, np.ndarray], np.ndarray]] = []
    for im in images:
        if im is None:
            continue
        det = tracker.detect(im)
        det = {i: c for i, c in det.items() if i in design}
        foll = tracker._fit_body("follower", det)
        if foll is None:
            continue
        tracker._prev["follower"] = foll.pose_cam
        frames.append(({i: det[i] for i in foll.ids}, foll.pose_cam))
    counts: dict[int, int] = {}
    for det, _ in frames:
        for i in det:
            counts[i] = counts.get(i, 0) + 1
    refined_ids = [i for i in design if counts.get(i, 0) >= min_frames]
    spec = {t.id: t for t in tags}
    if len(refined_ids) < 2:
        return TagOffsetResult(list(tags), {}, float("nan"), float("nan"))
    ref = max(refined_ids, key=lambda i: counts[i])
    free = [i for i in refined_ids if i != ref]
    col = {i: 6 * len(frames) + 6 * n for n, i in enumerate(free)}
    obs = [(f, i) for f, (det, _) in enumerate(frames) for i in det if i in refined_ids]
    seen = np.concatenate([frames[f][0][i].reshape(-1) for f, i in obs])
    local = {
        i: spec[i].corners() @ design[i][:3, :3] - design[i][:3, 3] @ design[i][:3, :3]
        for i in refined_ids
    }  # corners in the tag's own frame

    def unpack(x: np.ndarray) -> tuple[np.ndarray, dict[int, np.ndarray]]:
        fp = np.stack(
            [make_pose(x[6 * f : 6 * f + 3], x[6 * f + 3 : 6 * f + 6]) for f in range(len(frames))]
        )
        xt = {i: make_pose(x[col[i] : col[i] + 3], x[col[i] + 3 : col[i] + 6]) for i in free}
        xt[ref] = design[ref]
        return fp, xt

    def residual(x: np.ndarray) -> np.ndarray:
        fp, xt = unpack(x)
        pts = []
        for f, i in obs:
            t = fp[f] @ xt[i]
            pts.append(local[i] @ t[:3, :3].T + t[:3, 3])
        uv, _ = cv2.projectPoints(
            np.concatenate(pts).reshape(-1, 1, 3), np.zeros(3), np.zeros(3), k, d
        )
        return uv.reshape(-1) - seen

    x0 = np.concatenate(
        [np.concatenate([matrix_to_rotvec(p[:3, :3]), p[:3, 3]]) for _, p in frames]
        + [np.concatenate([matrix_to_rotvec(design[i][:3, :3]), design[i][:3, 3]]) for i in free]
    )
    sparsity = lil_matrix((8 * len(obs), len(x0)), dtype=int)
    for row, (f, i) in enumerate(obs):
        sparsity[8 * row : 8 * row + 8, 6 * f : 6 * f + 6] = 1
        if i in col:
            sparsity[8 * row : 8 * row + 8, col[i] : col[i] + 6] = 1
    r0 = residual(x0)
    sol = least_squares(residual, x0, jac_sparsity=sparsity, method="trf", x_scale="jac")
    _, xt = unpack(sol.x)
    # remove the gauge: the mean correction is a move of the follower frame, not of tags
    corr = np.stack([xt[i] @ invert_pose(design[i]) for i in refined_ids])
    g_inv = invert_pose(_se3_mean(corr))
    out, corrections = [], {}
    for t in tags:
        if t.id in xt:
            pose = g_inv @ xt[t.id]
            delta = pose @ invert_pose(design[t.id])
            corrections[t.id] = (
                float(np.rad2deg(rotation_angle(delta[:3, :3]))),
                float(np.linalg.norm(pose[:3, 3] - design[t.id][:3, 3])),
            )
            out.append(TagSpec(t.id, t.size_mm, t.body, pose, t.family))
        else:
            out.append(t)
    rms = lambda r: float(np.sqrt(np.mean(r.reshape(-1, 2) ** 2) * 2))
    return TagOffsetResult(out, corrections, rms(r0), rms(sol.fun))


# ---------------------------------------------------------------- file


@dataclass
class RigCalibration:
    pivot: PivotResult | None = None
    phase: PhaseResult | None = None
    tag_offsets: TagOffsetResult | None = None
    notes: dict[str, Any] = field(default_factory=dict)

    @property
    def joint(self) -> JointConstraint | None:
        return None if self.pivot is None else self.pivot.joint

    @property
    def phase_offset_rad(self) -> float | None:
        return None if self.phase is None else self.phase.offset_rad

    def tags(self) -> list[TagSpec] | None:
        return None if self.tag_offsets is None else self.tag_offsets.tags


def save_rig_calibration(path: str | Path, cal: RigCalibration) -> None:
    data: dict[str, Any] = {"format": FORMAT, "units": "mm"}
    if cal.pivot is not None:
        data["joint"] = cal.pivot.to_dict()
    if cal.phase is not None:
        data["servo_phase"] = cal.phase.to_dict()
    if cal.tag_offsets is not None:
        data["tag_offsets"] = cal.tag_offsets.to_dict()
    data.update(cal.notes)
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None))


def load_rig_calibration(path: str | Path) -> RigCalibration:
    """Read `rig_calibration.yaml` (InputError names the field on any problem)."""
    src = str(path)
    try:
        data = yaml.safe_load(Path(path).read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(src, None, f"cannot read ({exc.__class__.__name__})") from None
    except yaml.YAMLError:
        raise InputError(src, None, "not valid YAML") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(src, "format", f"must be {FORMAT!r}")
    cal = RigCalibration()
    try:
        if "joint" in data:
            j = data["joint"]
            joint = JointConstraint(
                j["type"], np.asarray(j["center"], float), np.asarray(j["axis"], float)
            )
            cal.pivot = PivotResult(
                joint,
                np.asarray(j.get("center_follower", j["center"]), float),
                float(j.get("rms_mm", 0.0)),
                int(j.get("n_poses", 0)),
                j.get("offset_from_design_mm"),
                j.get("axis_error_deg"),
            )
        if "servo_phase" in data:
            s = data["servo_phase"]
            cal.phase = PhaseResult(
                float(np.deg2rad(s["offset_deg"])),
                int(s.get("direction", 1)),
                float(s.get("rms_rotation_deg", np.nan)),
                float(s.get("rms_translation_mm", np.nan)),
                int(s.get("n_frames", 0)),
            )
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(src, "joint/servo_phase", f"malformed ({exc})") from None
    if "tag_offsets" in data:
        t = data["tag_offsets"]
        if not isinstance(t, dict):
            raise InputError(src, "tag_offsets", "must be a mapping")
        entries = t.get("tags", [])
        tags = parse_tags(entries, src) if entries else []
        corr = {
            int(e["id"]): (float(e.get("correction_deg", 0)), float(e.get("correction_mm", 0)))
            for e in entries
        }
        cal.tag_offsets = TagOffsetResult(
            tags, corr, float(t.get("rms_before_px", np.nan)), float(t.get("rms_after_px", np.nan))
        )
    return cal


def apply_tag_offsets(tags: Sequence[TagSpec], cal: RigCalibration) -> list[TagSpec]:
    """The layout with the calibrated follower tag poses substituted by id."""
    refined = {t.id: t for t in (cal.tags() or [])}
    return [refined.get(t.id, t) if t.body == "follower" else t for t in tags]
