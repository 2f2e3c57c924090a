"""The virtual camera renders what a camera would see: tag corners where the pinhole +
distortion model puts them, culling, occlusion, drops, noise; and the MuJoCo backend."""

from __future__ import annotations

import numpy as np
import pytest

from rig.camera_model import CameraIntrinsics, invert_pose, make_pose
from rig.simulated.camera import (
    RenderOptions,
    VirtualCamera,
    example_camera_pose,
    example_intrinsics,
    example_layout,
    look_at,
)
from rig.tracking import TagSpec, Tracker, pose_errors


def projected_corners(cam: VirtualCamera, tag: TagSpec, follower_pose: np.ndarray) -> np.ndarray:
    t_cw = invert_pose(cam.camera_pose_W)
    body = t_cw if tag.body == "support" else t_cw @ follower_pose
    return cam.intrinsics.project(tag.corners() @ body[:3, :3].T + body[:3, 3])


@pytest.mark.parametrize("dist", [np.zeros(5), np.array([-0.12, 0.08, 5e-4, -3e-4, 0.0])])
def test_rendered_corners_match_the_camera_model(dist):
    intr = CameraIntrinsics.from_fov((1280, 720), 65.0, dist, principal_offset_px=(6, -4))
    tags, meshes = example_layout()
    cam = VirtualCamera(
        intr,
        example_camera_pose(),
        tags,
        meshes,
        RenderOptions(noise_sigma=3.0, blur_sigma_px=0.8, seed=0),
    )
    pose = make_pose(np.deg2rad([5.0, -8.0, 3.0]), np.zeros(3))
    img = cam.render(pose)
    assert img.shape == (720, 1280) and img.dtype == np.uint8
    det = Tracker(intr, tags).detect(img)
    assert set(det) <= set(cam.last_info.visible_ids)
    assert len(det) >= 5
    errs = np.concatenate(
        [
            det[i] - projected_corners(cam, cam_tag, pose)
            for i in det
            for cam_tag in tags
            if cam_tag.id == i
        ]
    )
    # unbiased and sub-0.1 px: the renderer and the edge refinement agree with the model
    assert np.sqrt(np.mean(np.sum(errs**2, 1))) < 0.1
    assert np.all(np.abs(errs.mean(0)) < 0.03)


def test_backfacing_tags_are_culled_and_not_detected():
    intr = example_intrinsics()
    tags, meshes = example_layout()
    cam = VirtualCamera(
        intr, example_camera_pose(azimuth_deg=-45.0), tags, meshes, RenderOptions(seed=0)
    )
    img = cam.render(np.eye(4))
    # azimuth -45° puts the camera at +x, -y: the -x and +y faces (tags 3 and 4) face away
    assert 3 not in cam.last_info.visible_ids and 4 not in cam.last_info.visible_ids
    det = Tracker(intr, tags).detect(img)
    assert 3 not in det and 4 not in det and {0, 1, 2} <= set(det)


def test_noise_blur_occlusion_and_drops():
    intr = example_intrinsics()
    tags, meshes = example_layout()
    clean = VirtualCamera(
        intr, example_camera_pose(), tags, meshes, RenderOptions(noise_sigma=0.0, seed=0)
    ).render(np.eye(4))
    noisy_cam = VirtualCamera(
        intr, example_camera_pose(), tags, meshes, RenderOptions(noise_sigma=3.0, seed=0)
    )
    noisy = noisy_cam.render(np.eye(4))
    diff = noisy.astype(float) - clean
    flat = (clean > 20) & (clean < 235)
    assert 2.7 < diff[flat].std() < 3.3
    blurred = VirtualCamera(
        intr,
        example_camera_pose(),
        tags,
        meshes,
        RenderOptions(noise_sigma=0.0, blur_sigma_px=1.5, motion_blur_px=4, seed=0),
    ).render(np.eye(4))
    grad = lambda im: np.abs(np.diff(im.astype(float), axis=1)).max()  # noqa: E731
    assert grad(blurred) < 0.6 * grad(clean)

    occ = VirtualCamera(
        intr, example_camera_pose(), tags, meshes, RenderOptions(occlusion_prob=1.0, seed=3)
    )
    tracker = Tracker(intr, tags)
    hidden_any = False
    for k in range(6):
        pose = make_pose(np.deg2rad([0, 10 * np.sin(k), 0]), np.zeros(3))
        r = tracker.track(occ.render(pose))
        hidden = occ.last_info.occluded_ids
        assert len(hidden) == 1
        hidden_any |= hidden[0] not in r.detected_ids
        assert r.found  # the other follower tags carry the pose
        assert np.rad2deg(pose_errors(r.pose_W, pose)[0]) < 1.0
    assert hidden_any

    drop = VirtualCamera(
        intr, example_camera_pose(), tags, meshes, RenderOptions(drop_prob=0.3, seed=5)
    )
    frames = [drop.capture(np.eye(4)) for _ in range(40)]
    n_drop = sum(f is None for f in frames)
    assert 5 <= n_drop <= 20


def test_look_at_is_an_opencv_camera():
    pose = look_at((0, -300, 300), (0, 0, 0))
    r = pose[:3, :3]
    assert np.allclose(r.T @ r, np.eye(3)) and np.isclose(np.linalg.det(r), 1)
    z = r[:, 2]
    assert np.allclose(z, np.array([0, 300, -300]) / np.linalg.norm([0, 300, -300]))
    assert r[2, 1] < 0  # image y (down) points down in W


_MUJOCO_SCRIPT = """
import json, sys
import numpy as np
from rig.camera_model import make_pose
from rig.simulated.camera import RenderOptions, example_camera_pose, example_intrinsics, \\
    example_layout
from rig.simulated import render_mujoco
from rig.tracking import JointConstraint, Tracker, pose_errors
intr = example_intrinsics()
tags, _ = example_layout()
cam = render_mujoco.MujocoCamera(intr, example_camera_pose(), tags,
                                 options=RenderOptions(noise_sigma=3.0, blur_sigma_px=0.8))
tracker = Tracker(intr, tags, JointConstraint("ball"))
out = []
for k in range(3):
    pose = make_pose(np.deg2rad([12 * np.sin(4 * np.pi * k / 3), 25 * np.sin(2 * np.pi * k / 3),
                                 0]), np.zeros(3))
    img = cam.render(pose)
    r = tracker.track(img)
    rot, tr = pose_errors(r.pose_W, pose) if r.found else (np.nan, np.nan)
    out.append(dict(shape=list(img.shape), found=r.found, n_tags=r.n_tags, n_base=r.n_base_tags,
                    rot_deg=float(np.rad2deg(rot)), tr_mm=float(tr), reproj=float(r.reproj_px),
                    reason=r.reason))
cam.close()
print(json.dumps(out))
"""


def test_mujoco_backend_renders_trackable_tags():
    """In a subprocess: MuJoCo fixes its GL backend at import, and another test may have
    imported it already without MUJOCO_GL."""
    import json
    import subprocess
    import sys

    from rig.simulated import render_mujoco

    gl = render_mujoco.gl_backend()
    if gl is None:
        pytest.skip(
            "no MuJoCo offscreen GL backend (EGL/OSMesa) works on this machine; "
            "the pinhole backend is used instead"
        )
    import os

    p = subprocess.run(
        [sys.executable, "-c", _MUJOCO_SCRIPT],
        capture_output=True,
        text=True,
        env=dict(os.environ, MUJOCO_GL=gl),
        timeout=300,
    )
    assert p.returncode == 0, p.stderr[-2000:]
    frames = json.loads(p.stdout.strip().splitlines()[-1])
    for f in frames:
        assert f["shape"] == [720, 1280]
        assert f["found"] and f["n_tags"] >= 2 and f["n_base"] >= 3, f["reason"]
        assert f["rot_deg"] < 0.5 and f["tr_mm"] < 1.0 and f["reproj"] < 0.3
