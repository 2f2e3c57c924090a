"""Virtual camera: renders the rig's AprilTags (and calibration boards) as a real camera would.

Pinhole backend (always available): every tag is a textured planar quad (the tag plus its
one-cell white quiet zone) warped into an *ideal* (undistorted) canvas by its exact
homography, supersampled and area-averaged so edges are anti-aliased without bias; the
canvas is then distorted with the OpenCV model by one `remap` (the per-pixel inverse
distortion map is computed once per camera), blurred, exposure-jittered and noised.
Visibility: back-facing tags are culled and quads are painted far to near; an optional
convex follower hull is painted in grey before the follower tags so it hides base tags
behind it.

Camera frame: OpenCV's (x right, y down, z forward). `camera_pose_W` is camera frame → W.
Lengths in millimetres. Images are 8-bit greyscale, H×W.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from rig.camera_model import CameraIntrinsics, invert_pose
from rig.tracking import TagSpec, tag_dictionary

_TEX_CELL_PX = 16  # texture pixels per tag cell: cell edges land on texture pixel edges


@dataclass
class RenderOptions:
    """Image degradations; all default to a clean image except the noise floor."""

    noise_sigma: float = 3.0  # grey levels, Gaussian, added last
    blur_sigma_px: float = 0.0  # Gaussian optical blur
    motion_blur_px: float = 0.0  # length of a linear motion-blur kernel (random direction)
    exposure_jitter: float = 0.0  # relative std of a per-frame gain
    occlusion_prob: float = 0.0  # chance per frame that a follower tag is partly covered
    drop_prob: float = 0.0  # chance per `capture` that the frame is lost (returns None)
    background: float = 110.0
    hull_grey: float = 150.0
    supersample: int = 4
    seed: int | None = 0


@dataclass
class Quad:
    """A planar textured quad; corners (4×3, in its body frame) map to the texture corners
    top-left, top-right, bottom-right, bottom-left."""

    corners: np.ndarray
    texture: np.ndarray  # uint8 greyscale
    body: str = "follower"
    cull_backface: bool = True
    layer: int = 2  # 0 support, 1 follower hull, 2 follower tags: painted in this order


@dataclass
class RenderInfo:
    """What the last render showed (for tests and the rig run's bookkeeping)."""

    visible_ids: list[int] = field(default_factory=list)
    occluded_ids: list[int] = field(default_factory=list)


def look_at(
    eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0)
) -> np.ndarray:
    """Camera pose (camera frame → W) of a camera at `eye` looking at `target`, image-up ≈ `up`."""
    eye = np.asarray(eye, float)
    z = np.asarray(target, float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: view direction parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = x, y, z, eye
    return t


def tag_texture(tag_id: int, family: str = "tag36h11") -> np.ndarray:
    """The tag image with its one-cell white quiet zone (10 cells across for tag36h11)."""
    d = tag_dictionary(family)
    cells = d.markerSize + 2
    img = cv2.aruco.generateImageMarker(d, int(tag_id), cells * _TEX_CELL_PX, borderBits=1)
    return cv2.copyMakeBorder(img, *([_TEX_CELL_PX] * 4), cv2.BORDER_CONSTANT, value=255)


def tag_quad(tag: TagSpec) -> Quad:
    """The tag plus quiet zone as a quad in the tag's body frame (tag frame in docs/vision.md)."""
    d = tag_dictionary(tag.family)
    half = 0.5 * tag.size_mm * (d.markerSize + 4) / (d.markerSize + 2)
    local = np.array([[-half, half, 0], [half, half, 0], [half, -half, 0], [-half, -half, 0]])
    corners = local @ tag.pose[:3, :3].T + tag.pose[:3, 3]
    return Quad(
        corners, tag_texture(tag.id, tag.family), tag.body, True, 0 if tag.body == "support" else 2
    )


def hull_quads(faces: Sequence[np.ndarray], grey: float = 150.0) -> list[Quad]:
    """Flat grey quads (4×3 corners each, follower frame, counter-clockwise seen from outside)
    for a convex follower hull: painted under the follower tags, over the support."""
    tex = np.full((64, 64), int(grey), np.uint8)
    return [Quad(np.asarray(f, float), tex, "follower", True, 1) for f in faces]


def box_faces(center: Sequence[float], size: Sequence[float]) -> list[np.ndarray]:
    """The six faces of an axis-aligned box as quads (outward normals), follower frame."""
    c = np.asarray(center, float)
    h = 0.5 * np.asarray(size, float)
    faces = []
    for axis in range(3):
        for sign in (1.0, -1.0):
            u, v = [(axis + 1) % 3, (axis + 2) % 3]
            pts = []
            for a, b in ((-1, 1), (1, 1), (1, -1), (-1, -1)):
                p = c.copy()
                p[axis] += sign * h[axis]
                p[u] += a * h[u] * sign
                p[v] += b * h[v]
                pts.append(p)
            f = np.array(pts)
            # winding TL, TR, BR, BL has normal (BL - TL) × (TR - TL): make it point outward
            if np.cross(f[3] - f[0], f[1] - f[0]) @ (f.mean(0) - c) < 0:
                f = f[::-1]
            faces.append(f)
    return faces


class VirtualCamera:
    """Renders frames of the tags for given follower poses.

    `camera_pose_W`: camera frame → W (4×4, mm). `tags`: the layout (`mechanism.json` `tags`).
    `meshes`: {"follower": [faces...]} convex hull faces (4×3 each) painted grey; the MuJoCo
    backend (rig/simulated/render_mujoco.py) renders real meshes.
    """

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        camera_pose_W: np.ndarray,
        tags: Sequence[TagSpec],
        meshes: dict[str, Sequence[np.ndarray]] | None = None,
        options: RenderOptions | None = None,
        extra_quads: Sequence[Quad] = (),
    ) -> None:
        self.intrinsics = intrinsics
        self.camera_pose_W = np.asarray(camera_pose_W, float)
        self.options = options or RenderOptions()
        self.tags = list(tags)
        self.quads: list[Quad] = [tag_quad(t) for t in self.tags]
        self._quad_ids: list[int | None] = [t.id for t in self.tags]
        if meshes and meshes.get("follower"):
            hq = hull_quads(meshes["follower"], self.options.hull_grey)
            self.quads += hq
            self._quad_ids += [None] * len(hq)
        self.quads += list(extra_quads)
        self._quad_ids += [None] * len(extra_quads)
        self.rng = np.random.default_rng(self.options.seed)
        self.last_info = RenderInfo()
        self._setup_canvas()

    # ------------------------------------------------------------ distortion map
    def _setup_canvas(self) -> None:
        w, h = self.intrinsics.image_size
        k, d = self.intrinsics.camera_matrix, self.intrinsics.dist_coeffs
        self._distorted = bool(np.any(d != 0))
        if not self._distorted:
            self._offset = np.zeros(2)
            self._canvas_size = (w, h)
            self._maps = None
            return
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pts = np.stack([uu.ravel(), vv.ravel()], -1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6)
        ideal = cv2.undistortPoints(pts, k, d, P=k, criteria=crit).reshape(h, w, 2)
        lo = np.floor(np.maximum(ideal.reshape(-1, 2).min(0), [-w / 2, -h / 2])) - 2
        hi = np.ceil(np.minimum(ideal.reshape(-1, 2).max(0), [1.5 * w, 1.5 * h])) + 2
        self._offset = -lo
        self._canvas_size = (int(hi[0] - lo[0]) + 1, int(hi[1] - lo[1]) + 1)
        m = (ideal + self._offset).astype(np.float32)
        self._maps = cv2.convertMaps(m[..., 0], m[..., 1], cv2.CV_16SC2)

    # ------------------------------------------------------------ rendering
    def _paint(self, canvas: np.ndarray, quad_cam: np.ndarray, texture: np.ndarray) -> bool:
        """Paint one quad (4×3 camera-frame corners) into the ideal canvas; False if unseen."""
        if np.any(quad_cam[:, 2] <= 1.0):
            return False
        k = self.intrinsics.camera_matrix
        uv = (quad_cam @ k.T)[:, :2] / quad_cam[:, 2:3] + self._offset
        cw, ch = self._canvas_size
        x0, y0 = np.floor(uv.min(0)).astype(int) - 1
        x1, y1 = np.ceil(uv.max(0)).astype(int) + 2
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, cw), min(y1, ch)
        if x1 <= x0 or y1 <= y0:
            return False
        s = self.options.supersample
        th, tw = texture.shape
        src = np.array(
            [[-0.5, -0.5], [tw - 0.5, -0.5], [tw - 0.5, th - 0.5], [-0.5, th - 0.5]], np.float64
        )
        # supersampled ROI pixel centre (i) ↔ canvas coordinate x0 + (i + 0.5)/s - 0.5
        dst = (uv - [x0, y0] + 0.5) * s - 0.5
        hmat = cv2.getPerspectiveTransform(src.astype(np.float32), dst.astype(np.float32))
        size = ((x1 - x0) * s, (y1 - y0) * s)
        tex = cv2.warpPerspective(
            texture.astype(np.float32),
            hmat,
            size,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        alpha = cv2.warpPerspective(
            np.ones_like(texture, np.float32),
            hmat,
            size,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=0,
        )
        tex = cv2.resize(tex, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        alpha = cv2.resize(alpha, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
        roi = canvas[y0:y1, x0:x1]
        # tex is premultiplied by alpha (border value 0), so this is "over" compositing
        roi *= 1.0 - alpha
        roi += tex
        return True

    def render_quads(
        self,
        quads: Sequence[tuple[np.ndarray, np.ndarray, bool]],
        occluders: Sequence[tuple[np.ndarray, float, float, float]] = (),
    ) -> np.ndarray:
        """Render (camera-frame corners 4×3, texture, cull) quads in the given order, then
        occluding ellipses (centre uv in image px, semi-axes a, b px, grey), then degradations."""
        opts = self.options
        cw, ch = self._canvas_size
        canvas = np.full((ch, cw), opts.background, np.float32)
        for corners, tex, cull in quads:
            if cull and _faces_away(corners):
                continue
            self._paint(canvas, corners, tex)
        img = canvas if self._maps is None else cv2.remap(canvas, *self._maps, cv2.INTER_LINEAR)
        for (cu, cv_), a, b, grey in occluders:
            ang = float(self.rng.uniform(0, 180))
            cv2.ellipse(
                img,
                (round(cu * 16), round(cv_ * 16)),
                (round(a * 16), round(b * 16)),
                ang,
                0,
                360,
                float(grey),
                -1,
                cv2.LINE_AA,
                4,
            )
        return self._degrade(img)

    def _degrade(self, img: np.ndarray) -> np.ndarray:
        opts = self.options
        if opts.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), opts.blur_sigma_px)
        if opts.motion_blur_px > 1:
            n = int(np.ceil(opts.motion_blur_px)) | 1
            kern = np.zeros((n, n), np.float32)
            kern[n // 2, :] = 1.0
            rot = cv2.getRotationMatrix2D((n / 2 - 0.5, n / 2 - 0.5), self.rng.uniform(0, 180), 1)
            kern = cv2.warpAffine(kern, rot, (n, n))
            img = cv2.filter2D(img, -1, kern / kern.sum())
        if opts.exposure_jitter > 0:
            img = img * float(1.0 + self.rng.normal(0, opts.exposure_jitter))
        if opts.noise_sigma > 0:
            img = img + self.rng.normal(0.0, opts.noise_sigma, img.shape).astype(np.float32)
        return np.clip(img + 0.5, 0, 255).astype(np.uint8)

    def render(self, follower_pose: np.ndarray) -> np.ndarray:
        """One frame (H×W uint8) with the follower at `follower_pose` (follower frame → W)."""
        opts = self.options
        t_cw = invert_pose(self.camera_pose_W)
        m2 = np.asarray(follower_pose, float)
        to_cam = {"support": t_cw, "follower": t_cw @ m2}
        items = []
        for q, qid in zip(self.quads, self._quad_ids, strict=True):
            t = to_cam.get(q.body)
            if t is None:
                continue
            c = q.corners @ t[:3, :3].T + t[:3, 3]
            items.append((q.layer, -float(c[:, 2].mean()), c, q.texture, q.cull_backface, qid))
        items.sort(key=lambda it: (it[0], it[1]))
        visible = [it for it in items if not (it[4] and _faces_away(it[2]))]
        info = RenderInfo(visible_ids=[it[5] for it in visible if it[5] is not None])
        occluders = []
        foll = [it for it in visible if it[5] is not None and it[0] == 2]
        if foll and opts.occlusion_prob > 0 and self.rng.random() < opts.occlusion_prob:
            it = foll[self.rng.integers(len(foll))]
            uv = self.intrinsics.project(it[2])
            span = float(np.linalg.norm(uv[0] - uv[2])) / np.sqrt(2)
            c = uv.mean(0) + self.rng.uniform(-0.3, 0.3, 2) * span
            occluders.append(
                (
                    c,
                    span * self.rng.uniform(0.25, 0.45),
                    span * self.rng.uniform(0.15, 0.3),
                    self.rng.uniform(20, 70),
                )
            )
            info.occluded_ids.append(it[5])
        self.last_info = info
        return self.render_quads([(it[2], it[3], it[4]) for it in items], occluders)

    def capture(self, follower_pose: np.ndarray) -> np.ndarray | None:
        """Like `render`, but a frame is lost with probability `drop_prob` (returns None)."""
        if self.options.drop_prob > 0 and self.rng.random() < self.options.drop_prob:
            return None
        return self.render(follower_pose)

    def render_board(
        self,
        board_texture: np.ndarray,
        board_size_mm: tuple[float, float],
        board_pose_cam: np.ndarray,
        margin_mm: float = 10.0,
    ) -> np.ndarray:
        """A planar board image (texture spanning board_size_mm, board frame x right, y down as
        OpenCV's CharucoBoard) at `board_pose_cam` (board → camera), on white paper with a
        `margin_mm` border."""
        bw, bh = board_size_mm
        m = margin_mm
        paper = np.array([[-m, -m, 0], [bw + m, -m, 0], [bw + m, bh + m, 0], [-m, bh + m, 0]])
        local = np.array([[0, 0, 0], [bw, 0, 0], [bw, bh, 0], [0, bh, 0]], float)
        to_cam = board_pose_cam[:3, :3].T
        quads = [
            (paper @ to_cam + board_pose_cam[:3, 3], np.full((8, 8), 245, np.uint8), False),
            (local @ to_cam + board_pose_cam[:3, 3], board_texture, False),
        ]
        self.last_info = RenderInfo()
        return self.render_quads(quads)


def _faces_away(corners_cam: np.ndarray) -> bool:
    """True when the quad's front (TL→TR→BR winding, normal = tag +z) faces away."""
    n = np.cross(corners_cam[3] - corners_cam[0], corners_cam[1] - corners_cam[0])
    return float(n @ corners_cam.mean(0)) >= 0.0


def _face_pose(normal: Sequence[float], center: Sequence[float], spin_deg: float) -> np.ndarray:
    """Tag frame → body frame for a tag centred at `center`, +z along `normal`, turned by
    `spin_deg` about its normal."""
    z = np.asarray(normal, float)
    z /= np.linalg.norm(z)
    ref = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    x = np.cross(ref, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    a = np.deg2rad(spin_deg)
    xr, yr = np.cos(a) * x + np.sin(a) * y, -np.sin(a) * x + np.cos(a) * y
    t = np.eye(4)
    t[:3, 0], t[:3, 1], t[:3, 2], t[:3, 3] = xr, yr, z, center
    return t


def example_layout(
    block_mm: float = 40.0,
    block_height_mm: float = 30.0,
    follower_tag_mm: float = 20.0,
    base_tag_mm: float = 30.0,
    base_radius_mm: float = 75.0,
    base_z_mm: float = -15.0,
) -> tuple[list[TagSpec], dict[str, list[np.ndarray]]]:
    """A stand-in for the geometry stage's tag pads: a follower block `block_mm` across
    centred `block_height_mm` above the joint with 20 mm tags on its top and four sides
    (turned differently so no two look alike), and four support tags on the plane
    z = `base_z_mm` around the joint. Returns (tags, meshes for VirtualCamera)."""
    c = np.array([0.0, 0.0, block_height_mm])
    h = block_mm / 2
    faces = [
        ((0, 0, 1), 0.0),
        ((1, 0, 0), 15.0),
        ((0, -1, 0), -20.0),
        ((-1, 0, 0), 30.0),
        ((0, 1, 0), 10.0),
    ]
    tags = [
        TagSpec(i, follower_tag_mm, "follower", _face_pose(n, c + h * np.asarray(n), s))
        for i, (n, s) in enumerate(faces)
    ]
    for j, ang in enumerate((45.0, 135.0, 225.0, 315.0)):
        a = np.deg2rad(ang)
        p = (base_radius_mm * np.cos(a), base_radius_mm * np.sin(a), base_z_mm)
        tags.append(TagSpec(10 + j, base_tag_mm, "support", _face_pose((0, 0, 1), p, 20 * j)))
    meshes = {"follower": box_faces(c, (block_mm, block_mm, block_mm))}
    return tags, meshes


def charuco_view_poses(
    intrinsics: CameraIntrinsics,
    board_size_mm: tuple[float, float],
    n: int,
    rng: np.random.Generator,
    distance_mm: tuple[float, float] = (380.0, 650.0),
    max_tilt_deg: float = 40.0,
) -> list[np.ndarray]:
    """Board → camera poses for a calibration session: board centres spread over a grid of
    image positions (so the corners cover the image), tilted up to `max_tilt_deg`, turned
    a little in plane, at varied distances."""
    w, h = intrinsics.image_size
    kinv = np.linalg.inv(intrinsics.camera_matrix)
    cols = int(np.ceil(np.sqrt(n * w / h)))
    rows = int(np.ceil(n / cols))
    cells = [(c, r) for r in range(rows) for c in range(cols)]
    rng.shuffle(cells)
    poses = []
    centre_local = np.array([board_size_mm[0] / 2, board_size_mm[1] / 2, 0.0])
    for i in range(n):
        c, r = cells[i % len(cells)]
        u = (c + 0.5) / cols * w * 0.8 + 0.1 * w + rng.uniform(-0.03, 0.03) * w
        v = (r + 0.5) / rows * h * 0.8 + 0.1 * h + rng.uniform(-0.03, 0.03) * h
        z = rng.uniform(*distance_mm)
        centre = z * (kinv @ np.array([u, v, 1.0]))
        tilt = np.deg2rad(rng.uniform(-max_tilt_deg, max_tilt_deg, 2))
        # tilt so the board faces back towards the optical axis (keeps it in view)
        tilt[0] += -0.5 * np.arctan2(centre[1], centre[2])
        tilt[1] += 0.5 * np.arctan2(centre[0], centre[2])
        from rig.camera_model import rotvec_to_matrix

        rot = rotvec_to_matrix(np.array([tilt[0], tilt[1], 0.0])) @ rotvec_to_matrix(
            np.array([0.0, 0.0, np.deg2rad(rng.uniform(-15, 15))])
        )
        t = np.eye(4)
        t[:3, :3] = rot
        t[:3, 3] = centre - rot @ centre_local
        poses.append(t)
    return poses


def example_intrinsics() -> CameraIntrinsics:
    """A 1280×720 webcam-like camera (65° horizontal field, mild barrel distortion)."""
    return CameraIntrinsics.from_fov(
        (1280, 720), 65.0, [-0.12, 0.08, 5e-4, -3e-4, 0.0], principal_offset_px=(6.0, -4.0)
    )


def example_camera_pose(
    distance_mm: float = 350.0,
    azimuth_deg: float = -45.0,
    elevation_deg: float = 40.0,
    target: Sequence[float] = (0.0, 0.0, 30.0),
) -> np.ndarray:
    """Camera → W for a camera `distance_mm` from `target` (the follower block centre of
    `example_layout`), looking at it from the given azimuth/elevation."""
    az, el = np.deg2rad(azimuth_deg), np.deg2rad(elevation_deg)
    tgt = np.asarray(target, float)
    eye = tgt + distance_mm * np.array(
        [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]
    )
    return look_at(eye, tgt)
