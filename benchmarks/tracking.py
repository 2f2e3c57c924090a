"""Vision benchmark: accuracy at the acceptance size, tracking speed on one core, camera and
rig calibration, and the MuJoCo backend — all on virtual-camera frames with known truth.

    python benchmarks/tracking.py            # acceptance size (a few minutes)
    python benchmarks/tracking.py --quick    # smaller runs

Prints tables; asserts nothing (speed is machine-dependent; the tests check behaviour).
"""

from __future__ import annotations

import os

# one core: set before numpy/OpenCV start their thread pools
for _v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from calibration.camera import CharucoSpec, calibrate_camera  # noqa: E402
from calibration.rig import pivot_calibration, refine_tag_offsets, servo_phase  # noqa: E402
from rig.camera_model import make_pose  # noqa: E402
from rig.simulated.camera import (  # noqa: E402
    RenderOptions,
    VirtualCamera,
    charuco_view_poses,
    example_camera_pose,
    example_intrinsics,
    example_layout,
)
from rig.tracking import JointConstraint, TagSpec, Tracker, pose_errors  # noqa: E402

cv2.setNumThreads(1)
BASE = dict(noise_sigma=3.0, blur_sigma_px=0.8, motion_blur_px=2.0, exposure_jitter=0.05)


def motion_3r(t: float, c: np.ndarray | None = None) -> np.ndarray:
    r = make_pose(
        np.deg2rad([12 * np.sin(4 * np.pi * t), 25 * np.sin(2 * np.pi * t), 0]), np.zeros(3)
    )
    if c is None:
        return r
    return make_pose(np.zeros(3), c) @ r @ make_pose(np.zeros(3), -c)


def motion_1r(t: float) -> np.ndarray:
    return make_pose(np.array([0.0, 0.0, np.deg2rad(60 * np.sin(2 * np.pi * t))]), np.zeros(3))


def sweep(n: int, motion, joint, azimuth: float, seed: int, refine: str = "edge", **opts):
    intr = example_intrinsics()
    tags, meshes = example_layout()
    cam = VirtualCamera(
        intr,
        example_camera_pose(azimuth_deg=azimuth),
        tags,
        meshes,
        RenderOptions(seed=seed, **{**BASE, **opts}),
    )
    tracker = Tracker(intr, tags, joint, refine=refine)
    rows, n_frames, t_track = [], 0, 0.0
    for k in range(n):
        truth = motion(k / n)
        img = cam.capture(truth)
        if img is None:
            continue
        n_frames += 1
        t0 = time.perf_counter()
        r = tracker.track(img)
        t_track += time.perf_counter() - t0
        rows.append((r, truth))
    return rows, n_frames, t_track


def stats(rows, joint: bool) -> dict:
    found = [(r, m) for r, m in rows if r.found]
    if not found:
        return {"found": 0.0}
    est = np.stack([r.joint_pose_W if joint else r.pose_W for r, _ in found])
    rot, tr = pose_errors(est, np.stack([m for _, m in found]))
    rot = np.rad2deg(rot)
    return {
        "found": len(found) / len(rows),
        "rot_med": np.median(rot),
        "rot_max": rot.max(),
        "tr_med": np.median(tr),
        "tr_max": tr.max(),
        "ntags": np.mean([r.n_tags for r, _ in found]),
    }


def line(name: str, s: dict) -> str:
    if s.get("found", 0) == 0:
        return f"  {name:34s} nothing found"
    return (
        f"  {name:34s} found {100 * s['found']:5.1f}%  rot med {s['rot_med']:.3f}° "
        f"max {s['rot_max']:.3f}°  trans med {s['tr_med']:.3f} mm max {s['tr_max']:.3f} mm"
        f"  tags/frame {s['ntags']:.1f}"
    )


def accuracy(n: int) -> None:
    print(
        f"\n== accuracy: 1280x720, noise σ 3, blur 0.8 px + motion blur 2 px, 20 mm follower "
        f"tags at ~0.35 m, {n} frames per camera =="
    )
    for label, motion, joint in (
        ("3R", motion_3r, JointConstraint("ball")),
        ("1R", motion_1r, JointConstraint("revolute")),
    ):
        for az in (-45.0, 20.0, -120.0):
            rows, _, _ = sweep(n, motion, joint, az, seed=int(az) + 200)
            free, con = stats(rows, False), stats(rows, True)
            print(f" {label} camera azimuth {az:+.0f}°")
            print(line("free (bundle PnP)", free))
            print(line(f"joint-constrained ({joint.type})", con))
            if free.get("rot_med") and con.get("rot_med"):
                print(
                    f"  {'joint vs free':34s} rot median x{free['rot_med'] / con['rot_med']:.2f}"
                    f" better, max x{free['rot_max'] / con['rot_max']:.2f}; trans median "
                    f"{free['tr_med']:.3f} -> {con['tr_med']:.3f} mm"
                )


def robustness(n: int) -> None:
    print(f"\n== degraded input (3R, azimuth -45°, {n} frames) ==")
    cases = [
        ("occlusion 30% + drops 5%", dict(occlusion_prob=0.3, drop_prob=0.05)),
        ("blur 1.5 px", dict(blur_sigma_px=1.5)),
        ("blur 2.5 px", dict(blur_sigma_px=2.5)),
        ("noise σ 8", dict(noise_sigma=8.0)),
    ]
    for name, opts in cases:
        rows, nf, _ = sweep(n, motion_3r, JointConstraint("ball"), -45.0, seed=7, **opts)
        print(line(f"{name} ({nf}/{n} delivered)", stats(rows, False)))
        print(line("  + joint", stats(rows, True)))


def refinements(n: int) -> None:
    print(f"\n== corner refinement (3R, azimuth -45°, {n} frames) ==")
    for refine in ("edge", "apriltag", "subpix", "none"):
        rows, nf, t = sweep(n, motion_3r, None, -45.0, seed=9, refine=refine)
        print(line(f"{refine} ({1000 * t / nf:.1f} ms/frame)", stats(rows, False)))


def speed(n: int) -> None:
    print(f"\n== speed: detection + pose on one core, 1280x720, {n} frames ==")
    intr = example_intrinsics()
    tags, meshes = example_layout()
    cam = VirtualCamera(intr, example_camera_pose(), tags, meshes, RenderOptions(seed=3, **BASE))
    imgs = [cam.render(motion_3r(k / n)) for k in range(n)]
    for name, joint in (("free", None), ("free + joint-constrained", JointConstraint("ball"))):
        tracker = Tracker(intr, tags, joint)
        tracker.track(imgs[0])
        t0 = time.perf_counter()
        for im in imgs:
            tracker.track(im)
        dt = (time.perf_counter() - t0) / n
        print(f"  {name:34s} {1000 * dt:6.1f} ms/frame = {1 / dt:6.1f} frames/s")
    tracker = Tracker(intr, tags)
    t0 = time.perf_counter()
    for im in imgs:
        tracker.detector.detectMarkers(im)
    t_det = (time.perf_counter() - t0) / n
    t0 = time.perf_counter()
    for im in imgs:
        tracker.detect(im)
    t_ref = (time.perf_counter() - t0) / n - t_det
    print(
        f"  {'  of which aruco detection':34s} {1000 * t_det:6.1f} ms; edge refinement "
        f"{1000 * t_ref:.1f} ms"
    )
    t0 = time.perf_counter()
    for k in range(min(n, 30)):
        cam.render(motion_3r(k / n))
    print(
        f"  {'virtual camera render':34s} {1000 * (time.perf_counter() - t0) / min(n, 30):6.1f}"
        " ms/frame"
    )


def camera_calibration() -> None:
    print("\n== camera calibration: rendered ChArUco 7x5, 30/22 mm, 5X5_100, noise σ 3 ==")
    truth = example_intrinsics()
    spec = CharucoSpec()
    tex = spec.texture()
    for n in (15, 20, 30):
        for seed in (0, 1, 2):
            cam = VirtualCamera(
                truth,
                np.eye(4),
                [],
                options=RenderOptions(
                    noise_sigma=3.0, blur_sigma_px=0.8, exposure_jitter=0.05, seed=seed
                ),
            )
            poses = charuco_view_poses(truth, spec.size_mm, n, np.random.default_rng(seed))
            views = [(f"v{i}", cam.render_board(tex, spec.size_mm, p)) for i, p in enumerate(poses)]
            t0 = time.perf_counter()
            cal = calibrate_camera(views, spec)
            k = cal.intrinsics.camera_matrix
            print(
                f"  {n:2d} views seed {seed}: RMS {cal.intrinsics.rms_px:.3f} px, fx "
                f"{100 * (k[0, 0] / truth.fx - 1):+.3f}%, "
                f"fy {100 * (k[1, 1] / truth.fy - 1):+.3f}%,"
                f" cx {k[0, 2] - truth.cx:+.2f} px, cy {k[1, 2] - truth.cy:+.2f} px, "
                f"used {sum(v.used for v in cal.views)}, {time.perf_counter() - t0:.1f} s"
            )


def rig_calibration(n: int) -> None:
    print(
        f"\n== rig calibration: 3R sweep of {n} frames, ball centre off by (0.8,-0.6,1.1) mm, "
        "servo phase 37.3°, tag 1 misplaced 0.8 mm / 1.5° =="
    )
    c_true = np.array([0.8, -0.6, 1.1])
    phi0 = np.deg2rad(37.3)
    intr = example_intrinsics()
    design, meshes = example_layout()
    printed = [
        TagSpec(
            t.id,
            t.size_mm,
            t.body,
            t.pose @ make_pose(np.deg2rad([1.5, 0, 0]), [0.8, 0, 0]) if t.id == 1 else t.pose,
            t.family,
        )
        for t in design
    ]
    cam = VirtualCamera(
        intr, example_camera_pose(), printed, meshes, RenderOptions(seed=21, **BASE)
    )
    t = np.arange(n) / n + 0.0037
    truth = [motion_3r(x, c_true) for x in t]
    imgs = [cam.render(m) for m in truth]
    target = np.stack([motion_3r(i / 360, c_true) for i in range(360)])
    for name, tags in (("design tags", design), ("refined tags", None)):
        if tags is None:
            t0 = time.perf_counter()
            off = refine_tag_offsets(imgs, intr, design)
            tags = off.tags
            print(
                f"  tag offsets: reprojection {off.rms_before_px:.3f} -> {off.rms_after_px:.3f}"
                f" px ({time.perf_counter() - t0:.1f} s); corrections "
                + ", ".join(
                    f"{i}: {a:.2f}°/{b:.2f} mm" for i, (a, b) in sorted(off.corrections.items())
                )
            )
        poses = np.stack([Tracker(intr, tags).track(im).pose_W for im in imgs])
        piv = pivot_calibration(poses, "ball", JointConstraint("ball"))
        ph = servo_phase(poses, phi0 + 2 * np.pi * t, target)
        dphi = np.rad2deg(np.angle(np.exp(1j * (ph.offset_rad - phi0))))
        print(
            f"  {name:13s} pivot error {np.linalg.norm(piv.joint.center - c_true):.3f} mm "
            f"(fit residual {piv.rms_mm:.3f} mm); servo phase error {dphi:+.3f}°"
        )
    # 1R axis
    axis = np.array([np.sin(np.deg2rad(1.0)), 0.0, np.cos(np.deg2rad(1.0))])
    jt = JointConstraint("revolute", np.array([0.7, -0.4, 0.0]), axis)
    cam = VirtualCamera(
        intr, example_camera_pose(azimuth_deg=-30), design, meshes, RenderOptions(seed=22, **BASE)
    )
    tracker = Tracker(intr, design)
    poses = np.stack(
        [
            tracker.track(cam.render(jt.pose([np.deg2rad(60 * np.sin(2 * np.pi * k / n))]))).pose_W
            for k in range(n)
        ]
    )
    res = pivot_calibration(poses, "revolute", JointConstraint("revolute"))
    d = res.joint.center - jt.center
    print(
        f"  1R axis: direction error {np.rad2deg(np.arccos(res.joint.axis @ axis)):.3f}°, "
        f"line offset {np.linalg.norm(d - (d @ axis) * axis):.3f} mm"
    )


def mujoco_backend(n: int) -> None:
    from rig.simulated import render_mujoco

    print(f"\n== MuJoCo backend ({n} frames, 3R, azimuth -45°) ==")
    gl = render_mujoco.gl_backend()
    if gl is None:
        print("  skipped: no EGL/OSMesa offscreen context")
        return
    intr = example_intrinsics()
    tags, _ = example_layout()
    cam = render_mujoco.MujocoCamera(
        intr, example_camera_pose(), tags, options=RenderOptions(seed=4, **BASE)
    )
    tracker = Tracker(intr, tags, JointConstraint("ball"))
    rows = []
    t0 = time.perf_counter()
    for k in range(n):
        m = motion_3r(k / n)
        rows.append((tracker.track(cam.render(m)), m))
    print(f"  GL backend {gl}, {1000 * (time.perf_counter() - t0) / n:.0f} ms/frame incl. tracking")
    print(line("free", stats(rows, False)))
    print(line("joint-constrained", stats(rows, True)))
    cam.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--frames", type=int, default=None)
    a = ap.parse_args()
    n = a.frames or (60 if a.quick else 360)
    accuracy(n)
    robustness(max(n // 3, 20))
    refinements(max(n // 12, 10))
    speed(min(n, 120))
    camera_calibration()
    rig_calibration(min(n, 120) if not a.quick else 40)
    mujoco_backend(12 if not a.quick else 4)


if __name__ == "__main__":
    main()
