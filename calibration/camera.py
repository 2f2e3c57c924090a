"""Camera intrinsics from ChArUco views (OpenCV `CharucoDetector` + `calibrateCameraExtended`).

Every view is accounted for: used (with its reprojection RMS) or rejected with the reason
(unreadable, wrong size, too few corners, collinear corners, reprojection outlier). A
coverage check warns when the detected corners leave parts of the image empty, since
distortion is then extrapolated there.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from mpcmech.errors import CheckFailed, InputError
from rig.camera_model import CameraIntrinsics

_ARUCO_DICTS = {
    name[len("DICT_") :].upper(): getattr(cv2.aruco, name)
    for name in dir(cv2.aruco)
    if name.startswith("DICT_")
}


def parse_dictionary(name: str) -> int:
    """`5X5_100`, `DICT_5X5_100`, `APRILTAG_36h11` … → the OpenCV dictionary constant."""
    key = name.upper().removeprefix("DICT_")
    if key not in _ARUCO_DICTS:
        raise InputError(
            "--dict", None, f"unknown dictionary {name!r}; e.g. 5X5_100, 4X4_50, APRILTAG_36H11"
        )
    return _ARUCO_DICTS[key]


@dataclass(frozen=True)
class CharucoSpec:
    """A ChArUco board: `squares` = (columns, rows) of chessboard squares (OpenCV order)."""

    squares: tuple[int, int] = (7, 5)
    square_mm: float = 30.0
    marker_mm: float = 22.0
    dictionary: str = "5X5_100"

    def __post_init__(self) -> None:
        if min(self.squares) < 2:
            raise InputError("--squares", None, "need at least 2x2 squares")
        if not 0 < self.marker_mm < self.square_mm:
            raise InputError("--marker-mm", None, "marker must be smaller than the square")
        parse_dictionary(self.dictionary)

    def board(self) -> cv2.aruco.CharucoBoard:
        d = cv2.aruco.getPredefinedDictionary(parse_dictionary(self.dictionary))
        return cv2.aruco.CharucoBoard(tuple(self.squares), self.square_mm, self.marker_mm, d)

    @property
    def size_mm(self) -> tuple[float, float]:
        return (self.squares[0] * self.square_mm, self.squares[1] * self.square_mm)

    def texture(self, px_per_mm: float = 8.0) -> np.ndarray:
        """The printable board image (board frame x right, y down, origin top-left)."""
        w, h = self.size_mm
        return self.board().generateImage(
            (round(w * px_per_mm), round(h * px_per_mm)), marginSize=0, borderBits=1
        )


def parse_squares(text: str) -> tuple[int, int]:
    try:
        a, b = text.lower().split("x")
        return int(a), int(b)
    except ValueError:
        raise InputError("--squares", None, f"expected COLSxROWS like 7x5, got {text!r}") from None


@dataclass
class ViewReport:
    name: str
    n_corners: int = 0
    error_px: float | None = None  # per-view reprojection RMS (used views)
    used: bool = False
    reason: str = ""  # why rejected


@dataclass
class CameraCalibration:
    intrinsics: CameraIntrinsics
    views: list[ViewReport]
    coverage: float  # fraction of image grid cells holding at least one corner
    warnings: list[str] = field(default_factory=list)
    std_intrinsics: np.ndarray | None = None  # fx, fy, cx, cy, k1, … standard deviations

    def summary_dict(self) -> dict:
        return {
            "views_used": sum(v.used for v in self.views),
            "views": [
                {
                    "name": v.name,
                    "corners": v.n_corners,
                    **({"error_px": round(float(v.error_px), 4)} if v.error_px is not None else {}),
                    **({} if v.used else {"rejected": v.reason}),
                }
                for v in self.views
            ],
            "coverage": round(float(self.coverage), 3),
            "warnings": list(self.warnings),
        }


def detect_charuco(
    image: np.ndarray, detector: cv2.aruco.CharucoDetector
) -> tuple[np.ndarray, np.ndarray]:
    """ChArUco corners (N×2, refined sub-pixel) and their ids (N,); empty if none."""
    if image.ndim == 3:
        image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    cc, ci, _, _ = detector.detectBoard(image)
    if cc is None or ci is None or len(ci) == 0:
        return np.zeros((0, 2)), np.zeros(0, int)
    return cc.reshape(-1, 2).astype(np.float64), ci.ravel().astype(int)


def _coverage(
    points: list[np.ndarray], size: tuple[int, int], grid: tuple[int, int] = (6, 4)
) -> tuple[float, list[str]]:
    w, h = size
    occ = np.zeros(grid[::-1], bool)
    for p in points:
        ix = np.clip((p[:, 0] / w * grid[0]).astype(int), 0, grid[0] - 1)
        iy = np.clip((p[:, 1] / h * grid[1]).astype(int), 0, grid[1] - 1)
        occ[iy, ix] = True
    empty = []
    names = {
        (0, 0): "top-left",
        (0, grid[0] - 1): "top-right",
        (grid[1] - 1, 0): "bottom-left",
        (grid[1] - 1, grid[0] - 1): "bottom-right",
    }
    for (r, c), n in names.items():
        if not occ[r, c]:
            empty.append(n)
    return float(occ.mean()), empty


def calibrate_camera(
    images: Sequence[tuple[str, np.ndarray | None]],
    spec: CharucoSpec,
    *,
    min_corners: int = 8,
    outlier_factor: float = 3.0,
    outlier_floor_px: float = 0.5,
    min_views: int = 4,
    min_coverage: float = 0.6,
    flags: int = 0,
) -> CameraCalibration:
    """Calibrate from (name, image or None when unreadable) views of the board.

    A view is an outlier when its RMS exceeds `outlier_factor` × the median and
    `outlier_floor_px`; outliers are dropped and the calibration repeated (once per outlier).
    Raises CheckFailed when fewer than `min_views` views remain.
    """
    board = spec.board()
    detector = cv2.aruco.CharucoDetector(board)
    reports: list[ViewReport] = []
    obj_pts: list[np.ndarray] = []
    img_pts: list[np.ndarray] = []
    idx: list[int] = []
    size: tuple[int, int] | None = None
    for name, img in images:
        rep = ViewReport(name)
        reports.append(rep)
        if img is None:
            rep.reason = "unreadable image"
            continue
        s = (img.shape[1], img.shape[0])
        if size is None:
            size = s
        elif s != size:
            rep.reason = f"image size {s[0]}x{s[1]} differs from {size[0]}x{size[1]}"
            continue
        corners, ids = detect_charuco(img, detector)
        rep.n_corners = len(ids)
        if len(ids) < min_corners:
            rep.reason = f"only {len(ids)} ChArUco corners (need {min_corners})"
            continue
        if board.checkCharucoCornersCollinear(ids.reshape(-1, 1)):
            rep.reason = "corners are collinear"
            continue
        op, ip = board.matchImagePoints(
            corners.reshape(-1, 1, 2).astype(np.float32), ids.reshape(-1, 1)
        )
        obj_pts.append(op.reshape(-1, 3).astype(np.float32))
        img_pts.append(ip.reshape(-1, 2).astype(np.float32))
        idx.append(len(reports) - 1)
    active = list(range(len(idx)))
    while True:
        if len(active) < min_views:
            raise CheckFailed(
                f"camera calibration: only {len(active)} usable views "
                f"(need {min_views}); "
                + "; ".join(f"{r.name}: {r.reason}" for r in reports if r.reason)[:400]
            )
        assert size is not None
        rms, k, d, _, _, std_in, _, per_view = cv2.calibrateCameraExtended(
            [obj_pts[i] for i in active],
            [img_pts[i] for i in active],
            size,
            None,
            None,
            flags=flags,
        )
        per_view = per_view.ravel()
        med = float(np.median(per_view))
        worst = int(np.argmax(per_view))
        if (
            per_view[worst] > max(outlier_factor * med, outlier_floor_px)
            and len(active) > min_views
        ):
            reports[
                idx[active[worst]]
            ].reason = f"reprojection outlier: {per_view[worst]:.2f} px RMS vs median {med:.2f} px"
            reports[idx[active[worst]]].error_px = float(per_view[worst])
            del active[worst]
            continue
        break
    for j, i in enumerate(active):
        reports[idx[i]].used = True
        reports[idx[i]].error_px = float(per_view[j])
    cov, empty = _coverage([img_pts[i] for i in active], size)
    warnings = []
    if cov < min_coverage or empty:
        warnings.append(
            f"views cover {100 * cov:.0f}% of the image"
            + (f"; no corners near the {', '.join(empty)} corner(s)" if empty else "")
            + ": distortion there is extrapolated — add views with the board near the edges"
        )
    intr = CameraIntrinsics(size, k, d.ravel(), float(rms))
    return CameraCalibration(intr, reports, cov, warnings, std_in.ravel()[:4])
