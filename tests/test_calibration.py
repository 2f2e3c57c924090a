"""Camera calibration on rendered ChArUco views and rig calibration (pivot/axis, servo phase,
tag offsets) on rendered sweeps with a known truth."""

from __future__ import annotations

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml

from calibration.camera import CharucoSpec, calibrate_camera
from calibration.rig import (
    RigCalibration,
    apply_tag_offsets,
    interpolate_poses,
    load_rig_calibration,
    pivot_calibration,
    refine_tag_offsets,
    save_rig_calibration,
    servo_phase,
)
from mpcmech.errors import CheckFailed, InputError
from rig.camera_model import invert_pose, load_camera_yaml, make_pose, save_camera_yaml
from rig.simulated.camera import (
    RenderOptions,
    VirtualCamera,
    charuco_view_poses,
    example_camera_pose,
    example_intrinsics,
    example_layout,
)
from rig.tracking import JointConstraint, TagSpec, Tracker, pose_errors

OPTS = dict(noise_sigma=3.0, blur_sigma_px=0.8, exposure_jitter=0.05)


def charuco_views(n: int, seed: int = 0, **pose_kw):
    intr = example_intrinsics()
    spec = CharucoSpec()
    cam = VirtualCamera(intr, np.eye(4), [], options=RenderOptions(seed=seed, **OPTS))
    tex = spec.texture()
    poses = charuco_view_poses(intr, spec.size_mm, n, np.random.default_rng(seed), **pose_kw)
    return (
        intr,
        spec,
        [(f"view{i:02d}.png", cam.render_board(tex, spec.size_mm, p)) for i, p in enumerate(poses)],
    )


@pytest.fixture(scope="module")
def views20():
    return charuco_views(20, seed=0)


def test_camera_calibration_recovers_intrinsics(views20):
    truth, spec, views = views20
    cal = calibrate_camera(views, spec)
    k = cal.intrinsics.camera_matrix
    assert abs(k[0, 0] / truth.fx - 1) < 0.005 and abs(k[1, 1] / truth.fy - 1) < 0.005
    assert abs(k[0, 2] - truth.cx) < 2.0 and abs(k[1, 2] - truth.cy) < 2.0
    assert cal.intrinsics.rms_px <= 0.3
    assert all(v.used and v.error_px < 0.3 for v in cal.views)
    assert cal.coverage > 0.9 and not cal.warnings
    assert cal.intrinsics.dist_coeffs[0] == pytest.approx(truth.dist_coeffs[0], abs=0.01)


def test_camera_calibration_rejects_bad_views_with_reasons(views20):
    truth, spec, views = views20
    blank = np.full((720, 1280), 120, np.uint8)
    # a view whose corners were shifted: a moved board, a rolling-shutter glitch …
    good = views[3][1]
    yy, xx = np.mgrid[0:720, 0:1280].astype(np.float32)
    wobble = (xx + 2.5 * np.sin(2 * np.pi * yy / 150)).astype(np.float32)
    shifted = cv2.remap(good, wobble, yy, cv2.INTER_LINEAR)
    bad = views[:12] + [
        ("unreadable.png", None),
        ("blank.png", blank),
        ("small.png", cv2.resize(good, (640, 360))),
        ("glitch.png", shifted),
    ]
    cal = calibrate_camera(bad, spec)
    reasons = {v.name: v.reason for v in cal.views if not v.used}
    assert reasons["unreadable.png"] == "unreadable image"
    assert reasons["blank.png"].startswith("only 0 ChArUco corners")
    assert "differs from 1280x720" in reasons["small.png"]
    assert reasons["glitch.png"].startswith("reprojection outlier")
    assert set(reasons) == {"unreadable.png", "blank.png", "small.png", "glitch.png"}
    assert cal.intrinsics.rms_px <= 0.3


def test_camera_calibration_warns_on_poor_coverage():
    intr = example_intrinsics()
    spec = CharucoSpec()
    cam = VirtualCamera(intr, np.eye(4), [], options=RenderOptions(seed=1, **OPTS))
    tex = spec.texture()
    rng = np.random.default_rng(1)
    views = []
    for i in range(6):  # every view in the middle of the image, far away
        rot = make_pose(np.deg2rad([rng.uniform(-25, 25), rng.uniform(-25, 25), 0]), np.zeros(3))
        pose = make_pose(rot[:3, :3], [0, 0, 700.0]) @ make_pose(np.zeros(3), [-105, -75, 0])
        views.append((f"v{i}", cam.render_board(tex, spec.size_mm, pose)))
    cal = calibrate_camera(views, spec)
    assert cal.warnings and "top-left" in cal.warnings[0] and cal.coverage < 0.5
    with pytest.raises(CheckFailed, match="usable views"):
        calibrate_camera(views[:3], spec)


def test_calibrate_camera_cli(tmp_path, views20):
    truth, spec, views = views20
    for name, img in views[:16]:
        cv2.imwrite(str(tmp_path / name), img)
    (tmp_path / "broken.png").write_bytes(b"\x89PNG garbage")
    p = subprocess.run(
        [
            sys.executable,
            "-c",
            "from mpcmech.cli import main; main()",
            "calibrate",
            "camera",
            *sorted(str(x.name) for x in tmp_path.glob("*.png")),
            "--board",
            "charuco",
            "--squares",
            "7x5",
            "--square-mm",
            "30",
            "--marker-mm",
            "22",
            "--dict",
            "5X5_100",
            "-o",
            "camera.yaml",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    assert "broken.png" in p.stderr and "rejected: unreadable image" in p.stderr
    cam = load_camera_yaml(tmp_path / "camera.yaml")
    assert abs(cam.fx / truth.fx - 1) < 0.005 and cam.rms_px <= 0.3
    data = yaml.safe_load((tmp_path / "camera.yaml").read_text())
    assert data["calibration"]["views_used"] == 16
    assert len(data["calibration"]["views"]) == 17
    p = subprocess.run(
        [
            sys.executable,
            "-c",
            "from mpcmech.cli import main; main()",
            "calibrate",
            "camera",
            "view00.png",
            "--dict",
            "9X9_1",
            "-o",
            "c.yaml",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert p.returncode == 2 and p.stderr.startswith("mpcmech: --dict: unknown dictionary")


# ---------------------------------------------------------------- rig calibration

C_TRUE = np.array([0.8, -0.6, 1.1])  # printed ball centre, off the design's origin
PHI0 = np.deg2rad(37.3)  # servo angle at motion t = 0


def motion_3r(t: float) -> np.ndarray:
    r = make_pose(
        np.deg2rad([12 * np.sin(4 * np.pi * t), 25 * np.sin(2 * np.pi * t), 0]), np.zeros(3)
    )
    return make_pose(np.zeros(3), C_TRUE) @ r @ make_pose(np.zeros(3), -C_TRUE)


def misplaced(tags: list[TagSpec]) -> list[TagSpec]:
    """The printed layout: follower tag 1 sits 0.8 mm off and tilted 1.5°."""
    out = []
    for t in tags:
        p = t.pose @ make_pose(np.deg2rad([1.5, 0, 0]), [0.8, 0, 0]) if t.id == 1 else t.pose
        out.append(TagSpec(t.id, t.size_mm, t.body, p, t.family))
    return out


@pytest.fixture(scope="module")
def sweep_3r():
    intr = example_intrinsics()
    design, meshes = example_layout()
    printed = misplaced(design)
    cam = VirtualCamera(
        intr, example_camera_pose(), printed, meshes, RenderOptions(seed=11, **OPTS)
    )
    n = 40
    t = np.arange(n) / n + 0.004
    truth = np.stack([motion_3r(x) for x in t])
    theta = PHI0 + 2 * np.pi * t
    return intr, design, printed, truth, theta, [cam.render(m) for m in truth]


def test_rig_calibration_3r_tags_pivot_phase(sweep_3r, tmp_path):
    intr, design, printed, truth, theta, images = sweep_3r
    offsets = refine_tag_offsets(images, intr, design)
    assert offsets.rms_after_px < 0.5 * offsets.rms_before_px
    assert offsets.rms_after_px < 0.2
    # compare with the printed layout up to the gauge (a common move of all refined tags)
    ids = sorted(offsets.corrections)
    assert 1 in ids and len(ids) >= 2
    refined = {t.id: t.pose for t in offsets.tags}
    true = {t.id: t.pose for t in printed}
    rel = [invert_pose(refined[ids[0]]) @ refined[i] for i in ids[1:]]  # tag i → tag ids[0]
    rel_true = [invert_pose(true[ids[0]]) @ true[i] for i in ids[1:]]
    for a, b in zip(rel, rel_true, strict=True):
        rot, tr = pose_errors(a, b)
        assert np.rad2deg(rot) < 0.3 and tr < 0.3

    tracker = Tracker(intr, offsets.tags)
    poses = np.stack([tracker.track(im).pose_W for im in images])
    pivot = pivot_calibration(poses, "ball", JointConstraint("ball"))
    assert np.linalg.norm(pivot.joint.center - C_TRUE) < 0.5
    assert pivot.offset_from_design_mm == pytest.approx(np.linalg.norm(C_TRUE), abs=0.5)
    assert pivot.rms_mm < 0.5

    target = np.stack([motion_3r(i / 180) for i in range(180)])
    phase = servo_phase(poses, theta, target)
    err = np.rad2deg(np.angle(np.exp(1j * (phase.offset_rad - PHI0))))
    assert abs(err) < 0.5 and phase.direction == 1

    cal = RigCalibration(pivot=pivot, phase=phase, tag_offsets=offsets)
    path = tmp_path / "rig_calibration.yaml"
    save_rig_calibration(path, cal)
    back = load_rig_calibration(path)
    assert np.allclose(back.joint.center, pivot.joint.center)
    assert back.phase_offset_rad == pytest.approx(phase.offset_rad)
    again = apply_tag_offsets(design, back)
    assert np.allclose({t.id: t.pose for t in again}[1], refined[1])


def test_design_tags_bias_the_pivot_that_refinement_removes(sweep_3r):
    """The tag refinement is what makes the pivot accurate: without it the misplaced tag
    drags the centre by millimetres (so the test above cannot pass by accident)."""
    intr, design, printed, truth, theta, images = sweep_3r
    poses = np.stack([Tracker(intr, design).track(im).pose_W for im in images])
    pivot = pivot_calibration(poses, "ball")
    assert np.linalg.norm(pivot.joint.center - C_TRUE) > 1.0


def test_axis_calibration_1r():
    axis = np.array([np.sin(np.deg2rad(1.0)), 0.0, np.cos(np.deg2rad(1.0))])
    point = np.array([0.7, -0.4, 0.0])
    joint_true = JointConstraint("revolute", point, axis)
    intr = example_intrinsics()
    tags, meshes = example_layout()
    cam = VirtualCamera(
        intr, example_camera_pose(azimuth_deg=-30), tags, meshes, RenderOptions(seed=12, **OPTS)
    )
    truth = [joint_true.pose([np.deg2rad(40 * np.sin(2 * np.pi * k / 16))]) for k in range(16)]
    tracker = Tracker(intr, tags)
    poses = np.stack([tracker.track(cam.render(m)).pose_W for m in truth])
    res = pivot_calibration(poses, "revolute", JointConstraint("revolute"))
    assert np.rad2deg(np.arccos(res.joint.axis @ axis)) < 0.2
    d = res.joint.center - point
    assert np.linalg.norm(d - (d @ axis) * axis) < 0.5  # the fitted axis line passes the truth
    assert res.axis_error_deg == pytest.approx(1.0, abs=0.2)


def test_servo_phase_direction_and_wrap():
    target = np.stack([motion_3r(i / 90) for i in range(90)])
    t = np.linspace(0, 1, 30, endpoint=False)
    phi0 = np.deg2rad(350.0)
    theta = phi0 - 2 * np.pi * t  # servo turning the other way
    res = servo_phase(interpolate_poses(target, t), theta, target)
    assert res.direction == -1
    assert abs(np.rad2deg(np.angle(np.exp(1j * (res.offset_rad - phi0))))) < 0.05
    with pytest.raises(InputError):
        servo_phase(target[:2], np.zeros(2), target)


def test_calibrate_rig_cli(tmp_path, sweep_3r):
    intr, design, printed, truth, theta, images = sweep_3r
    frames = tmp_path / "sweep"
    frames.mkdir()
    for k, im in enumerate(images):
        cv2.imwrite(str(frames / f"{k:04d}.png"), im)
    save_camera_yaml(tmp_path / "camera.yaml", intr)
    target = [motion_3r(i / 180).tolist() for i in range(180)]
    (tmp_path / "mechanism.json").write_text(
        json.dumps(
            {
                "class": "3R",
                "follower_joint": {"type": "ball", "center": [0, 0, 0], "axis": [0, 0, 1]},
                "tags": [t.to_dict() for t in design],
                "samples": {"follower_pose": target},
            }
        )
    )
    with open(tmp_path / "angles.csv", "w") as f:
        f.write("frame,servo_angle_deg\n")
        for k, th in enumerate(theta):
            f.write(f"{k},{np.rad2deg(th):.6f}\n")
    p = subprocess.run(
        [
            sys.executable,
            "-c",
            "from mpcmech.cli import main; main()",
            "calibrate",
            "rig",
            "sweep",
            "--camera",
            "camera.yaml",
            "--mechanism",
            "mechanism.json",
            "--servo-angles",
            "angles.csv",
            "-o",
            "rig_calibration.yaml",
            "--json",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    cal = load_rig_calibration(tmp_path / "rig_calibration.yaml")
    assert np.linalg.norm(cal.joint.center - C_TRUE) < 0.5
    assert abs(np.rad2deg(cal.phase_offset_rad - PHI0)) < 0.5
    # the tracker picks the calibration up
    p = subprocess.run(
        [
            sys.executable,
            "-c",
            "from mpcmech.cli import main; main()",
            "track",
            "sweep",
            "--camera",
            "camera.yaml",
            "--mechanism",
            "mechanism.json",
            "--rig-calibration",
            "rig_calibration.yaml",
            "--joint",
            "-o",
            "poses.csv",
            "--quiet",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
    )
    assert p.returncode == 0, p.stderr
    rows = np.genfromtxt(tmp_path / "poses.csv", delimiter=",", names=True)
    assert rows["found"].all()
    # the calibrated ball centre: joint-constrained translations follow c - R c
    k = 10
    r = truth[k][:3, :3]
    assert np.allclose([rows["x"][k], rows["y"][k], rows["z"][k]], C_TRUE - r @ C_TRUE, atol=0.5)
