"""`mpcmech track` and `mpcmech calibrate camera|rig` (docs/vision.md)."""

from __future__ import annotations

import csv
import json
import re
import sys
from collections.abc import Iterator
from pathlib import Path

import click
import cv2
import numpy as np

from mpcmech.errors import InputError
from rig.camera_model import (
    CameraIntrinsics,
    load_camera_yaml,
    matrix_to_quat_wxyz,
    save_camera_yaml,
)
from rig.tracking import JointConstraint, TagSpec, Tracker, TrackResult, load_mechanism_vision

IMAGE_EXTENSIONS = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp"}
POSES_COLUMNS = ["frame", "found", "qw", "qx", "qy", "qz", "x", "y", "z", "n_tags", "reproj_px"]


def _natural_key(p: Path) -> list:
    return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", p.name)]


def _read_image(path: Path) -> np.ndarray | None:
    """Greyscale image, or None if it cannot be decoded (the caller reports it)."""
    try:
        data = np.fromfile(str(path), dtype=np.uint8)
    except OSError:
        return None
    if data.size == 0:
        return None
    return cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)


def iter_frames(source: str | Path) -> Iterator[tuple[int, str, np.ndarray | None]]:
    """(index, name, greyscale image or None if unreadable) from a folder of images (natural
    order) or a video file."""
    src = Path(source)
    if not src.exists():
        raise InputError(str(src), None, "no such file or folder")
    if src.is_dir():
        files = sorted(
            (p for p in src.iterdir() if p.suffix.lower() in IMAGE_EXTENSIONS), key=_natural_key
        )
        if not files:
            raise InputError(
                str(src),
                None,
                "folder holds no images (" + ", ".join(sorted(IMAGE_EXTENSIONS)) + ")",
            )
        for i, p in enumerate(files):
            yield i, p.name, _read_image(p)
        return
    if src.suffix.lower() in IMAGE_EXTENSIONS:
        yield 0, src.name, _read_image(src)
        return
    cap = cv2.VideoCapture(str(src))
    if not cap.isOpened():
        raise InputError(str(src), None, "cannot open as a video (or image folder)")
    i = 0
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            if frame.ndim == 3:
                frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            yield i, f"{src.name}#{i}", frame
            i += 1
    finally:
        cap.release()
    if i == 0:
        raise InputError(str(src), None, "video has no readable frames")


def pose_row(frame: int, res: TrackResult, joint: bool = False) -> list:
    """One `poses.csv` row; a not-found frame keeps its row with empty pose fields."""
    pose = res.joint_pose_W if joint else res.pose_W
    if not res.found or pose is None:
        return [frame, 0, "", "", "", "", "", "", "", res.n_tags, ""]
    q = matrix_to_quat_wxyz(pose[:3, :3])
    rp = res.joint_reproj_px if joint else res.reproj_px
    return [
        frame,
        1,
        *(f"{v:.8f}" for v in q),
        *(f"{v:.5f}" for v in pose[:3, 3]),
        res.n_tags,
        f"{rp:.4f}",
    ]


def _progress(enabled: bool, text: str) -> None:
    if enabled:
        sys.stderr.write("\r" + text)
        sys.stderr.flush()


def _load_setup(
    camera: str, mechanism: str, rig_calibration: str | None
) -> tuple[CameraIntrinsics, list[TagSpec], JointConstraint | None]:
    cam = load_camera_yaml(camera)
    tags, joint = load_mechanism_vision(mechanism)
    if rig_calibration:
        from calibration.rig import apply_tag_offsets, load_rig_calibration

        cal = load_rig_calibration(rig_calibration)
        tags = apply_tag_offsets(tags, cal)
        joint = cal.joint or joint
    if not any(t.body == "follower" for t in tags):
        raise InputError(mechanism, "tags", "no tag on the follower")
    return cam, tags, joint


@click.command("track")
@click.argument("frames", type=click.Path())
@click.option(
    "--camera", "camera_path", required=True, type=click.Path(), help="camera.yaml (intrinsics)"
)
@click.option(
    "--mechanism",
    "mechanism_path",
    required=True,
    type=click.Path(),
    help="mechanism.json with `tags` (and class/follower_joint for --joint)",
)
@click.option("-o", "--output", required=True, type=click.Path(), help="poses.csv to write")
@click.option(
    "--joint",
    "use_joint",
    is_flag=True,
    help="write the joint-constrained poses to -o instead of the free ones",
)
@click.option(
    "--joint-output",
    type=click.Path(),
    default=None,
    help="also write the joint-constrained poses to this CSV",
)
@click.option(
    "--rig-calibration",
    type=click.Path(),
    default=None,
    help="rig_calibration.yaml: calibrated joint and follower tag offsets",
)
@click.option(
    "--refine",
    type=click.Choice(["edge", "apriltag", "subpix", "none"]),
    default="edge",
    show_default=True,
    help="corner refinement",
)
@click.option("--quiet", is_flag=True, help="no progress or summary on stderr")
@click.option("--json", "as_json", is_flag=True, help="print the summary as JSON on stdout")
def track_command(
    frames: str,
    camera_path: str,
    mechanism_path: str,
    output: str,
    use_joint: bool,
    joint_output: str | None,
    rig_calibration: str | None,
    refine: str,
    quiet: bool,
    as_json: bool,
) -> None:
    """Track the follower pose in W (relative to the support tags) in every frame."""
    cam, tags, joint = _load_setup(camera_path, mechanism_path, rig_calibration)
    if (use_joint or joint_output) and joint is None:
        raise InputError(
            mechanism_path,
            "follower_joint",
            "missing (and no class): cannot apply the joint constraint",
        )
    tracker = Tracker(cam, tags, joint if (use_joint or joint_output) else None, refine=refine)
    show = not quiet and sys.stderr.isatty()
    n = found = 0
    problems: dict[str, int] = {}
    reproj = []
    out_files = [open(output, "w", newline="")]  # noqa: SIM115 - closed below
    if joint_output:
        out_files.append(open(joint_output, "w", newline=""))  # noqa: SIM115
    try:
        writers = [csv.writer(f) for f in out_files]
        for w in writers:
            w.writerow(POSES_COLUMNS)
        for idx, name, img in iter_frames(frames):
            n += 1
            if img is None:
                res = TrackResult(False, reason="unreadable image")
            elif (img.shape[1], img.shape[0]) != cam.image_size:
                res = TrackResult(
                    False,
                    reason=f"image size {img.shape[1]}x{img.shape[0]} is "
                    f"not camera.yaml's {cam.image_size[0]}x{cam.image_size[1]}",
                )
                if n == 1:
                    raise InputError(name, None, res.reason)
            else:
                res = tracker.track(img)
            if res.found:
                found += 1
                reproj.append(res.joint_reproj_px if use_joint else res.reproj_px)
            else:
                problems[res.reason] = problems.get(res.reason, 0) + 1
                if not quiet:
                    _progress(show, "")
                    if res.reason == "unreadable image" or not show:
                        click.echo(f"mpcmech: frame {idx} ({name}): {res.reason}", err=True)
            writers[0].writerow(pose_row(idx, res, use_joint))
            if joint_output:
                writers[1].writerow(pose_row(idx, res, True))
            _progress(show, f"tracking: frame {idx + 1}, found {found}")
    finally:
        for f in out_files:
            f.close()
    _progress(show, "\n")
    summary = {
        "frames": n,
        "found": found,
        "not_found": n - found,
        "reasons": problems,
        "median_reproj_px": float(np.median(reproj)) if reproj else None,
        "output": output,
        "joint_constrained": use_joint,
    }
    if as_json:
        click.echo(json.dumps(summary))
    elif not quiet:
        click.echo(
            f"tracked {found}/{n} frames -> {output}"
            + (f" (median reprojection {summary['median_reproj_px']:.3f} px)" if reproj else ""),
            err=True,
        )


@click.group("calibrate")
def calibrate_group() -> None:
    """Camera intrinsics (ChArUco) and rig calibration (pivot, servo phase, tag offsets)."""


@calibrate_group.command("camera")
@click.argument("images", nargs=-1, required=True, type=click.Path())
@click.option("--board", type=click.Choice(["charuco"]), default="charuco", show_default=True)
@click.option("--squares", default="7x5", show_default=True, help="COLSxROWS of squares")
@click.option("--square-mm", type=float, default=30.0, show_default=True)
@click.option("--marker-mm", type=float, default=22.0, show_default=True)
@click.option("--dict", "dictionary", default="5X5_100", show_default=True)
@click.option("-o", "--output", required=True, type=click.Path(), help="camera.yaml to write")
@click.option("--quiet", is_flag=True)
@click.option("--json", "as_json", is_flag=True)
def calibrate_camera_command(
    images: tuple[str, ...],
    board: str,
    squares: str,
    square_mm: float,
    marker_mm: float,
    dictionary: str,
    output: str,
    quiet: bool,
    as_json: bool,
) -> None:
    """Intrinsics from ChArUco views: per-view errors, rejected views, coverage."""
    from calibration.camera import CharucoSpec, calibrate_camera, parse_squares

    spec = CharucoSpec(parse_squares(squares), square_mm, marker_mm, dictionary)
    paths: list[Path] = []
    for s in images:
        p = Path(s)
        if p.is_dir():
            paths += sorted(
                (q for q in p.iterdir() if q.suffix.lower() in IMAGE_EXTENSIONS), key=_natural_key
            )
        elif p.exists():
            paths.append(p)
        else:
            raise InputError(s, None, "no such file")
    views = [(p.name, _read_image(p)) for p in paths]
    cal = calibrate_camera(views, spec)
    save_camera_yaml(output, cal.intrinsics, {"calibration": cal.summary_dict()})
    if as_json:
        click.echo(json.dumps({"rms_px": cal.intrinsics.rms_px, **cal.summary_dict()}))
    elif not quiet:
        k = cal.intrinsics.camera_matrix
        for v in cal.views:
            state = f"{v.error_px:.3f} px" if v.used else f"rejected: {v.reason}"
            click.echo(f"  {v.name:30s} {v.n_corners:3d} corners  {state}", err=True)
        click.echo(
            f"RMS {cal.intrinsics.rms_px:.3f} px over {sum(v.used for v in cal.views)} "
            f"views; fx {k[0, 0]:.2f} fy {k[1, 1]:.2f} cx {k[0, 2]:.2f} cy {k[1, 2]:.2f}"
            f" -> {output}",
            err=True,
        )
    for w in cal.warnings:
        click.echo(f"mpcmech: warning: {w}", err=True)


def _read_servo_angles(path: str) -> dict[int, float]:
    """frame → servo angle (rad) from a CSV with columns frame, servo_angle_deg."""
    try:
        with open(path, newline="") as f:
            rows = list(csv.DictReader(f))
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, None, f"cannot read ({exc.__class__.__name__})") from None
    if not rows or not {"frame", "servo_angle_deg"} <= set(rows[0]):
        raise InputError(path, None, "needs columns frame, servo_angle_deg")
    out = {}
    for i, r in enumerate(rows):
        try:
            out[int(r["frame"])] = float(np.deg2rad(float(r["servo_angle_deg"])))
        except (TypeError, ValueError):
            raise InputError(
                path, f"row {i + 2}", "frame and servo_angle_deg must be numbers"
            ) from None
    return out


@calibrate_group.command("rig")
@click.argument("frames", type=click.Path())
@click.option("--camera", "camera_path", required=True, type=click.Path())
@click.option("--mechanism", "mechanism_path", required=True, type=click.Path())
@click.option(
    "--servo-angles",
    type=click.Path(),
    default=None,
    help="CSV frame,servo_angle_deg: enables the servo-phase calibration",
)
@click.option(
    "-o", "--output", required=True, type=click.Path(), help="rig_calibration.yaml to write"
)
@click.option("--quiet", is_flag=True)
@click.option("--json", "as_json", is_flag=True)
def calibrate_rig_command(
    frames: str,
    camera_path: str,
    mechanism_path: str,
    servo_angles: str | None,
    output: str,
    quiet: bool,
    as_json: bool,
) -> None:
    """Follower tag offsets, joint pivot/axis and servo phase from one tracked sweep."""
    from calibration.rig import (
        RigCalibration,
        pivot_calibration,
        refine_tag_offsets,
        save_rig_calibration,
        servo_phase,
    )

    cam, tags, joint = _load_setup(camera_path, mechanism_path, None)
    if joint is None:
        raise InputError(mechanism_path, "follower_joint", "missing (and no class)")
    idx, imgs = [], []
    for i, _, img in iter_frames(frames):
        idx.append(i)
        imgs.append(img)
    offsets = refine_tag_offsets(imgs, cam, tags)
    tracker = Tracker(cam, offsets.tags)
    results = [tracker.track(im) for im in imgs]
    ok = [j for j, r in enumerate(results) if r.found]
    poses = np.stack([results[j].pose_W for j in ok]) if ok else np.zeros((0, 4, 4))
    pivot = pivot_calibration(poses, joint.type, joint)
    cal = RigCalibration(
        pivot=pivot,
        tag_offsets=offsets,
        notes={
            "source": {"frames": str(frames), "camera": camera_path, "mechanism": mechanism_path}
        },
    )
    if servo_angles:
        angles = _read_servo_angles(servo_angles)
        mech = json.loads(Path(mechanism_path).read_text())
        try:
            target = np.asarray(mech["samples"]["follower_pose"], float)
        except (KeyError, TypeError, ValueError):
            raise InputError(
                mechanism_path,
                "samples.follower_pose",
                "missing or not N×4×4: needed for the servo phase",
            ) from None
        use = [j for j in ok if idx[j] in angles]
        cal.phase = servo_phase(
            np.stack([results[j].pose_W for j in use]),
            np.array([angles[idx[j]] for j in use]),
            target,
        )
    save_rig_calibration(output, cal)
    summary = {
        "frames": len(imgs),
        "found": len(ok),
        "joint": pivot.to_dict(),
        "tag_offsets_rms_px": [offsets.rms_before_px, offsets.rms_after_px],
        **({"servo_phase": cal.phase.to_dict()} if cal.phase else {}),
    }
    if as_json:
        click.echo(json.dumps(summary))
    elif not quiet:
        click.echo(
            f"tag offsets: reprojection {offsets.rms_before_px:.3f} -> "
            f"{offsets.rms_after_px:.3f} px",
            err=True,
        )
        click.echo(
            f"joint ({pivot.joint.type}): centre {np.round(pivot.joint.center, 3)} mm, "
            f"residual {pivot.rms_mm:.3f} mm",
            err=True,
        )
        if cal.phase:
            click.echo(
                f"servo phase: {np.rad2deg(cal.phase.offset_rad):.3f} deg, residual "
                f"{cal.phase.rms_rotation_deg:.3f} deg",
                err=True,
            )
