"""Camera intrinsics (`camera.yaml`) and the rigid-transform helpers the vision code shares.

`camera.yaml` (docs/vision.md):

```yaml
image_size: [1280, 720]          # [width, height] in pixels
camera_matrix: [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
dist_coeffs: [k1, k2, p1, p2, k3]  # OpenCV order; 4, 5, 8, 12 or 14 values
rms_px: 0.21                     # calibration reprojection RMS (informational)
```

Pixel coordinates follow OpenCV: the centre of the top-left pixel is (0, 0).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from mpcmech.errors import InputError

_DIST_LENGTHS = (4, 5, 8, 12, 14)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole + OpenCV distortion model of one camera (pixels)."""

    image_size: tuple[int, int]  # (width, height)
    camera_matrix: np.ndarray  # 3x3
    dist_coeffs: np.ndarray = field(default_factory=lambda: np.zeros(5))
    rms_px: float | None = None

    def __post_init__(self) -> None:
        k = np.asarray(self.camera_matrix, dtype=float)
        d = np.asarray(self.dist_coeffs, dtype=float).ravel()
        if k.shape != (3, 3):
            raise ValueError(f"camera_matrix must be 3x3, got shape {k.shape}")
        if d.size not in _DIST_LENGTHS:
            raise ValueError(f"dist_coeffs must have one of {_DIST_LENGTHS} values, got {d.size}")
        object.__setattr__(self, "camera_matrix", k)
        object.__setattr__(self, "dist_coeffs", d)
        object.__setattr__(self, "image_size", (int(self.image_size[0]), int(self.image_size[1])))

    @property
    def fx(self) -> float:
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        return float(self.camera_matrix[1, 2])

    @classmethod
    def from_fov(
        cls,
        image_size: tuple[int, int],
        hfov_deg: float,
        dist_coeffs: np.ndarray | None = None,
        principal_offset_px: tuple[float, float] = (0.0, 0.0),
    ) -> CameraIntrinsics:
        """A square-pixel camera with the given horizontal field of view."""
        w, h = image_size
        f = 0.5 * w / np.tan(0.5 * np.deg2rad(hfov_deg))
        k = np.array(
            [
                [f, 0.0, (w - 1) / 2 + principal_offset_px[0]],
                [0.0, f, (h - 1) / 2 + principal_offset_px[1]],
                [0.0, 0.0, 1.0],
            ]
        )
        d = np.zeros(5) if dist_coeffs is None else np.asarray(dist_coeffs, float)
        return cls((w, h), k, d)

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """Project N×3 camera-frame points (mm) to N×2 distorted pixels."""
        pts = np.ascontiguousarray(np.asarray(points_cam, float).reshape(-1, 1, 3))
        uv, _ = cv2.projectPoints(
            pts, np.zeros(3), np.zeros(3), self.camera_matrix, self.dist_coeffs
        )
        return uv.reshape(-1, 2)

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "image_size": [int(self.image_size[0]), int(self.image_size[1])],
            "camera_matrix": [[float(v) for v in row] for row in self.camera_matrix],
            "dist_coeffs": [float(v) for v in self.dist_coeffs],
        }
        if self.rms_px is not None:
            out["rms_px"] = float(self.rms_px)
        return out


def save_camera_yaml(path: str | Path, cam: CameraIntrinsics, extra: dict | None = None) -> None:
    """Write `camera.yaml`; `extra` keys (e.g. per-view errors) are appended after the model."""
    data = cam.to_dict()
    if extra:
        data.update(extra)
    Path(path).write_text(yaml.safe_dump(data, sort_keys=False, default_flow_style=None))


def _matrix(src: str, data: dict, key: str, shape: tuple[int, ...] | None) -> np.ndarray:
    if key not in data:
        raise InputError(src, key, "missing")
    try:
        arr = np.asarray(data[key], dtype=float)
    except (TypeError, ValueError):
        raise InputError(src, key, "must be numbers") from None
    if shape is not None and arr.shape != shape:
        raise InputError(src, key, f"must have shape {list(shape)}, got {list(arr.shape)}")
    if not np.all(np.isfinite(arr)):
        raise InputError(src, key, "contains NaN or inf")
    return arr


def load_camera_yaml(path: str | Path) -> CameraIntrinsics:
    """Read and validate `camera.yaml`; every problem is an `InputError` naming the field."""
    src = str(path)
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(src, None, f"cannot read camera file ({exc.__class__.__name__})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(src, None, f"not valid YAML ({str(exc).splitlines()[0]})") from None
    if not isinstance(data, dict):
        raise InputError(
            src, None, "must be a YAML mapping with image_size, camera_matrix, dist_coeffs"
        )
    size = _matrix(src, data, "image_size", (2,))
    if np.any(size < 1) or np.any(size != np.round(size)):
        raise InputError(src, "image_size", "must be two positive integers [width, height]")
    k = _matrix(src, data, "camera_matrix", (3, 3))
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise InputError(src, "camera_matrix", "focal lengths (fx, fy) must be positive")
    if not np.allclose(k[2], [0, 0, 1]) or abs(k[1, 0]) > 0 or abs(k[2, 0]) > 0:
        raise InputError(src, "camera_matrix", "last row must be [0, 0, 1] and K upper-triangular")
    d = _matrix(src, data, "dist_coeffs", None).ravel()
    if d.size not in _DIST_LENGTHS:
        raise InputError(
            src, "dist_coeffs", f"must have one of {list(_DIST_LENGTHS)} values, got {d.size}"
        )
    rms = data.get("rms_px")
    if rms is not None:
        try:
            rms = float(rms)
        except (TypeError, ValueError):
            raise InputError(src, "rms_px", "must be a number") from None
    return CameraIntrinsics((int(size[0]), int(size[1])), k, d, rms)


# ---------------------------------------------------------------- rigid transforms


def make_pose(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4×4 homogeneous transform from a 3×3 rotation (or rotation vector) and a translation."""
    r = np.asarray(rotation, float)
    if r.shape == (3,):
        r = rotvec_to_matrix(r)
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = np.asarray(translation, float)
    return t


def invert_pose(t: np.ndarray) -> np.ndarray:
    """Inverse of one 4×4 rigid transform (or a stack …×4×4)."""
    t = np.asarray(t, float)
    out = np.zeros_like(t)
    rt = np.swapaxes(t[..., :3, :3], -1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", rt, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def rotvec_to_matrix(rv: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation vector (rad) → 3×3 matrix (vectorized over leading axes)."""
    rv = np.asarray(rv, float)
    theta = np.linalg.norm(rv, axis=-1, keepdims=True)
    small = theta < 1e-12
    k = np.where(small, 0.0, rv / np.where(small, 1.0, theta))
    kx = np.zeros(rv.shape[:-1] + (3, 3))
    kx[..., 0, 1], kx[..., 0, 2] = -k[..., 2], k[..., 1]
    kx[..., 1, 0], kx[..., 1, 2] = k[..., 2], -k[..., 0]
    kx[..., 2, 0], kx[..., 2, 1] = -k[..., 1], k[..., 0]
    th = theta[..., None]
    return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * (kx @ kx)


def matrix_to_rotvec(r: np.ndarray) -> np.ndarray:
    """3×3 rotation (stack) → rotation vector (rad); robust near 0 and π via scipy."""
    from scipy.spatial.transform import Rotation

    r = np.asarray(r, float)
    return Rotation.from_matrix(r.reshape(-1, 3, 3)).as_rotvec().reshape(r.shape[:-2] + (3,))


def rotation_angle(r: np.ndarray) -> np.ndarray:
    """Angle (rad) of rotation matrices (stack), e.g. of R_est · R_trueᵀ."""
    r = np.asarray(r, float)
    c = (np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(c, -1.0, 1.0))


def matrix_to_quat_wxyz(r: np.ndarray) -> np.ndarray:
    """Rotation matrix → unit quaternion (w, x, y, z) with w ≥ 0."""
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(np.asarray(r, float)).as_quat()  # x, y, z, w
    q = np.concatenate([q[..., 3:], q[..., :3]], axis=-1)
    return np.where(q[..., :1] < 0, -q, q)
