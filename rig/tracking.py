"""Follower pose tracking from AprilTags: detection, bundle PnP per body, joint constraint.

Per frame: detect tags (OpenCV aruco, AprilTag dictionaries, AprilTag corner refinement);
estimate the support pose (W → camera) from all visible support tags together and the
follower pose (follower → camera) from all visible follower tags together; report the
follower in W, M2 = (W → camera)⁻¹ · (follower → camera), so the camera may move between
runs. Optionally, refine jointly with the follower joint (3R ball: rotation only; 1R
revolute: one angle; 1R1T cylindrical: angle + slide) — both results are reported.

Tag frame (docs/vision.md): origin at the tag centre, +x to the right and +y up as the tag
is printed, +z out of the face (towards a viewer); corners in OpenCV aruco order
TL (-s/2, s/2), TR (s/2, s/2), BR (s/2, -s/2), BL (-s/2, -s/2), s = `size_mm` = the edge of
the black square (the white quiet zone of one cell lies outside it).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from scipy.optimize import least_squares

from mpcmech.errors import InputError
from rig.camera_model import (
    CameraIntrinsics,
    invert_pose,
    make_pose,
    matrix_to_rotvec,
    rotation_angle,
    rotvec_to_matrix,
)

_FAMILIES = {
    "tag36h11": cv2.aruco.DICT_APRILTAG_36h11,
    "tag36h10": cv2.aruco.DICT_APRILTAG_36h10,
    "tag25h9": cv2.aruco.DICT_APRILTAG_25h9,
    "tag16h5": cv2.aruco.DICT_APRILTAG_16h5,
}
BODIES = ("follower", "support")
JointType = Literal["revolute", "cylindrical", "ball"]
_CLASS_JOINT: dict[str, JointType] = {"1R": "revolute", "1R1T": "cylindrical", "3R": "ball"}


@cache
def tag_dictionary(family: str) -> cv2.aruco.Dictionary:
    """The OpenCV dictionary of an AprilTag family name (`tag36h11`, ...)."""
    if family not in _FAMILIES:
        raise ValueError(f"unknown tag family {family!r}; known: {sorted(_FAMILIES)}")
    return cv2.aruco.getPredefinedDictionary(_FAMILIES[family])


@dataclass(frozen=True)
class TagSpec:
    """One tag of the layout: `pose` is tag frame → body frame (4×4, mm)."""

    id: int
    size_mm: float
    body: str
    pose: np.ndarray
    family: str = "tag36h11"

    def corners(self) -> np.ndarray:
        """4×3 corners TL, TR, BR, BL in the body frame (OpenCV aruco order)."""
        h = 0.5 * self.size_mm
        local = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        return local @ self.pose[:3, :3].T + self.pose[:3, 3]

    def to_dict(self) -> dict[str, Any]:
        return {
            "id": self.id,
            "family": self.family,
            "size_mm": self.size_mm,
            "body": self.body,
            "pose": [[float(v) for v in row] for row in self.pose],
        }


def parse_tags(entries: Any, source: str = "tags") -> list[TagSpec]:
    """Validate `mechanism.json` `tags` into TagSpecs (InputError names the entry)."""
    if not isinstance(entries, list) or not entries:
        raise InputError(source, "tags", "must be a non-empty list of tags")
    out: list[TagSpec] = []
    seen: set[tuple[str, int]] = set()
    for i, e in enumerate(entries):
        f = f"tags[{i}]"
        if not isinstance(e, dict):
            raise InputError(source, f, "must be an object")
        missing = [k for k in ("id", "size_mm", "body", "pose") if k not in e]
        if missing:
            raise InputError(source, f, f"missing {', '.join(missing)}")
        family = e.get("family", "tag36h11")
        if family not in _FAMILIES:
            raise InputError(source, f + ".family", f"unknown family {family!r}")
        try:
            tid, size = int(e["id"]), float(e["size_mm"])
            pose = np.asarray(e["pose"], float)
        except (TypeError, ValueError):
            raise InputError(source, f, "id, size_mm and pose must be numbers") from None
        if not 0 <= tid < tag_dictionary(family).bytesList.shape[0]:
            raise InputError(source, f + ".id", f"{tid} is not a {family} id")
        if not (np.isfinite(size) and size > 0):
            raise InputError(source, f + ".size_mm", "must be a positive number")
        if e["body"] not in BODIES:
            raise InputError(source, f + ".body", f"must be one of {list(BODIES)}")
        if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
            raise InputError(source, f + ".pose", "must be a finite 4x4 matrix")
        r = pose[:3, :3]
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
            raise InputError(source, f + ".pose", "rotation part is not a rotation matrix")
        if (family, tid) in seen:
            raise InputError(source, f + ".id", f"duplicate {family} id {tid}")
        seen.add((family, tid))
        out.append(TagSpec(tid, size, e["body"], pose, family))
    if len({t.family for t in out}) > 1:
        raise InputError(source, "tags", "all tags must be of one family")
    return out


# ---------------------------------------------------------------- joint constraint


@dataclass(frozen=True)
class JointConstraint:
    """The follower joint in W: M2(q) = T(center + d·axis) · Rot · T(-center).

    q: ball → rotation vector (3, rad); revolute → [angle]; cylindrical → [angle, slide mm].
    """

    type: JointType
    center: np.ndarray = field(default_factory=lambda: np.zeros(3))
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))

    def __post_init__(self) -> None:
        if self.type not in ("revolute", "cylindrical", "ball"):
            raise ValueError(f"unknown joint type {self.type!r}")
        a = np.asarray(self.axis, float)
        object.__setattr__(self, "center", np.asarray(self.center, float).reshape(3))
        object.__setattr__(self, "axis", a / np.linalg.norm(a))

    @property
    def dof(self) -> int:
        return {"ball": 3, "revolute": 1, "cylindrical": 2}[self.type]

    def pose(self, q: np.ndarray) -> np.ndarray:
        q = np.asarray(q, float)
        rv = q if self.type == "ball" else self.axis * q[0]
        r = rotvec_to_matrix(rv)
        slide = q[1] * self.axis if self.type == "cylindrical" else 0.0
        return make_pose(r, self.center + slide - r @ self.center)

    def project(self, m2: np.ndarray) -> np.ndarray:
        """Joint coordinates of the nearest constrained pose to an arbitrary M2 (a start)."""
        rv = matrix_to_rotvec(m2[:3, :3])
        if self.type == "ball":
            return rv
        ang = float(rv @ self.axis)
        if self.type == "revolute":
            return np.array([ang])
        r = rotvec_to_matrix(self.axis * ang)
        return np.array([ang, float(self.axis @ (m2[:3, 3] - self.center + r @ self.center))])

    def deviation(self, m2: np.ndarray, lever_mm: float = 50.0) -> float:
        """How far a pose is from the joint's poses: translation (mm) + lever × angle."""
        near = self.pose(self.project(m2))
        ang = float(rotation_angle(m2[:3, :3] @ near[:3, :3].T))
        return float(np.linalg.norm(m2[:3, 3] - near[:3, 3])) + lever_mm * ang

    @classmethod
    def from_mechanism(cls, mech: dict, source: str = "mechanism.json") -> JointConstraint:
        fj = mech.get("follower_joint")
        if isinstance(fj, dict):
            jt = fj.get("type")
            if jt not in ("revolute", "cylindrical", "ball"):
                raise InputError(source, "follower_joint.type", f"unknown joint type {jt!r}")
            try:
                center = np.asarray(fj.get("center", [0, 0, 0]), float).reshape(3)
                axis = np.asarray(fj.get("axis", [0, 0, 1]), float).reshape(3)
            except (TypeError, ValueError):
                raise InputError(
                    source, "follower_joint", "center and axis must be 3-vectors"
                ) from None
            if np.linalg.norm(axis) < 1e-9:
                raise InputError(source, "follower_joint.axis", "must be non-zero")
            return cls(jt, center, axis)
        cl = mech.get("class")
        if cl not in _CLASS_JOINT:
            raise InputError(source, "class", f"unknown class {cl!r} (and no follower_joint)")
        return cls(_CLASS_JOINT[cl])


def load_mechanism_vision(path: str | Path) -> tuple[list[TagSpec], JointConstraint | None]:
    """`tags` and the follower joint (None if neither `follower_joint` nor `class`)."""
    src = str(path)
    try:
        mech = json.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(src, None, f"cannot read ({exc.__class__.__name__})") from None
    except json.JSONDecodeError as exc:
        raise InputError(src, None, f"not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(mech, dict):
        raise InputError(src, None, "must be a JSON object")
    if "tags" not in mech:
        raise InputError(src, "tags", "missing (the geometry stage places the tags)")
    tags = parse_tags(mech["tags"], src)
    joint = None
    if "follower_joint" in mech or "class" in mech:
        joint = JointConstraint.from_mechanism(mech, src)
    return tags, joint


# ---------------------------------------------------------------- results


@dataclass
class TrackResult:
    """One frame. Poses are 4×4, mm; `pose_W` is follower frame → W (M2)."""

    found: bool
    pose_W: np.ndarray | None = None
    n_tags: int = 0  # follower tags used
    reproj_px: float = float("nan")  # RMS over the follower corners used
    n_base_tags: int = 0
    base_reproj_px: float = float("nan")
    camera_pose_W: np.ndarray | None = None  # camera frame → W
    joint_pose_W: np.ndarray | None = None  # joint-constrained M2
    joint_q: np.ndarray | None = None
    joint_reproj_px: float = float("nan")  # RMS over base + follower corners, constrained fit
    detected_ids: list[int] = field(default_factory=list)
    rejected_ids: list[int] = field(default_factory=list)  # dropped as outliers
    ambiguous: bool = False  # planar ambiguity resolved by the previous frame
    reason: str = ""  # why not found


@dataclass
class _BodyFit:
    pose_cam: np.ndarray  # body → camera
    ids: list[int]
    rms: float
    ambiguous: bool


# ---------------------------------------------------------------- corner refinement


def _distort(ideal: np.ndarray, k: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Ideal (undistorted) pixel coordinates … × 2 → distorted pixels.

    The 4/5/8-coefficient models are evaluated in numpy (cv2.projectPoints costs ~1 ms per
    call here, which dominated the corner refinement); thin-prism/tilt models use OpenCV.
    """
    shp = ideal.shape
    pts = ideal.reshape(-1, 2)
    y = (pts[:, 1] - k[1, 2]) / k[1, 1]
    x = (pts[:, 0] - k[0, 2] - k[0, 1] * y) / k[0, 0]
    if d.size > 8:
        xyz = np.stack([x, y, np.ones_like(x)], 1).reshape(-1, 1, 3)
        uv, _ = cv2.projectPoints(xyz, np.zeros(3), np.zeros(3), k, d)
        return uv.reshape(shp)
    c = np.zeros(8)
    c[: d.size] = d
    k1, k2, p1, p2, k3, k4, k5, k6 = c
    r2 = x * x + y * y
    radial = (1 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return np.stack([k[0, 0] * xd + k[0, 1] * yd + k[0, 2], k[1, 1] * yd + k[1, 2]], 1).reshape(shp)


def _undistort(px: np.ndarray, k: np.ndarray, d: np.ndarray) -> np.ndarray:
    shp = px.shape
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 1e-9)
    out = cv2.undistortPoints(px.reshape(-1, 1, 2).astype(np.float64), k, d, P=k, criteria=crit)
    return out.reshape(shp)


def refine_corners_edges(
    gray: np.ndarray,
    quads: np.ndarray,
    k: np.ndarray,
    d: np.ndarray,
    cells: int = 8,
    iterations: int = 3,
    samples: int = 16,
    max_shift_px: float = 5.0,
) -> np.ndarray:
    """Sub-pixel tag corners from straight-line fits to the four outer edges (n×4×2 → n×4×2).

    Each edge is sampled at `samples` points over its middle 76 %; at each, an intensity
    profile across the edge gives the edge position as the centroid of the dark→light
    gradient; a line is fitted to those positions and adjacent lines are intersected. The
    fit runs in undistorted (ideal) pixel coordinates, where the edges are straight, and
    samples the distorted image at the distorted positions. A corner that would move more
    than `max_shift_px` keeps its detector value. Same idea as AprilTag's edge refinement
    but far cheaper at 1280×720 than OpenCV's CORNER_REFINE_APRILTAG.
    """
    quads = np.asarray(quads, np.float64).reshape(-1, 4, 2)
    n = len(quads)
    if n == 0:
        return quads
    img = gray.astype(np.float32)
    ideal = _undistort(quads, k, d)
    t = np.linspace(0.12, 0.88, samples)
    for _ in range(iterations):
        a = ideal
        b = np.roll(ideal, -1, axis=1)  # side j runs from corner j to corner j+1
        side = b - a
        length = np.linalg.norm(side, axis=-1, keepdims=True)
        u = side / np.maximum(length, 1e-9)
        nrm = np.stack([u[..., 1], -u[..., 0]], -1)
        centre = ideal.mean(1, keepdims=True)
        outward = np.sign(np.sum((0.5 * (a + b) - centre) * nrm, -1, keepdims=True))
        nrm = nrm * outward
        # the profile across side j spans the cells counted along the adjacent sides
        cell = (
            np.minimum(np.roll(length[..., 0], 1, axis=1), np.roll(length[..., 0], -1, axis=1))
            / cells
        )
        # the only dark→light step outward within ±1 cell of the edge is the edge itself (the
        # black border is inside, the white quiet zone outside): keep the profile in there
        half = np.clip(0.85 * cell, 1.5, 6.0)
        s_unit = np.linspace(-1.0, 1.0, 17)
        s = half[..., None] * s_unit  # n×4×S
        base = a[:, :, None, :] + t[None, None, :, None] * side[:, :, None, :]  # n×4×M×2
        pts = base[:, :, :, None, :] + s[:, :, None, :, None] * nrm[:, :, None, None, :]
        pix = _distort(pts, k, d).astype(np.float32)  # n×4×M×S×2
        prof = cv2.remap(
            img,
            pix[..., 0].reshape(-1, len(s_unit)),
            pix[..., 1].reshape(-1, len(s_unit)),
            cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        ).reshape(pix.shape[:-1])
        g = np.diff(prof, axis=-1)
        g = np.maximum(g - 0.2 * g.max(-1, keepdims=True), 0.0)
        smid = 0.5 * (s[..., 1:] + s[..., :-1])  # n×4×(S-1)
        wsum = g.sum(-1)
        off = (g * smid[:, :, None, :]).sum(-1) / np.maximum(wsum, 1e-9)  # n×4×M
        edge = base + off[..., None] * nrm[:, :, None, :]
        # weighted total-least-squares line per side: point + direction
        w = wsum / np.maximum(wsum.max(-1, keepdims=True), 1e-9)
        w = np.where(w > 0.3, w, 0.0)
        for _robust in range(2):
            ws = np.maximum(w.sum(-1, keepdims=True), 1e-9)
            mean = (w[..., None] * edge).sum(2) / ws
            dev = edge - mean[:, :, None, :]
            cov = np.einsum("nkm,nkmi,nkmj->nkij", w, dev, dev)
            _, vecs = np.linalg.eigh(cov)
            direction = vecs[..., :, 1]
            # drop edge samples far off the line (a bit, a glint, an occluder) and refit
            res = np.abs(np.einsum("nkmi,nki->nkm", dev, vecs[..., :, 0]))
            med = np.median(np.where(w > 0, res, np.nan), axis=-1, keepdims=True)
            w = np.where(res > np.maximum(3.0 * np.nan_to_num(med, nan=0.0), 0.3), 0.0, w)
        line = np.concatenate(
            [
                np.stack([-direction[..., 1], direction[..., 0]], -1),
                np.zeros(direction.shape[:-1] + (1,)),
            ],
            -1,
        )
        line[..., 2] = -np.sum(line[..., :2] * mean, -1)
        # corner j = intersection of side j-1 and side j
        x = np.cross(np.roll(line, 1, axis=1), line)
        good = (
            (np.abs(x[..., 2]) > 1e-12)
            & ((w > 0).sum(-1) >= 4)
            & np.roll((w > 0).sum(-1) >= 4, 1, axis=1)
        )
        new = x[..., :2] / np.where(np.abs(x[..., 2:]) > 1e-12, x[..., 2:], 1.0)
        ideal = np.where(good[..., None], new, ideal)
    out = _distort(ideal, k, d)
    shift = np.linalg.norm(out - quads, axis=-1)
    return np.where((shift <= max_shift_px)[..., None], out, quads)


# ---------------------------------------------------------------- tracker


def make_detector(family: str = "tag36h11", refine: str = "apriltag") -> cv2.aruco.ArucoDetector:
    """Aruco detector for an AprilTag family with the chosen corner refinement."""
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = {
        "edge": cv2.aruco.CORNER_REFINE_NONE,  # refined afterwards by refine_corners_edges
        "none": cv2.aruco.CORNER_REFINE_NONE,
        "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
        "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
        "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
    }[refine]
    p.cornerRefinementWinSize = 4
    p.cornerRefinementMaxIterations = 50
    p.cornerRefinementMinAccuracy = 0.01
    return cv2.aruco.ArucoDetector(tag_dictionary(family), p)


class Tracker:
    """Frame → follower pose in W (unconstrained and, with `joint`, joint-constrained).

    `camera_pose_W`: if given, the camera is taken as fixed there (camera → W) instead of
    being estimated per frame from the support tags. Keeps the previous frame to resolve
    the planar (single-tag) pose ambiguity; call `reset()` between unrelated sequences.
    """

    def __init__(
        self,
        camera: CameraIntrinsics,
        tags: Sequence[TagSpec],
        joint: JointConstraint | None = None,
        *,
        refine: str = "edge",
        camera_pose_W: np.ndarray | None = None,
        outlier_px: float = 1.0,
        max_view_angle_deg: float = 65.0,
        joint_disambiguates: bool = True,
    ) -> None:
        self.camera = camera
        self.tags = {t.id: t for t in tags}
        self.joint = joint
        self.outlier_px = outlier_px
        self.max_view_angle = np.deg2rad(max_view_angle_deg)
        self.joint_disambiguates = joint_disambiguates
        self.fixed_camera = None if camera_pose_W is None else np.asarray(camera_pose_W, float)
        family = tags[0].family if tags else "tag36h11"
        self.refine = refine
        self.cells = tag_dictionary(family).markerSize + 2
        self.detector = make_detector(family, refine)
        self._k = camera.camera_matrix
        self._d = camera.dist_coeffs
        self._corners = {t.id: t.corners() for t in tags}
        self.reset()

    def reset(self) -> None:
        self._prev: dict[str, np.ndarray | None] = {"follower": None, "support": None}

    # -------------------------------------------------------- detection
    def detect(self, image: np.ndarray) -> dict[int, np.ndarray]:
        """Known tags in the image: id → 4×2 refined corners (pixels)."""
        if image.ndim == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        corners, ids, _ = self.detector.detectMarkers(image)
        out: dict[int, np.ndarray] = {}
        if ids is None or len(ids) == 0:
            return out
        corners = np.concatenate([c.reshape(1, 4, 2) for c in corners]).astype(np.float64)
        if self.refine == "edge":
            corners = refine_corners_edges(image, corners, self._k, self._d, self.cells)
        for c, i in zip(corners, ids.ravel(), strict=True):
            i = int(i)
            if i in self.tags and i not in out:
                out[i] = c.reshape(4, 2).astype(np.float64)
            elif i in out:
                out.pop(i)  # the same id twice: a false detection somewhere, trust neither
        return out

    # -------------------------------------------------------- per-body bundle PnP
    def _rms(self, pose: np.ndarray, obj: np.ndarray, img: np.ndarray) -> np.ndarray:
        rv, _ = cv2.Rodrigues(pose[:3, :3])
        uv, _ = cv2.projectPoints(obj, rv, pose[:3, 3], self._k, self._d)
        return np.linalg.norm(uv.reshape(-1, 2) - img, axis=1)

    def _refine(self, pose: np.ndarray, obj: np.ndarray, img: np.ndarray) -> np.ndarray:
        rv, _ = cv2.Rodrigues(pose[:3, :3])
        tv = pose[:3, 3].copy().reshape(3, 1)  # (3,) in/out arrays come back as garbage
        rv, tv = cv2.solvePnPRefineLM(obj, img, self._k, self._d, rv, tv)
        return make_pose(cv2.Rodrigues(rv)[0], tv.ravel())

    def _grazing(self, pose: np.ndarray, ids: list[int]) -> np.ndarray:
        """Per tag: is the view more oblique than `max_view_angle`?"""
        t = np.stack([pose @ self.tags[i].pose for i in ids])
        normal, centre = t[:, :3, 2], t[:, :3, 3]
        cosang = -np.sum(normal * centre, 1) / np.linalg.norm(centre, axis=1)
        return cosang < np.cos(self.max_view_angle)

    def _fit_body(
        self,
        body: str,
        det: dict[int, np.ndarray],
        judge: Callable[[np.ndarray], float] | None = None,
    ) -> _BodyFit | None:
        """Bundle PnP of one body (body → camera). `judge` scores a pose (lower is better)
        to break the planar ambiguity instead of the previous frame."""
        ids = [i for i in det if self.tags[i].body == body]
        if not ids:
            return None
        prev = self._prev[body]
        while True:
            obj = np.concatenate([self._corners[i] for i in ids])
            img = np.concatenate([det[i] for i in ids])
            cands: list[np.ndarray] = []
            # per-tag IPPE gives both planar solutions; the two largest tags suffice as seeds
            by_size = sorted(ids, key=lambda i: -cv2.contourArea(det[i].astype(np.float32)))
            for i in by_size[:2]:
                h = 0.5 * self.tags[i].size_mm
                local = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)
                _, rvs, tvs, _ = cv2.solvePnPGeneric(
                    local, det[i], self._k, self._d, flags=cv2.SOLVEPNP_IPPE_SQUARE
                )
                inv_tag = invert_pose(self.tags[i].pose)
                for rv, tv in zip(rvs, tvs, strict=True):
                    cands.append(make_pose(cv2.Rodrigues(rv)[0], tv.ravel()) @ inv_tag)
            if prev is not None:
                cands.append(prev)
            fits = []
            for c in cands:
                p = self._refine(c, obj, img)
                if p[2, 3] <= 0:
                    continue
                err = self._rms(p, obj, img)
                fits.append((float(np.sqrt(np.mean(err**2))), p, err))
            if not fits:
                return None
            fits.sort(key=lambda f: f[0])
            best = fits[0]
            ambiguous = False
            rivals = [
                f
                for f in fits[1:]
                if rotation_angle(f[1][:3, :3] @ best[1][:3, :3].T) > np.deg2rad(3)
            ]
            # a planar view (one tag, or a far flat set) has two minima with similar error:
            # then the joint (if known) or the previous frame decides (motion is smooth)
            if rivals and rivals[0][0] < 1.5 * best[0] + 0.05 and (judge or prev is not None):
                ambiguous = True
                if judge is not None:
                    best = min([best, rivals[0]], key=lambda f: judge(f[1]))
                else:
                    best = min(
                        [best, rivals[0]],
                        key=lambda f: rotation_angle(f[1][:3, :3] @ prev[:3, :3].T),
                    )
            per_tag = np.sqrt(np.mean(best[2].reshape(-1, 4) ** 2, axis=1))
            worst = int(np.argmax(per_tag))
            if len(ids) > 1 and per_tag[worst] > max(self.outlier_px, 4 * np.median(per_tag)):
                ids = ids[:worst] + ids[worst + 1 :]
                continue
            # a tag seen at a grazing angle has corners off by pixels (its edges are a few
            # pixels apart): drop it when better-facing tags remain
            graze = self._grazing(best[1], ids)
            if graze.any() and not graze.all():
                ids = [i for i, g in zip(ids, graze, strict=True) if not g]
                continue
            return _BodyFit(best[1], ids, best[0], ambiguous)

    # -------------------------------------------------------- joint-constrained fit
    def _fit_joint(
        self,
        det: dict[int, np.ndarray],
        base: _BodyFit | None,
        foll: _BodyFit,
        t_cw: np.ndarray,
        m2: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, float]:
        assert self.joint is not None
        joint = self.joint
        f_obj = np.concatenate([self._corners[i] for i in foll.ids])
        f_img = np.concatenate([det[i] for i in foll.ids])
        estimate_base = base is not None and self.fixed_camera is None
        if estimate_base:
            b_obj = np.concatenate([self._corners[i] for i in base.ids])
            b_img = np.concatenate([det[i] for i in base.ids])
        k, d = self._k, self._d

        def split(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
            if estimate_base:
                return x[:3], x[3:6], x[6:]
            rv0, _ = cv2.Rodrigues(t_cw[:3, :3])
            return rv0.ravel(), t_cw[:3, 3], x

        def residual(x: np.ndarray) -> np.ndarray:
            rv, tv, q = split(x)
            t = make_pose(cv2.Rodrigues(rv)[0], tv) @ joint.pose(q)
            rvf, _ = cv2.Rodrigues(t[:3, :3])
            uv, _ = cv2.projectPoints(f_obj, rvf, t[:3, 3], k, d)
            r = [(uv.reshape(-1, 2) - f_img).ravel()]
            if estimate_base:
                uvb, _ = cv2.projectPoints(b_obj, rv, tv, k, d)
                r.append((uvb.reshape(-1, 2) - b_img).ravel())
            return np.concatenate(r)

        q0 = joint.project(m2)
        if estimate_base:
            rv0, _ = cv2.Rodrigues(t_cw[:3, :3])
            x0 = np.concatenate([rv0.ravel(), t_cw[:3, 3], q0])
        else:
            x0 = q0
        sol = least_squares(residual, x0, method="lm", x_scale="jac")
        rv, tv, q = split(sol.x)
        rms = float(np.sqrt(np.mean(sol.fun.reshape(-1, 2) ** 2) * 2))
        return joint.pose(q), q, rms

    # -------------------------------------------------------- one frame
    def track(self, image: np.ndarray | None) -> TrackResult:
        """Pose of the follower in W from one image (None or empty: a not-found result).

        A numerical failure inside OpenCV or the solver on a pathological frame gives a
        not-found result with the reason, so one bad frame cannot end a video.
        """
        if image is None or not isinstance(image, np.ndarray) or image.size == 0:
            return TrackResult(False, reason="no image")
        if image.dtype != np.uint8:
            return TrackResult(False, reason=f"image must be 8-bit, got {image.dtype}")
        try:
            return self._track(image)
        except (cv2.error, np.linalg.LinAlgError) as exc:
            self.reset()
            return TrackResult(False, reason=f"pose estimation failed ({str(exc)[:80]})")

    def _track(self, image: np.ndarray) -> TrackResult:
        det = self.detect(image)
        res = TrackResult(False, detected_ids=sorted(det))
        if not det:
            res.reason = "no known tags visible"
            return res
        base = None if self.fixed_camera is not None else self._fit_body("support", det)
        if base is not None:
            t_cw = base.pose_cam
            res.n_base_tags, res.base_reproj_px = len(base.ids), base.rms
            self._prev["support"] = t_cw
        elif self.fixed_camera is not None:
            t_cw = invert_pose(self.fixed_camera)
        else:
            res.reason = "no support tags visible"
            foll = self._fit_body("follower", det)
            if foll is not None:
                self._prev["follower"] = foll.pose_cam
            return res
        res.camera_pose_W = invert_pose(t_cw)
        judge = None
        if self.joint is not None and self.joint_disambiguates:
            cam_w, joint = res.camera_pose_W, self.joint
            judge = lambda p: joint.deviation(cam_w @ p)  # noqa: E731
        foll = self._fit_body("follower", det, judge)
        if foll is None:
            res.reason = "no follower tags visible"
            return res
        self._prev["follower"] = foll.pose_cam
        used = set(foll.ids) | (set(base.ids) if base else set())
        res.rejected_ids = [i for i in det if i not in used]
        m2 = res.camera_pose_W @ foll.pose_cam
        res.found, res.pose_W = True, m2
        res.n_tags, res.reproj_px, res.ambiguous = len(foll.ids), foll.rms, foll.ambiguous
        if self.joint is not None:
            res.joint_pose_W, res.joint_q, res.joint_reproj_px = self._fit_joint(
                det, base, foll, t_cw, m2
            )
        return res

    def track_all(self, images: Iterable[np.ndarray | None]) -> list[TrackResult]:
        return [self.track(im) for im in images]


def pose_errors(est: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation error (rad) and translation error (mm) of pose stacks est vs truth."""
    est, truth = np.asarray(est, float), np.asarray(truth, float)
    rot = rotation_angle(est[..., :3, :3] @ np.swapaxes(truth[..., :3, :3], -1, -2))
    return rot, np.linalg.norm(est[..., :3, 3] - truth[..., :3, 3], axis=-1)
