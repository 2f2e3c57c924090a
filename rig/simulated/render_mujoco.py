"""MuJoCo offscreen backend of the virtual camera: the follower, the support and their tags
as textured geometry lit by OpenGL (EGL or OSMesa), then the same lens model as the pinhole
backend (principal point, distortion, blur, noise) applied to the rendered ideal image.

MuJoCo picks its GL backend from `MUJOCO_GL` when it is first imported. `gl_backend()`
probes `egl` then `osmesa` in subprocesses (a failed GL initialisation can abort the
process) and sets `MUJOCO_GL` before importing MuJoCo here. Lengths are metres inside the
MJCF (MuJoCo's convention), millimetres in this API.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from functools import cache
from pathlib import Path

import cv2
import numpy as np

from rig.camera_model import CameraIntrinsics, invert_pose, matrix_to_quat_wxyz
from rig.simulated.camera import RenderInfo, RenderOptions, VirtualCamera, tag_quad
from rig.tracking import TagSpec

_PROBE = (
    "import mujoco\n"
    'm = mujoco.MjModel.from_xml_string(\'<mujoco><visual><global offwidth="16" '
    'offheight="16"/></visual><worldbody><geom size="1"/></worldbody></mujoco>\')\n'
    "r = mujoco.Renderer(m, 16, 16); d = mujoco.MjData(m); mujoco.mj_forward(m, d)\n"
    "r.update_scene(d); r.render(); print('ok')\n"
)


@cache
def gl_backend() -> str | None:
    """The first of MUJOCO_GL (if set), egl, osmesa that renders offscreen, or None."""
    wanted = [os.environ["MUJOCO_GL"]] if os.environ.get("MUJOCO_GL") else []
    for gl in [*wanted, "egl", "osmesa"]:
        env = dict(os.environ, MUJOCO_GL=gl, PYOPENGL_PLATFORM=gl)
        try:
            p = subprocess.run(
                [sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, timeout=60
            )
        except (OSError, subprocess.TimeoutExpired):
            continue
        if p.returncode == 0 and p.stdout.strip().endswith("ok"):
            return gl
    return None


def _mujoco():
    gl = gl_backend()
    if gl is None:
        raise RuntimeError(
            "no MuJoCo offscreen GL backend works here (tried EGL and OSMesa; "
            "install libegl1 or libosmesa6)"
        )
    if "mujoco" not in sys.modules:
        os.environ["MUJOCO_GL"] = gl
        os.environ.setdefault("PYOPENGL_PLATFORM", gl)
    import mujoco

    return mujoco


def _quat(r: np.ndarray) -> str:
    return " ".join(f"{v:.9f}" for v in matrix_to_quat_wxyz(r))


def _plate_mesh(corners_mm: np.ndarray, normal: np.ndarray) -> tuple[str, str, str]:
    """Vertices (m), faces and texcoords of a thin textured plate (front = texture)."""
    front = corners_mm + 0.05 * normal  # just proud of the face it is glued to
    back = corners_mm - 0.3 * normal
    v = np.concatenate([front, back]) / 1000.0
    # MuJoCo flips PNG rows on load, so v = 0 is the image top row: TL, TR, BR, BL
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]] * 2, float)
    faces = [0, 3, 2, 0, 2, 1, 4, 5, 6, 4, 6, 7]
    for a, b in ((0, 1), (1, 2), (2, 3), (3, 0)):
        faces += [a, b, b + 4, a, b + 4, a + 4]
    return (
        " ".join(f"{x:.7f}" for x in v.ravel()),
        " ".join(map(str, faces)),
        " ".join(f"{x:g}" for x in uv.ravel()),
    )


class MujocoCamera(VirtualCamera):
    """`VirtualCamera` rendered by MuJoCo. `meshes`: {"follower": path.stl, "support": …}
    (body-frame millimetres) drawn in grey; without them, the follower is the box
    `follower_box` = (centre, size) in mm and the support a plate under its tags."""

    def __init__(
        self,
        intrinsics: CameraIntrinsics,
        camera_pose_W: np.ndarray,
        tags: Sequence[TagSpec],
        meshes: dict[str, str | Path] | None = None,
        options: RenderOptions | None = None,
        follower_box: tuple[Sequence[float], Sequence[float]] | None = ((0, 0, 30), (40, 40, 40)),
        supersample: int = 2,
    ) -> None:
        super().__init__(intrinsics, camera_pose_W, tags, None, options)
        self.mujoco = _mujoco()
        if (
            abs(intrinsics.fx / intrinsics.fy - 1) > 1e-3
            or abs(intrinsics.camera_matrix[0, 1]) > 1e-9
        ):
            raise ValueError("the MuJoCo backend needs square pixels without skew (fx = fy)")
        self.ss = int(supersample)
        self._tmp = tempfile.TemporaryDirectory(prefix="mpcmech-mjcam-")
        try:
            self._build(meshes or {}, follower_box)
        except Exception as exc:  # GL context errors come as several exception types
            if "mujoco" in sys.modules and os.environ.get("MUJOCO_GL") is None:
                raise RuntimeError(
                    "MuJoCo was imported before MUJOCO_GL was set, so it has no "
                    f"offscreen context; set MUJOCO_GL={gl_backend()} ({exc})"
                ) from exc
            raise

    # -------------------------------------------------------- scene
    def _canvas_geometry(self) -> tuple[int, int, float, float]:
        """1× canvas size (W, H) around the principal point, and the canvas coordinates of
        the principal point, covering every ideal pixel the distorted image needs."""
        w, h = self.intrinsics.image_size
        cx, cy = self.intrinsics.cx, self.intrinsics.cy
        if self._maps is None:
            lo, hi = np.array([0.0, 0.0]), np.array([w - 1.0, h - 1.0])
        else:
            ideal = self._ideal
            lo, hi = ideal.reshape(-1, 2).min(0), ideal.reshape(-1, 2).max(0)
        half_w = int(np.ceil(max(cx - lo[0], hi[0] - cx) + 2))
        half_h = int(np.ceil(max(cy - lo[1], hi[1] - cy) + 2))
        return 2 * half_w + 1, 2 * half_h + 1, float(half_w), float(half_h)

    def _setup_canvas(self) -> None:
        super()._setup_canvas()
        w, h = self.intrinsics.image_size
        k, d = self.intrinsics.camera_matrix, self.intrinsics.dist_coeffs
        uu, vv = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        pts = np.stack([uu.ravel(), vv.ravel()], -1).reshape(-1, 1, 2)
        if np.any(d != 0):
            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-6)
            self._ideal = cv2.undistortPoints(pts, k, d, P=k, criteria=crit).reshape(h, w, 2)
        else:
            self._ideal = pts.reshape(h, w, 2)
        self._mj_size = None  # computed in _build

    def _build(
        self,
        meshes: dict[str, str | Path],
        follower_box: tuple[Sequence[float], Sequence[float]] | None,
    ) -> None:
        mujoco = self.mujoco
        cw, ch, pcx, pcy = self._canvas_geometry()
        self._mj_size = (cw, ch)
        # canvas coordinates (1×) of each output pixel: u_c = u_ideal - c + principal
        c = np.array([self.intrinsics.cx, self.intrinsics.cy])
        m = (self._ideal - c + [pcx, pcy]).astype(np.float32)
        self._mj_maps = cv2.convertMaps(m[..., 0], m[..., 1], cv2.CV_16SC2)
        fovy = float(np.rad2deg(2 * np.arctan(ch / 2 / self.intrinsics.fy)))
        tmp = Path(self._tmp.name)
        assets, bodies = [], {"follower": [], "support": []}
        grey = 'rgba="0.6 0.6 0.6 1"'
        for i, t in enumerate(self.tags):
            q = tag_quad(t)
            png = tmp / f"tag{i}.png"
            cv2.imwrite(str(png), q.texture)
            verts, faces, uv = _plate_mesh(q.corners, t.pose[:3, 2])
            assets.append(
                f'<texture name="tex{i}" type="2d" file="{png}"/>'
                f'<material name="mat{i}" texture="tex{i}" specular="0" '
                f'shininess="0" reflectance="0"/>'
                f'<mesh name="tag{i}" vertex="{verts}" face="{faces}" '
                f'texcoord="{uv}"/>'
            )
            bodies[t.body].append(
                f'<geom type="mesh" mesh="tag{i}" material="mat{i}" contype="0" conaffinity="0"/>'
            )
        for body, path in meshes.items():
            assets.append(
                f'<mesh name="part_{body}" file="{Path(path).resolve()}" '
                f'scale="0.001 0.001 0.001"/>'
            )
            bodies[body].append(
                f'<geom type="mesh" mesh="part_{body}" {grey} contype="0" conaffinity="0"/>'
            )
        if "follower" not in meshes and follower_box is not None:
            ctr, size = (np.asarray(v, float) / 1000.0 for v in follower_box)
            bodies["follower"].append(
                f'<geom type="box" pos="{ctr[0]} {ctr[1]} {ctr[2]}" size="{size[0] / 2} '
                f'{size[1] / 2} {size[2] / 2}" {grey} contype="0" conaffinity="0"/>'
            )
        sup = [t for t in self.tags if t.body == "support"]
        if "support" not in meshes and sup:
            z = min(t.pose[2, 3] for t in sup) / 1000.0 - 0.0005
            bodies["support"].append(
                f'<geom type="box" pos="0 0 {z - 0.002}" '
                f'size="0.3 0.3 0.002" rgba="0.45 0.45 0.45 1" '
                f'contype="0" conaffinity="0"/>'
            )
        cam = self.camera_pose_W.copy()
        cam[:3, :3] = cam[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # OpenCV → OpenGL camera axes
        p = cam[:3, 3] / 1000.0
        xml = f"""
<mujoco model="mpcmech-virtual-camera">
  <visual>
    <global offwidth="{cw * self.ss}" offheight="{ch * self.ss}"/>
    <headlight ambient="0.85 0.85 0.85" diffuse="0.15 0.15 0.15" specular="0 0 0"/>
    <map znear="0.01" zfar="50"/>
    <quality shadowsize="0"/>
  </visual>
  <asset>{"".join(assets)}</asset>
  <worldbody>
    <camera name="cam" pos="{p[0]} {p[1]} {p[2]}" quat="{_quat(cam[:3, :3])}" fovy="{fovy}"/>
    <body name="support">{"".join(bodies["support"])}</body>
    <body name="follower" mocap="true">{"".join(bodies["follower"])}</body>
  </worldbody>
</mujoco>"""
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.renderer = mujoco.Renderer(self.model, ch * self.ss, cw * self.ss)

    # -------------------------------------------------------- rendering
    def render(self, follower_pose: np.ndarray) -> np.ndarray:
        mujoco = self.mujoco
        m2 = np.asarray(follower_pose, float)
        self.data.mocap_pos[0] = m2[:3, 3] / 1000.0
        self.data.mocap_quat[0] = matrix_to_quat_wxyz(m2[:3, :3])
        mujoco.mj_forward(self.model, self.data)
        self.renderer.update_scene(self.data, camera="cam")
        rgb = self.renderer.render()
        grey = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY).astype(np.float32)
        cw, ch = self._mj_size
        if self.ss > 1:
            grey = cv2.resize(grey, (cw, ch), interpolation=cv2.INTER_AREA)
        img = cv2.remap(grey, *self._mj_maps, cv2.INTER_LINEAR)
        t_cw = invert_pose(self.camera_pose_W)
        vis = []
        for t in self.tags:
            body = t_cw if t.body == "support" else t_cw @ m2
            n = body[:3, :3] @ t.pose[:3, 2]
            ctr = body[:3, :3] @ t.pose[:3, 3] + body[:3, 3]
            if n @ ctr < 0:
                vis.append(t.id)
        self.last_info = RenderInfo(visible_ids=vis)
        return self._degrade(img)

    def close(self) -> None:
        self.renderer.close()
        self._tmp.cleanup()
