"""Tracking on virtual-camera frames: accuracy against the rendered truth, joint constraint,
planar ambiguity, moving camera, and bad input through the `mpcmech track` CLI."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from mpcmech.errors import InputError
from rig.camera_model import make_pose, save_camera_yaml
from rig.simulated.camera import (
    RenderOptions,
    VirtualCamera,
    example_camera_pose,
    example_intrinsics,
    example_layout,
)
from rig.tracking import JointConstraint, TagSpec, Tracker, parse_tags, pose_errors

OPTS = dict(noise_sigma=3.0, blur_sigma_px=0.8, exposure_jitter=0.05)


def motion_3r(t: np.ndarray | float) -> np.ndarray:
    """The brief's 3R motion: rotation vector (12 sin 4πt, 25 sin 2πt, 0) degrees."""
    return make_pose(
        np.deg2rad([12 * np.sin(4 * np.pi * t), 25 * np.sin(2 * np.pi * t), 0]), np.zeros(3)
    )


def run_sweep(
    n: int,
    joint: JointConstraint | None,
    azimuth: float = -45.0,
    seed: int = 1,
    motion=motion_3r,
    **opts,
):
    intr = example_intrinsics()
    tags, meshes = example_layout()
    cam = VirtualCamera(
        intr,
        example_camera_pose(azimuth_deg=azimuth),
        tags,
        meshes,
        RenderOptions(seed=seed, **{**OPTS, **opts}),
    )
    tracker = Tracker(intr, tags, joint)
    truth = np.stack([motion(k / n) for k in range(n)])
    results = [tracker.track(cam.render(m)) for m in truth]
    return truth, results


def test_3r_sweep_accuracy_free_and_joint_constrained():
    truth, res = run_sweep(24, JointConstraint("ball"))
    assert all(r.found for r in res), [r.reason for r in res if not r.found]
    rot, tr = pose_errors(np.stack([r.pose_W for r in res]), truth)
    rot_j, tr_j = pose_errors(np.stack([r.joint_pose_W for r in res]), truth)
    assert np.rad2deg(np.median(rot)) <= 0.5 and np.rad2deg(rot.max()) <= 2.5
    assert np.median(tr) <= 1.0
    # the ball joint removes the translation freedom and sharpens the rotation
    assert np.max(tr_j) < 1e-6
    assert np.median(rot_j) < np.median(rot)
    assert all(r.n_tags >= 1 and r.n_base_tags >= 2 for r in res)
    assert all(r.reproj_px < 0.3 for r in res)


def test_1r_joint_constraint_turns_about_the_axis():
    def motion_1r(t):
        return make_pose(np.array([0, 0, np.deg2rad(40 * np.sin(2 * np.pi * t))]), np.zeros(3))

    truth, res = run_sweep(12, JointConstraint("revolute"), motion=motion_1r, azimuth=-30.0)
    assert all(r.found for r in res)
    rot_j, tr_j = pose_errors(np.stack([r.joint_pose_W for r in res]), truth)
    rot, tr = pose_errors(np.stack([r.pose_W for r in res]), truth)
    assert np.rad2deg(rot_j.max()) < 0.1
    assert np.median(rot_j) < np.median(rot)
    for r in res:  # one angle about +z: the axis stays put
        assert r.joint_q.shape == (1,)
        assert np.allclose(r.joint_pose_W[:3, 2], [0, 0, 1], atol=1e-9)


def test_pose_is_relative_to_the_base_when_the_camera_moves():
    pose = motion_3r(0.2)
    intr = example_intrinsics()
    tags, meshes = example_layout()
    found = []
    for az in (-60.0, -20.0):
        cam = VirtualCamera(
            intr,
            example_camera_pose(azimuth_deg=az, distance_mm=330),
            tags,
            meshes,
            RenderOptions(seed=3, **OPTS),
        )
        r = Tracker(intr, tags).track(cam.render(pose))
        assert r.found
        assert np.allclose(r.camera_pose_W[:3, 3], cam.camera_pose_W[:3, 3], atol=3.0)
        found.append(r.pose_W)
    rot, tr = pose_errors(found[0], found[1])
    assert np.rad2deg(rot) < 0.3 and tr < 0.5


def _single_tag_run(distance_mm: float, elevation_deg: float, trackers: dict) -> dict:
    """Max rotation error and ambiguous-frame count per tracker, one follower tag (the top
    one) seen nearly face-on from far: its two planar PnP solutions nearly tie."""
    intr = example_intrinsics()
    tags, meshes = example_layout()
    one = [t for t in tags if t.body == "support" or t.id == 0]
    cam = VirtualCamera(
        intr,
        example_camera_pose(distance_mm=distance_mm, elevation_deg=elevation_deg),
        one,
        meshes,
        RenderOptions(seed=5, **OPTS),
    )
    made = {name: make(intr, one) for name, make in trackers.items()}
    out = {name: [0.0, 0] for name in trackers}
    for k in range(16):
        m = make_pose(
            np.deg2rad([6 * np.sin(2 * np.pi * k / 16), 4 * np.cos(2 * np.pi * k / 16), 0]),
            np.zeros(3),
        )
        img = cam.render(m)
        for name, tr in made.items():
            if name == "fresh":
                tr.reset()  # no previous frame: each frame on its own
            r = tr.track(img)
            assert r.found and r.n_tags == 1
            out[name][0] = max(out[name][0], float(np.rad2deg(pose_errors(r.pose_W, m)[0])))
            out[name][1] += r.ambiguous
    return out


def test_single_tag_ambiguity_resolved_by_previous_frame():
    res = _single_tag_run(800.0, 88.0, {"prev": Tracker, "fresh": Tracker})
    assert res["prev"][1] >= 5  # the ambiguity really occurs …
    assert res["fresh"][0] > 6.0  # … picking by error alone flips …
    assert res["prev"][0] < 3.0  # … and the previous frame keeps the right branch


def test_single_tag_ambiguity_resolved_by_joint():
    """Starting on the wrong branch, the previous frame keeps it; the ball joint (the follower
    origin must stay at the pivot) picks the right one."""
    res = _single_tag_run(
        700.0,
        85.0,
        {"prev": Tracker, "joint": lambda intr, tags: Tracker(intr, tags, JointConstraint("ball"))},
    )
    assert res["prev"][0] > 10.0
    assert res["joint"][0] < 5.0 and res["joint"][1] >= 5


def test_not_found_reasons():
    intr = example_intrinsics()
    tags, _ = example_layout()
    tracker = Tracker(intr, tags)
    assert tracker.track(None).reason == "no image"
    blank = np.full((720, 1280), 100, np.uint8)
    r = tracker.track(blank)
    assert not r.found and r.reason == "no known tags visible"
    # support only (follower tags removed from the scene)
    cam = VirtualCamera(
        intr,
        example_camera_pose(),
        [t for t in tags if t.body == "support"],
        options=RenderOptions(seed=2, **OPTS),
    )
    r = tracker.track(cam.render(np.eye(4)))
    assert not r.found and r.reason == "no follower tags visible" and r.n_base_tags == 4


def test_parse_tags_rejects_bad_layouts():
    good = {
        "id": 0,
        "family": "tag36h11",
        "size_mm": 20,
        "body": "follower",
        "pose": np.eye(4).tolist(),
    }
    assert parse_tags([good])[0].size_mm == 20
    bad_cases = [
        ({**good, "body": "driver"}, "body"),
        ({**good, "pose": np.eye(3).tolist()}, "pose"),
        ({**good, "pose": (2 * np.eye(4)).tolist()}, "rotation"),
        ({**good, "size_mm": -1}, "size_mm"),
        ({**good, "family": "tag99"}, "family"),
    ]
    for entry, word in bad_cases:
        with pytest.raises(InputError, match=word):
            parse_tags([entry])
    with pytest.raises(InputError, match="duplicate"):
        parse_tags([good, good])


def _write_setup(tmp_path, tags, intr, n_frames=5):
    frames = tmp_path / "frames"
    frames.mkdir()
    _, meshes = example_layout()
    cam = VirtualCamera(intr, example_camera_pose(), tags, meshes, RenderOptions(seed=4, **OPTS))
    truth = [motion_3r(k / n_frames) for k in range(n_frames)]
    for k, m in enumerate(truth):
        cv2.imwrite(str(frames / f"frame{k:03d}.png"), cam.render(m))
    (frames / "frame002.png").write_bytes(b"not a png")  # unreadable in the middle
    cv2.imwrite(str(frames / f"frame{n_frames:03d}.png"), np.full((720, 1280), 90, np.uint8))
    save_camera_yaml(tmp_path / "camera.yaml", intr)
    mech = {
        "class": "3R",
        "follower_joint": {"type": "ball", "center": [0, 0, 0], "axis": [0, 0, 1]},
        "tags": [t.to_dict() for t in tags],
    }
    (tmp_path / "mechanism.json").write_text(json.dumps(mech))
    return truth


def _mpcmech(*args, cwd):
    return subprocess.run(
        [sys.executable, "-c", "from mpcmech.cli import main; main()", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
    )


def test_track_cli_writes_rows_for_every_frame(tmp_path):
    intr = example_intrinsics()
    tags, _ = example_layout()
    truth = _write_setup(tmp_path, tags, intr)
    p = _mpcmech(
        "track",
        "frames",
        "--camera",
        "camera.yaml",
        "--mechanism",
        "mechanism.json",
        "-o",
        "poses.csv",
        "--joint-output",
        "joint.csv",
        cwd=tmp_path,
    )
    assert p.returncode == 0, p.stderr
    assert "frame 2 (frame002.png): unreadable image" in p.stderr
    for name in ("poses.csv", "joint.csv"):
        rows = list(csv.DictReader(open(tmp_path / name)))
        assert list(rows[0]) == [
            "frame",
            "found",
            "qw",
            "qx",
            "qy",
            "qz",
            "x",
            "y",
            "z",
            "n_tags",
            "reproj_px",
        ]
        assert [r["found"] for r in rows] == ["1", "1", "0", "1", "1", "0"]
        for r in rows:
            if r["found"] == "1":
                k = int(r["frame"])
                q = np.array([float(r[c]) for c in ("qw", "qx", "qy", "qz")])
                from scipy.spatial.transform import Rotation

                rot = Rotation.from_quat(q[[1, 2, 3, 0]]).as_matrix()
                ang = np.rad2deg(pose_errors(make_pose(rot, np.zeros(3)), truth[k])[0])
                assert ang < 0.5
                assert np.linalg.norm([float(r[c]) for c in "xyz"]) < 1.0
            else:
                assert r["qw"] == "" and r["n_tags"] == "0"


def test_track_cli_bad_input_is_one_line_exit_2(tmp_path):
    intr = example_intrinsics()
    tags, _ = example_layout()
    _write_setup(tmp_path, tags, intr, n_frames=1)
    (tmp_path / "bad.yaml").write_text(
        "image_size: [1280, 720]\ncamera_matrix: [[1000, 0, 640], [0, 1000, 360]]\n"
        "dist_coeffs: [0, 0, 0, 0, 0]\n"
    )
    (tmp_path / "dist.yaml").write_text(
        "image_size: [1280, 720]\ncamera_matrix: [[1000, 0, 640], [0, 1000, 360], [0, 0, 1]]\n"
        "dist_coeffs: [0, 0, 0]\n"
    )
    (tmp_path / "small.yaml").write_text(
        "image_size: [640, 480]\ncamera_matrix: [[1000, 0, 320], [0, 1000, 240], [0, 0, 1]]\n"
        "dist_coeffs: [0, 0, 0, 0, 0]\n"
    )
    cases = [
        (("--camera", "bad.yaml"), "camera_matrix: must have shape [3, 3], got [2, 3]"),
        (("--camera", "dist.yaml"), "dist_coeffs: must have one of"),
        (("--camera", "missing.yaml"), "cannot read camera file"),
        (("--camera", "small.yaml"), "is not camera.yaml's 640x480"),
    ]
    for args, msg in cases:
        p = _mpcmech(
            "track", "frames", *args, "--mechanism", "mechanism.json", "-o", "p.csv", cwd=tmp_path
        )
        assert p.returncode == 2, (args, p.stderr)
        lines = p.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("mpcmech: ") and msg in lines[0], lines
        assert "Traceback" not in p.stderr
    (tmp_path / "nomech.json").write_text(json.dumps({"class": "3R"}))
    p = _mpcmech(
        "track",
        "frames",
        "--camera",
        "camera.yaml",
        "--mechanism",
        "nomech.json",
        "-o",
        "p.csv",
        cwd=tmp_path,
    )
    assert p.returncode == 2 and "tags: missing" in p.stderr
    p = _mpcmech(
        "track",
        "nowhere",
        "--camera",
        "camera.yaml",
        "--mechanism",
        "mechanism.json",
        "-o",
        "p.csv",
        cwd=tmp_path,
    )
    assert p.returncode == 2 and "no such file or folder" in p.stderr


def test_track_cli_reads_video(tmp_path):
    intr = example_intrinsics()
    tags, meshes = example_layout()
    cam = VirtualCamera(intr, example_camera_pose(), tags, meshes, RenderOptions(seed=6, **OPTS))
    video = tmp_path / "run.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 30, (1280, 720), False)
    if not writer.isOpened():
        pytest.skip("this OpenCV build cannot write MJPG video")
    for k in range(4):
        writer.write(cam.render(motion_3r(k / 4)))
    writer.release()
    save_camera_yaml(tmp_path / "camera.yaml", intr)
    (tmp_path / "m.json").write_text(json.dumps({"tags": [t.to_dict() for t in tags]}))
    p = _mpcmech(
        "track",
        "run.avi",
        "--camera",
        "camera.yaml",
        "--mechanism",
        "m.json",
        "-o",
        "poses.csv",
        "--json",
        cwd=tmp_path,
    )
    assert p.returncode == 0, p.stderr
    summary = json.loads(p.stdout)
    assert summary["frames"] == 4 and summary["found"] == 4


def test_tag_spec_corners_follow_the_documented_frame():
    t = TagSpec(3, 20.0, "follower", make_pose(np.zeros(3), [1, 2, 3]))
    c = t.corners()
    assert np.allclose(c[0], [-9, 12, 3]) and np.allclose(c[1], [11, 12, 3])
    assert np.allclose(c[2], [11, -8, 3]) and np.allclose(c[3], [-9, -8, 3])
