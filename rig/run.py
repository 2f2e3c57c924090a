"""Hardware-in-the-loop validation run (`mpcmech rig run`), real or simulated rig.

Sequence: check servo and camera → (rig calibration sweeps if none is saved) → home →
N periods forward (and back) → torque off → track the frames → report. Servo states (every
sync read) and camera frames stream into `OUT/rig/log/` (rig/log.py) on one clock,
`time.monotonic()`. The servo loop runs in the main thread inside `ServoBus.guard()`, so
every fault (jam, hardware error, lost bus, lost camera, Ctrl-C, SIGTERM) turns torque off
first; then the log is closed as incomplete with the reason, the frames taken so far are
tracked and the partial report is written, and the run ends with `AbortedSafely` (exit 4).

The camera runs in its own thread and hands (timestamp, image) pairs to a recorder whose
writer thread saves them as PNG files; the images are tracked after the motion, so tracking
cost never slows the control loop.

Simulated rig (`sim=True`): a `VirtualBus` on a pty (the same dynamixel_sdk path as a real
servo), the kinematic plant (rig/simulated/plant.py) as the servo's load, and a
`VirtualCamera` rendering the follower the plant places. The virtual camera stamps a frame
`latency_s` after its exposure, like a camera driver's buffer timestamp; the run does not
know that value and measures it in the calibration.
"""

from __future__ import annotations

import contextlib
import math
import queue
import random
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from mpcmech.errors import AbortedSafely, InputError
from rig.log import RunLog
from rig.report import CALIBRATION_PHASES, Thresholds, Timing, build_report, fit_timing
from rig.servo import JamDetector, ServoBus, ServoError

Progress = Callable[[str], None]


# The servo's own bus watchdog: it stops the motor when no packet came for this long. Half
# a second still stops a 30 rpm driver within a quarter turn if the host dies, and does not
# trip when a loaded 2-core machine (or a USB hub) delays one control cycle.
SERVO_WATCHDOG_S = 0.5
SIM_SERVO_WATCHDOG_S = 1.0  # the virtual bus shares this process's CPU and GIL
SIM_RETRIES = 10
STALL_S = 1.5  # commanded to turn, but the servo angle has not changed for this long


# The virtual bus of the latest --sim run in this process (stopped after the run): lets a
# test look at the simulated servo afterwards, e.g. that its torque really is off.
last_virtual_bus: Any = None


class ServoStalled(ServoError):
    """The servo stopped turning although commanded (jam it did not report, or tripped
    bus watchdog)."""


class CameraLost(ServoError):
    """No frame from the camera for too long (the guard turns torque off)."""


# ---------------------------------------------------------------- options


@dataclass
class SimOptions:
    backlash_deg: float = 0.0
    compliance_deg_per_nm: float = 0.0
    friction_nm: float = 0.05
    phase_offset_deg: float = 25.0
    camera_latency_s: float = 0.04
    faults: list[str] = field(default_factory=list)
    seed: int = 0
    noise_sigma: float = 2.0


@dataclass
class RunOptions:
    out: Path
    port: str | None = None
    camera: str | None = None
    camera_calib: Path | None = None
    rpm: float = 30.0
    periods: float = 1.0
    direction: str = "forward"  # forward | both
    sim: bool = False
    sim_options: SimOptions = field(default_factory=SimOptions)
    servo_id: int = 1
    baud: int = 57600
    fps: float = 15.0
    current_limit_a: float = 1.0
    following_error_deg: float = 20.0
    servo_rate_hz: float = 100.0
    camera_timeout_s: float = 1.0
    recalibrate: bool = False
    thresholds: Thresholds = field(default_factory=Thresholds)
    progress: Progress | None = None


def _say(opts: RunOptions, msg: str) -> None:
    if opts.progress is not None:
        opts.progress(msg)


# ---------------------------------------------------------------- sim faults


@dataclass
class RigFaults:
    """`--fault` values of a simulated run. Timed faults count from the start of the
    measured run (phase `forward`): bus-lost=1.5s, overload=1.5s, jam=1.5s, camera-lost=1.5s;
    rates: camera-drop=0.05; the rest (drop=, corrupt=, latency=, seed=) go to the virtual
    bus's FaultConfig."""

    bus_lost_s: float | None = None
    overload_s: float | None = None
    jam_s: float | None = None
    camera_lost_s: float | None = None
    camera_drop: float = 0.0
    bus: list[str] = field(default_factory=list)

    @classmethod
    def parse(cls, specs: list[str]) -> RigFaults:
        from rig.simulated.servo_bus import _parse_seconds

        f = cls()
        for spec in specs:
            name, _, value = spec.partition("=")
            name = name.strip().lower()
            if not value:
                raise InputError("--fault", spec, "expected NAME=VALUE")
            try:
                if name in ("bus-lost", "disconnect"):
                    f.bus_lost_s = _parse_seconds(value, spec)
                elif name == "overload":
                    f.overload_s = _parse_seconds(value, spec)
                elif name == "jam":
                    f.jam_s = _parse_seconds(value, spec)
                elif name == "camera-lost":
                    f.camera_lost_s = _parse_seconds(value, spec)
                elif name == "camera-drop":
                    f.camera_drop = float(value)
                    if not 0 <= f.camera_drop <= 1:
                        raise ValueError("rate must be in [0, 1]")
                elif name in ("drop", "corrupt", "latency", "seed"):
                    f.bus.append(spec)
                else:
                    raise ValueError(
                        "unknown fault (bus-lost, overload, jam, camera-lost, "
                        "camera-drop, drop, corrupt, latency, seed)"
                    )
            except ValueError as exc:
                raise InputError("--fault", spec, str(exc)) from None
        return f


# ---------------------------------------------------------------- camera sources


class FrameSink:
    """What a camera source delivers to (the recorder)."""

    recording: bool

    def deliver(
        self, stamp: float, image: np.ndarray | None, truth: tuple[np.ndarray, float] | None = None
    ) -> None: ...


def _render_main(
    conn: Any, intr: Any, camera_pose: np.ndarray, tags: list, meshes: Any, options: Any
) -> None:
    from rig.simulated.camera import VirtualCamera

    cam = VirtualCamera(intr, camera_pose, tags, meshes=meshes, options=options)
    while True:
        try:
            m2 = conn.recv()
        except (EOFError, OSError):
            return
        if m2 is None:
            return
        conn.send(cam.render(m2))


class RenderProcess:
    """The virtual camera's renderer in a child process: rendering a 1280×720 frame is
    ~40 ms of CPU that would otherwise hold this process's GIL against the servo loop and
    the virtual bus thread (the loop then misses the servo's bus watchdog)."""

    def __init__(
        self, intr: Any, camera_pose: np.ndarray, tags: list, meshes: Any, options: Any
    ) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")  # no fork of a process with threads
        self.intrinsics = intr
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_render_main,
            name="virtual-camera-render",
            args=(child, intr, camera_pose, tags, meshes, options),
            daemon=True,
        )
        self._proc.start()
        child.close()

    def render(self, m2: np.ndarray) -> np.ndarray:
        self._conn.send(np.asarray(m2, float))
        return self._conn.recv()

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self._conn.send(None)
        self._proc.join(timeout=5.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=2.0)
        self._conn.close()


class VirtualCameraSource:
    """Renders the plant's follower at `fps`; timestamps `latency_s` after exposure."""

    def __init__(
        self,
        plant: Any,
        camera: Any,
        fps: float,
        latency_s: float,
        drop_rate: float = 0.0,
        seed: int = 0,
    ) -> None:
        self.plant, self.camera = plant, camera
        self.period = 1.0 / fps
        self.latency_s = latency_s
        self.drop_rate = drop_rate
        self.lost_from: float | None = None  # monotonic time from which every frame is lost
        self._rng = random.Random(seed)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None
        self.name = "virtual camera"

    def open(self) -> tuple[int, int]:
        """Render one frame of the follower where it is now: checks the camera (and has the
        render process ready before the first phase)."""
        _, m2, _ = self.plant.sample()
        img = self.camera.render(m2)
        return img.shape[1], img.shape[0]

    def start(self, sink: FrameSink) -> None:
        self._thread = threading.Thread(
            target=self._run, args=(sink,), name="virtual-camera", daemon=True
        )
        self._thread.start()

    def _run(self, sink: FrameSink) -> None:
        nxt = time.monotonic()
        try:
            while not self._stop.is_set():
                delay = nxt - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    break
                nxt = max(nxt + self.period, time.monotonic() - self.period)
                if not sink.recording:
                    continue
                t_exp, m2, phi = self.plant.sample()
                lost = self.lost_from is not None and t_exp >= self.lost_from
                dropped = lost or (self.drop_rate > 0 and self._rng.random() < self.drop_rate)
                img = None if dropped else self.camera.render(m2)
                stamp = t_exp + self.latency_s
                wait = stamp - time.monotonic()
                if wait > 0 and self._stop.wait(wait):
                    break
                sink.deliver(stamp, img, (m2, phi))
        except Exception as exc:  # the control loop sees it as a lost camera
            self.error = f"virtual camera failed: {exc}"

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._thread = None
        close = getattr(self.camera, "close", None)
        if close is not None:
            close()


class OpenCVCameraSource:
    """A camera device (index or /dev/videoN) or a video file read by OpenCV; the host
    clock at the frame's arrival is its timestamp (the latency is calibrated)."""

    def __init__(self, device: str, fps: float | None = None) -> None:
        self.device = device
        self.fps = fps
        self._cap: Any = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.error: str | None = None
        self.name = f"camera {device}"
        self._is_file = Path(device).is_file()

    def open(self) -> tuple[int, int]:
        import cv2

        dev: int | str = int(self.device) if self.device.isdigit() else self.device
        cap = cv2.VideoCapture(dev)
        if not cap.isOpened():
            raise InputError(self.device, None, "cannot open camera or video")
        if self.fps and not self._is_file:
            cap.set(cv2.CAP_PROP_FPS, self.fps)
        ok, img = cap.read()
        if not ok or img is None:
            cap.release()
            raise InputError(self.device, None, "camera gives no frames")
        self._cap = cap
        return img.shape[1], img.shape[0]

    def start(self, sink: FrameSink) -> None:
        self._thread = threading.Thread(target=self._run, args=(sink,), name="camera", daemon=True)
        self._thread.start()

    def _run(self, sink: FrameSink) -> None:
        import cv2

        period = 0.0
        if self._is_file:
            period = 1.0 / (self._cap.get(cv2.CAP_PROP_FPS) or self.fps or 15.0)
        fails = 0
        nxt = time.monotonic()
        while not self._stop.is_set():
            if period:
                nxt += period
                self._stop.wait(max(0.0, nxt - time.monotonic()))
            ok, img = self._cap.read()
            stamp = time.monotonic()
            if not ok or img is None:
                fails += 1
                if sink.recording:
                    sink.deliver(stamp, None)
                if fails > 30 or self._is_file:
                    self.error = "camera stopped delivering frames" + (
                        " (end of video)" if self._is_file else ""
                    )
                    return
                continue
            fails = 0
            if sink.recording:
                if img.ndim == 3:
                    img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
                sink.deliver(stamp, img)

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._thread = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class FrameRecorder(FrameSink):
    """Numbers frames, saves images (PNG, write-then-rename) and their rows in order."""

    def __init__(self, log: RunLog, timeout_s: float) -> None:
        self.log = log
        self.timeout_s = timeout_s
        self.recording = False
        self.phase = "idle"
        self.count = 0
        self.dropped = 0
        self.last_image = time.monotonic()
        self.since = time.monotonic()
        self.source: Any = None
        self._q: queue.Queue[Any] = queue.Queue()
        self._lock = threading.Lock()
        self._thread = threading.Thread(target=self._write, name="frame-writer", daemon=True)
        self._thread.start()

    def start_phase(self, phase: str) -> None:
        with self._lock:
            self.phase = phase
            self.since = time.monotonic()
            self.recording = True

    def pause(self) -> None:
        with self._lock:
            self.recording = False
            self.phase = "idle"

    def deliver(
        self, stamp: float, image: np.ndarray | None, truth: tuple[np.ndarray, float] | None = None
    ) -> None:
        with self._lock:
            if not self.recording:
                return
            idx, phase = self.count, self.phase
            self.count += 1
            if image is None:
                self.dropped += 1
            else:
                self.last_image = time.monotonic()
        self._q.put((idx, phase, stamp, image, truth))

    def check(self) -> None:
        """Raise CameraLost if the source failed or no image came for `timeout_s`."""
        src = self.source
        if src is not None and src.error:
            raise CameraLost(f"lost camera: {src.error}")
        if self.recording:
            now = time.monotonic()
            quiet = now - max(self.last_image, self.since)
            if quiet > self.timeout_s:
                raise CameraLost(
                    f"lost camera: no frame for {quiet:.1f} s ({self.dropped} frames dropped)"
                )

    def _write(self) -> None:
        import cv2

        from rig.camera_model import matrix_to_quat_wxyz

        while True:
            item = self._q.get()
            try:
                if item is None:
                    return
                idx, phase, stamp, img, truth = item
                name = ""
                if img is not None:
                    name = f"frames/{idx:06d}.png"
                    tmp = self.log.dir / f"frames/.{idx:06d}.tmp.png"
                    cv2.imwrite(str(tmp), img, [cv2.IMWRITE_PNG_COMPRESSION, 1])
                    tmp.rename(self.log.dir / name)
                tv: list[Any] = [None] * 8
                if truth is not None:
                    m2, phi = truth
                    tv = [*matrix_to_quat_wxyz(m2[:3, :3]), *m2[:3, 3], phi]
                self.log.frames.append((idx, phase, stamp, name, img is None, *tv))
            except Exception:  # noqa: BLE001 - a failed write must not stop the writer
                pass
            finally:
                self._q.task_done()

    def drain(self) -> None:
        self._q.join()

    def close(self) -> None:
        self._q.put(None)
        self._thread.join(timeout=10.0)


# ---------------------------------------------------------------- calibration file


def calibration_path(out: Path) -> Path:
    return out / "rig" / "rig_calibration.yaml"


def load_timing(path: Path) -> Timing | None:
    """The phase/latency part of a saved rig calibration (None without a servo phase)."""
    from calibration.rig import load_rig_calibration

    if not path.exists():
        return None
    cal = load_rig_calibration(path)
    if cal.phase is None:
        return None
    notes = yaml.safe_load(path.read_text()) or {}
    lat = notes.get("camera_latency_s")
    if lat is None:
        raise InputError(
            str(path),
            "camera_latency_s",
            "missing: recalibrate with `mpcmech rig run --recalibrate`",
        )
    return Timing(
        cal.phase.offset_rad,
        cal.phase.direction,
        float(lat),
        float(notes.get("backlash_deg", 0.0)),
        cal.phase.rms_rotation_deg,
        cal.phase.rms_translation_mm,
        cal.phase.n_frames,
    )


def save_timing(path: Path, timing: Timing, pivot: Any, rpm: float) -> None:
    from calibration.rig import PhaseResult, RigCalibration, save_rig_calibration

    phase = PhaseResult(
        timing.phase_offset_rad,
        timing.direction,
        timing.rms_rotation_deg,
        timing.rms_translation_mm,
        timing.n_frames,
    )
    cal = RigCalibration(
        pivot=pivot,
        phase=phase,
        notes={
            "camera_latency_s": float(timing.latency_s),
            "backlash_deg": float(timing.backlash_deg),
            "calibration_rpm": float(rpm),
            "made_by": "mpcmech rig run (calibration sweeps)",
        },
    )
    save_rig_calibration(path, cal)


def timing_from_log(log_events: list[dict[str, Any]]) -> Timing | None:
    """The calibration the run used, as recorded in its event log."""
    cal = [e for e in log_events if e.get("event") == "calibration"]
    if not cal:
        return None
    c = cal[-1]
    return Timing(
        math.radians(c["phase_offset_deg"]),
        int(c["direction"]),
        float(c["camera_latency_ms"]) / 1000.0,
        float(c.get("backlash_deg", 0.0)),
    )


# ---------------------------------------------------------------- the run


def _read_mechanism(out: Path) -> tuple[dict[str, Any], list[Any], Any]:
    from rig.tracking import JointConstraint, parse_tags
    from synth.mechanism_io import load_mechanism

    path = out / "mechanism.json"
    mech = load_mechanism(path)
    if not mech.get("tags"):
        raise InputError(
            str(path),
            "tags",
            "missing: the tag layout comes from the geometry stage, run mpcmech geometry first",
        )
    tags = parse_tags(mech["tags"], str(path))
    if not any(t.body == "follower" for t in tags) or not any(t.body == "support" for t in tags):
        raise InputError(str(path), "tags", "needs tags on both the follower and the support")
    return mech, tags, JointConstraint.from_mechanism(mech, str(path))


@dataclass
class _Rig:
    bus: ServoBus
    servo: Any
    source: Any
    recorder: FrameRecorder
    log: RunLog
    jam: JamDetector
    vbus: Any = None
    plant: Any = None
    faults: RigFaults | None = None
    timers: list[threading.Timer] = field(default_factory=list)


def run_rig(opts: RunOptions) -> dict[str, Any]:
    """The whole run; returns the summary. Raises AbortedSafely (after torque off and the
    partial report) on a fault, InputError on bad input."""
    from rig.camera_model import load_camera_yaml

    out = Path(opts.out)
    mech, tags, joint = _read_mechanism(out)
    if opts.direction not in ("forward", "both"):
        raise InputError("--direction", None, "must be forward or both")
    if not opts.rpm > 0 or not opts.periods > 0:
        raise InputError("--rpm/--periods", None, "must be positive")
    rig_dir = out / "rig"
    log_dir = rig_dir / "log"
    if log_dir.exists():
        # A new run starts a new log: the old one is kept beside it, never overwritten.
        stamp = time.strftime("%Y%m%d-%H%M%S")
        log_dir.rename(rig_dir / f"log-{stamp}")
        for f in ("summary.json", "report.html"):
            with contextlib.suppress(FileNotFoundError):
                (rig_dir / f).unlink()
    rig_dir.mkdir(parents=True, exist_ok=True)

    if opts.sim:
        from rig.simulated.camera import example_intrinsics

        intr = load_camera_yaml(opts.camera_calib) if opts.camera_calib else example_intrinsics()
    else:
        if not opts.port:
            raise InputError("--port", None, "needed (or --sim)")
        if not opts.camera:
            raise InputError("--camera", None, "needed (or --sim)")
        if not opts.camera_calib:
            raise InputError(
                "--camera-calib", None, "needed with a real camera (mpcmech calibrate camera)"
            )
        intr = load_camera_yaml(opts.camera_calib)
    cal_file = calibration_path(out)
    timing = None if opts.recalibrate else load_timing(cal_file)
    faults = RigFaults.parse(opts.sim_options.faults) if opts.sim else None
    if not opts.sim and opts.sim_options.faults:
        raise InputError("--fault", None, "faults can only be injected with --sim")

    log = RunLog(log_dir)
    jam_a = 0.95 * opts.current_limit_a
    log.event(
        "start",
        mechanism=str(out / "mechanism.json"),
        sim=opts.sim,
        rpm=opts.rpm,
        periods=opts.periods,
        direction=opts.direction,
        fps=opts.fps,
        port=opts.port,
        camera=opts.camera,
        servo_id=opts.servo_id,
        camera_calib=str(opts.camera_calib.resolve()) if opts.camera_calib else None,
        jam_current_a=jam_a,
        current_limit_a=opts.current_limit_a,
        clock="time.monotonic",
        sim_options=(opts.sim_options.__dict__ if opts.sim else None),
        thresholds=opts.thresholds.to_dict(),
    )
    recorder = FrameRecorder(log, opts.camera_timeout_s)
    switch = sys.getswitchinterval()
    if opts.sim:
        # Hand the GIL over more often (default 5 ms): the virtual bus thread must answer
        # within the SDK's packet timeout while the main thread and the recorder also run.
        sys.setswitchinterval(0.001)
    vbus = plant = None
    aborted: AbortedSafely | None = None
    interrupted = False
    error: BaseException | None = None
    try:
        if opts.sim:
            vbus, plant, source = _start_sim(opts, mech, tags, intr, faults)
            port = vbus.port
        else:
            source = OpenCVCameraSource(opts.camera, opts.fps)
            port = opts.port
        recorder.source = source  # from here on the finally below stops it
        _say(opts, f"checking {source.name}")
        size = source.open()
        if tuple(size) != tuple(intr.image_size):
            raise InputError(
                str(opts.camera_calib or "camera"),
                "image_size",
                f"camera gives {size[0]}x{size[1]}, calibration is "
                f"{intr.image_size[0]}x{intr.image_size[1]}",
            )
        source.start(recorder)
        _say(opts, f"checking servo {opts.servo_id} on {port}")
        # The virtual bus answers from a thread of this process: on a loaded machine it can
        # be starved for a few timeouts, which a real servo never is. More retries there.
        with ServoBus(port, opts.baud, retries=SIM_RETRIES if opts.sim else 3) as bus:
            servo = bus.servo(opts.servo_id)
            log.event("servo", model=servo.model.name, id=servo.id)
            from rig import dxl_table as T

            vmax = T.velocity_units_to_rad_s(bus.read_int(servo.id, T.ADDR_VELOCITY_LIMIT, 4))
            if opts.rpm * 2 * math.pi / 60 > vmax:
                raise InputError(
                    "--rpm",
                    None,
                    f"{opts.rpm:g} rpm is above the servo's "
                    f"velocity limit ({vmax * 60 / (2 * math.pi):.1f} rpm)",
                )
            jam = JamDetector(
                current_a=jam_a if servo.has_current_sensing else None,
                load_fraction=None if servo.has_current_sensing else 0.9,
                following_error_rad=math.radians(opts.following_error_deg),
                window_s=0.1,
            )
            rig = _Rig(bus, servo, source, recorder, log, jam, vbus, plant, faults)
            try:
                if timing is None:
                    timing = _calibrate(opts, rig, mech, tags, joint, intr, cal_file)
                log.event(
                    "calibration",
                    phase_offset_deg=math.degrees(timing.phase_offset_rad),
                    direction=timing.direction,
                    camera_latency_ms=1000 * timing.latency_s,
                    backlash_deg=timing.backlash_deg,
                    source=str(cal_file),
                )
                _measure(opts, rig, timing)
            except AbortedSafely as exc:
                aborted = exc
            finally:
                for t in rig.timers:
                    t.cancel()
    except AbortedSafely as exc:
        aborted = exc
    except KeyboardInterrupt:
        # Outside the guard (setup or tracking): the bus context has turned torque off.
        interrupted = True
        aborted = AbortedSafely("interrupted (Ctrl-C) outside the motion; torque off")
    except BaseException as exc:
        error = exc
        raise
    finally:
        with contextlib.suppress(Exception):
            recorder.pause()
        src = recorder.source
        if src is not None:
            src.stop()
        recorder.drain()
        recorder.close()
        if vbus is not None:
            vbus.stop()
        sys.setswitchinterval(switch)
        if aborted is not None:
            log.event("aborted", reason=str(aborted))
        elif error is not None:
            log.event("aborted", reason=f"error: {error}")
        else:
            # The motion finished and every sample is on disk; tracking is derived data.
            log.event("complete")
        log.close()
    if aborted is not None and interrupted:
        raise aborted
    _say(opts, "tracking the frames")
    summary = report_from_log(
        out,
        mech=mech,
        tags=tags,
        joint=joint,
        intr=intr,
        timing=timing,
        thresholds=opts.thresholds,
        progress=opts.progress,
    )
    if aborted is not None:
        raise AbortedSafely(f"{aborted}; partial report in {out / 'rig' / 'report.html'}")
    return summary


def _start_sim(
    opts: RunOptions, mech: dict, tags: list, intr: Any, faults: RigFaults | None
) -> tuple[Any, Any, VirtualCameraSource]:
    from rig.simulated.camera import RenderOptions, example_camera_pose
    from rig.simulated.plant import KinematicPlant, PlantConfig
    from rig.simulated.servo_bus import FaultConfig, VirtualBus

    so = opts.sim_options
    fc = FaultConfig.parse(faults.bus) if faults and faults.bus else FaultConfig()
    vbus = VirtualBus(ids=[opts.servo_id], faults=fc).start()
    global last_virtual_bus
    last_virtual_bus = vbus
    plant = KinematicPlant(
        mech,
        PlantConfig(so.backlash_deg, so.compliance_deg_per_nm, so.friction_nm, so.phase_offset_deg),
    )
    plant.attach(vbus, opts.servo_id)
    # Follower hull from the tag layout: a grey box under the follower tags, so it hides
    # support tags behind it as the printed part would.
    meshes = _follower_hull(tags)
    cam = RenderProcess(
        intr,
        example_camera_pose(),
        tags,
        meshes,
        RenderOptions(noise_sigma=so.noise_sigma, seed=so.seed),
    )
    source = VirtualCameraSource(
        plant, cam, opts.fps, so.camera_latency_s, faults.camera_drop if faults else 0.0, so.seed
    )
    return vbus, plant, source


def _follower_hull(tags: list) -> dict[str, list[np.ndarray]] | None:
    from rig.simulated.camera import box_faces

    pts = np.concatenate([t.corners() for t in tags if t.body == "follower"])
    lo, hi = pts.min(0), pts.max(0)
    size = hi - lo
    if np.any(size < 1.0):
        return None
    # Slightly inside the tag planes so the tags are painted on top of it.
    return {"follower": box_faces(0.5 * (lo + hi), 0.98 * size)}


def _on_state(rig: _Rig, moving: bool = False) -> Callable[[Any], None]:
    last = {"pos": None, "since": None}

    def cb(st: Any) -> None:
        rig.log.servo_state(st)
        rig.recorder.check()
        if not moving:
            return
        if last["pos"] is None or abs(st.position_rad - last["pos"]) > 0.01:
            last["pos"], last["since"] = st.position_rad, st.time
        elif st.time - last["since"] > STALL_S:
            raise ServoStalled(
                f"servo {st.id} stopped turning at driver angle "
                f"{math.degrees(st.position_rad):.1f}° for {STALL_S:.1f} s "
                "although commanded (blocked, or its bus watchdog tripped)"
            )

    return cb


def _sweep(opts: RunOptions, rig: _Rig, phase: str, rad_s: float, until: float) -> None:
    """One guarded motion in velocity mode, logged and recorded as `phase`."""
    rig.log.set_phase(phase, velocity_rad_s=rad_s, until_rad=until)
    # A sample before the camera starts: every frame of the phase lies inside its servo log.
    rig.log.servo_state(rig.servo.read_state())
    rig.recorder.start_phase(phase)
    rig.servo.run_velocity(
        rad_s,
        until_rad=until,
        jam=rig.jam,
        on_state=_on_state(rig, moving=True),
        period_s=1.0 / opts.servo_rate_hz,
    )
    # let the last frames of the phase arrive (their exposure is before the stop)
    end = time.monotonic() + 0.15
    while time.monotonic() < end:
        rig.log.servo_state(rig.servo.read_state())
        time.sleep(1.0 / opts.servo_rate_hz)
    rig.recorder.pause()


def _host_wd(opts: RunOptions) -> float:
    # Host-side watchdog over the control loop: 1 s on a real rig; 2 s on --sim, where up to
    # SIM_RETRIES timeouts of a starved in-process bus are allowed before a read fails.
    return 2.0 if opts.sim else 1.0


def _watchdog_s(opts: RunOptions) -> float:
    return SIM_SERVO_WATCHDOG_S if opts.sim else SERVO_WATCHDOG_S


def _configure_velocity(opts: RunOptions, rig: _Rig) -> None:
    rig.servo.configure(
        mode="velocity",
        profile_acceleration_rad_s2=_accel(opts),
        current_limit_a=opts.current_limit_a,
    )


def _accel(opts: RunOptions) -> float:
    # Reach speed within ~30° of driver angle: ω²/(2a) = π/6.
    w = opts.rpm * 2 * math.pi / 60
    return max(1.0, w * w / (2 * math.pi / 6))


def _home(opts: RunOptions, rig: _Rig, timing: Timing | None) -> None:
    """Extended-position move to motion t = 0 (servo zero when not yet calibrated)."""
    s = rig.servo
    w = opts.rpm * 2 * math.pi / 60
    s.configure(
        mode="extended",
        profile_velocity_rad_s=w,
        profile_acceleration_rad_s2=_accel(opts),
        current_limit_a=opts.current_limit_a,
    )
    with rig.bus.guard(servo_watchdog_s=_watchdog_s(opts), host_watchdog_s=_host_wd(opts)):
        s.torque_on()
        pos = s.read_state().position_rad
        zero = timing.phase_offset_rad if timing else 0.0
        goal = zero + 2 * math.pi * round((pos - zero) / (2 * math.pi))
        rig.log.set_phase("home", goal_rad=goal)
        s.move_to(goal, jam=rig.jam, on_state=_on_state(rig), timeout_s=30.0)
    _configure_velocity(opts, rig)


def _calibrate(
    opts: RunOptions, rig: _Rig, mech: dict, tags: list, joint: Any, intr: Any, cal_file: Path
) -> Timing:
    """Calibration sweeps: one period forward and back at the run speed and half a period
    forward at a quarter of it; then φ0, direction, camera latency (and any dead band) are
    fitted."""
    from calibration.rig import pivot_calibration
    from rig.report import load_log, match_frames, track_log
    from rig.tracking import Tracker
    from synth.mechanism_io import mechanism_motion

    _say(opts, "rig calibration: sweeps forward, backward and slow")
    _home(opts, rig, None)
    w = opts.rpm * 2 * math.pi / 60
    s = rig.servo
    with rig.bus.guard(servo_watchdog_s=_watchdog_s(opts), host_watchdog_s=_host_wd(opts)):
        s.torque_on()
        p0 = s.read_state().position_rad
        _sweep(opts, rig, "calibration-forward", w, p0 + 2 * math.pi)
        _sweep(opts, rig, "calibration-backward", -w, p0)
        p1 = s.read_state().position_rad
        # Half a period at a quarter speed: a large speed change separates the camera
        # latency (its lag grows with speed) from a dead band (constant), and the many slow
        # frames pin it down.
        _sweep(opts, rig, "calibration-slow", 0.25 * w, p1 + 2 * math.pi)
    rig.recorder.drain()
    rig.log.frames.flush()
    rig.log.servo.flush()
    _say(opts, "rig calibration: tracking the sweeps")
    tracker = Tracker(intr, tags, joint)
    track_log(rig.log.dir, tracker, phases=CALIBRATION_PHASES)
    log = load_log(rig.log.dir)
    m = match_frames(log, CALIBRATION_PHASES, 0.03, use_joint=True)
    try:
        timing = fit_timing(mechanism_motion(mech), m)
    except ValueError as exc:
        raise AbortedSafely(f"rig calibration failed: {exc}; torque off") from None
    pivot = None
    with contextlib.suppress(Exception):
        pivot = pivot_calibration(m.free, joint.type, joint)
    save_timing(cal_file, timing, pivot, opts.rpm)
    rig.log.event(
        "calibrated",
        file=str(cal_file),
        phase_offset_deg=math.degrees(timing.phase_offset_rad),
        direction=timing.direction,
        camera_latency_ms=1000 * timing.latency_s,
        backlash_deg=timing.backlash_deg,
        rms_rotation_deg=timing.rms_rotation_deg,
        frames=timing.n_frames,
    )
    _say(
        opts,
        f"rig calibration: phase {math.degrees(timing.phase_offset_rad):.2f}°, camera "
        f"latency {1000 * timing.latency_s:.1f} ms, dead band {timing.backlash_deg:.2f}°"
        f" -> {cal_file}",
    )
    return timing


def _arm_faults(rig: _Rig) -> None:
    f = rig.faults
    if f is None or rig.vbus is None:
        return
    vb, sid = rig.vbus, rig.servo.id

    def at(delay: float | None, what: str, fn: Callable[[], None]) -> None:
        if delay is None:
            return

        def fire() -> None:
            rig.log.event("fault", what=what, injected=True)
            fn()

        t = threading.Timer(delay, fire)
        t.daemon = True
        t.start()
        rig.timers.append(t)

    at(f.bus_lost_s, "bus lost (virtual bus disconnected)", vb.disconnect)
    at(f.overload_s, "servo overload", lambda: vb.trigger_overload(sid))
    at(f.jam_s, "mechanism jammed (brake torque)", lambda: vb.set_brake_torque(sid, 50.0))

    def lose_camera() -> None:
        rig.source.lost_from = time.monotonic()

    at(f.camera_lost_s, "camera frames lost", lose_camera)


def _measure(opts: RunOptions, rig: _Rig, timing: Timing) -> None:
    _say(opts, "homing")
    _home(opts, rig, timing)
    w = timing.direction * opts.rpm * 2 * math.pi / 60
    turn = timing.direction * 2 * math.pi * opts.periods
    s = rig.servo
    _say(
        opts,
        f"running {opts.periods:g} period(s) forward at {opts.rpm:g} rpm"
        + (" and back" if opts.direction == "both" else ""),
    )
    with rig.bus.guard(servo_watchdog_s=_watchdog_s(opts), host_watchdog_s=_host_wd(opts)):
        s.torque_on()
        p0 = s.read_state().position_rad
        _arm_faults(rig)
        _sweep(opts, rig, "forward", w, p0 + turn)
        if opts.direction == "both":
            _sweep(opts, rig, "backward", -w, p0)


def report_from_log(
    out: Path,
    *,
    mech: dict | None = None,
    tags: list | None = None,
    joint: Any = None,
    intr: Any = None,
    timing: Timing | None = None,
    thresholds: Thresholds | None = None,
    progress: Progress | None = None,
    camera_calib: Path | None = None,
) -> dict[str, Any]:
    """Track what is untracked, then analyze and write the report (`mpcmech rig report`)."""
    from rig.log import read_events
    from rig.report import track_log
    from rig.tracking import Tracker

    out = Path(out)
    log_dir = out / "rig" / "log"
    if not (log_dir / "events.jsonl").exists():
        raise InputError(str(log_dir), None, "no rig log here (run mpcmech rig run first)")
    if mech is None:
        mech, tags, joint = _read_mechanism(out)
    events = read_events(log_dir / "events.jsonl")
    start = next((e for e in events if e.get("event") == "start"), {})
    if intr is None:
        from rig.camera_model import load_camera_yaml
        from rig.simulated.camera import example_intrinsics

        camera_calib = camera_calib or start.get("camera_calib")  # the one the run used
        intr = (
            load_camera_yaml(camera_calib)
            if camera_calib
            else example_intrinsics()
            if start.get("sim")
            else None
        )
        if intr is None:
            raise InputError("--camera-calib", None, "needed to track a real camera's frames")
    if timing is None:
        timing = timing_from_log(events) or load_timing(calibration_path(out))
    if thresholds is None:
        thresholds = Thresholds(**start["thresholds"]) if start.get("thresholds") else Thresholds()
    tracker = Tracker(intr, tags, joint)
    n = track_log(log_dir, tracker, progress=None)
    if progress is not None and n:
        progress(f"tracked {n} frames")
    return build_report(out, mech, timing, thresholds)
