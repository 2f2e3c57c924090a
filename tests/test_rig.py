"""Hardware-in-the-loop runs, each against a `rig`: the simulated rig always, and a real rig
when one is named (`pytest -m hardware --dxl-port /dev/ttyUSB0 --camera 0 --camera-calib
camera.yaml --rig-mechanism OUT [--rig-rpm 20]`; skipped with the reason otherwise).

Simulated rig: the real dynamixel_sdk over a real pty to the virtual servo, the kinematic
plant, the virtual camera and the tracker. Its test input: mechanism.json files built from
the shared example motions (the rig needs only `motion`, `class`, `follower_joint` and
`tags`) with the vision module's `example_layout()` tags standing in for the geometry stage's
pads; each file says so in `tags_source`.

Real rig: the printed mechanism's OUT folder (`--rig-mechanism`, its mechanism.json with the
tags), copied for each test so that no test writes into it. What needs the plant's ground
truth, a plant setting (backlash) or a fault that cannot be injected on real hardware (a lost
bus, an overload, a lost camera: unplugging) skips there with the reason; Ctrl-C is injected
on both.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from mpcmech.cli import main as cli_main
from rig.log import read_csv, read_events
from rig.simulated.camera import example_layout
from synth.motion import load_motion

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = {
    "1R1T": "rocker_slide_1r1t.yaml",
    "1R": "fig11_nonuniform_1r.yaml",
    "3R": "figure_eight_3r.yaml",
}
JOINTS = {"1R": "revolute", "1R1T": "cylindrical", "3R": "ball"}
RPM = "40"  # below the XM430's 45.8 rpm velocity limit; a period is 1.5 s
FAST = ["--rpm", RPM, "--fps", "12", "--quiet"]
# Hysteresis read through a dead band that is present during the calibration: the limit is
# the servo log's timing (sample stamps vs the camera's exposure clock), whose bias differs
# between sweeps by ~0.1–0.2 ms; at 240°/s that is 0.03–0.05° of lag per direction, twice
# that on the loop width — with the tracking's 0.02° RMS, ±0.15° covers it (docs/rig.md).
HYSTERESIS_TOL_DEG = 0.15


def make_mechanism(out: Path, cls: str = "1R1T", tags: bool = True) -> Path:
    motion = load_motion(ROOT / "examples" / EXAMPLES[cls])
    mech = {
        "format": "mpcmech.mechanism/1",
        "class": motion.cls,
        "units": "mm",
        "motion": motion.to_json(),
        "driver": {"axis_point": [40.0, 0.0, 0.0], "axis_dir": [0.0, 0.0, 1.0]},
        "follower_joint": {"type": JOINTS[cls], "center": [0, 0, 0], "axis": [0, 0, 1]},
        "pairs": [],
        "metrics": {},
        "note": "rig test input: the example motion only, no synthesized pairs",
    }
    if tags:
        mech["tags"] = [t.to_dict() for t in example_layout()[0]]
        mech["tags_source"] = "test input: rig.simulated.camera.example_layout()"
    out.mkdir(parents=True, exist_ok=True)
    (out / "mechanism.json").write_text(json.dumps(mech))
    return out


def run_cli(args: list[str]) -> int:
    with pytest.raises(SystemExit) as exc:
        cli_main(args)
    return int(exc.value.code or 0)


def summary_of(out: Path) -> dict:
    return json.loads((out / "rig" / "summary.json").read_text())


def _no_leftovers() -> None:
    names = [
        t.name
        for t in threading.enumerate()
        if t.name in ("virtual-dxl-bus", "virtual-camera", "frame-writer", "servo-watchdog")
    ]
    assert not names, f"threads outlived the run: {names}"
    import multiprocessing

    assert not multiprocessing.active_children(), "render process outlived the run"


@dataclass
class Rig:
    """Where a test runs: `args` follow `mpcmech rig run OUT`."""

    kind: str  # "sim" | "real"
    args: list[str]
    source: Path | None = None  # real: the printed mechanism's OUT folder
    port: str | None = None
    servo_id: int = 1
    baud: int = 57600
    cls: str = "1R1T"
    notes: list[str] = field(default_factory=list)

    @property
    def sim(self) -> bool:
        return self.kind == "sim"

    def need_sim(self, why: str) -> None:
        if not self.sim:
            pytest.skip(f"real rig: {why}")

    def new_out(self, path: Path, cls: str = "1R1T") -> Path:
        """A fresh OUT folder with the mechanism to run."""
        if self.sim:
            return make_mechanism(path, cls)
        if cls != self.cls:
            pytest.skip(f"real rig: the printed mechanism is {self.cls}, not {cls}")
        assert self.source is not None
        path.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(self.source / "mechanism.json", path / "mechanism.json")
        return path


@pytest.fixture(
    scope="module",
    params=["sim", pytest.param("real", marks=[pytest.mark.hardware, pytest.mark.camera])],
)
def rig(request: pytest.FixtureRequest) -> Rig:
    """The simulated rig, or the real one named on the command line (tests/conftest.py skips
    the real one without --dxl-port/--camera; the rest is checked here)."""
    if request.param == "sim":
        return Rig("sim", ["--sim", *FAST])
    cfg = request.config
    calib, mech = cfg.getoption("--camera-calib"), cfg.getoption("--rig-mechanism")
    missing = [n for n, v in (("--camera-calib", calib), ("--rig-mechanism", mech)) if not v]
    if missing:
        pytest.skip("real rig: also needs " + " and ".join(missing))
    source = Path(mech).resolve()
    if not (source / "mechanism.json").exists():
        pytest.skip(f"real rig: no mechanism.json in --rig-mechanism {source}")
    cls = json.loads((source / "mechanism.json").read_text()).get("class", "1R1T")
    port, sid, baud = (
        cfg.getoption("--dxl-port"),
        cfg.getoption("--dxl-id"),
        cfg.getoption("--dxl-baud"),
    )
    return Rig(
        "real",
        [
            "--port",
            port,
            "--camera",
            str(cfg.getoption("--camera")),
            "--camera-calib",
            str(Path(calib).resolve()),
            "--id",
            str(sid),
            "--baud",
            str(baud),
            "--rpm",
            f"{cfg.getoption('--rig-rpm'):g}",
            "--quiet",
        ],
        source,
        port,
        sid,
        baud,
        cls,
    )


@pytest.fixture(scope="module")
def calibrated(rig: Rig, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, int]:
    """One full run with the calibration sweeps (forward and back) on the 1R1T example (the
    printed mechanism on a real rig)."""
    out = rig.new_out(tmp_path_factory.mktemp("rig") / "r1t")
    code = run_cli(["rig", "run", str(out), *rig.args, "--direction", "both"])
    return out, code


def with_calibration(src: Path, out: Path) -> Path:
    (out / "rig").mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src / "rig" / "rig_calibration.yaml", out / "rig" / "rig_calibration.yaml")
    return out


def test_run_passes_with_its_report(rig: Rig, calibrated: tuple[Path, int]) -> None:
    out, code = calibrated
    s = summary_of(out)
    assert code == 0, s["reason"]
    assert s["status"] == "pass" and s["complete"] is True
    for key in (
        "reason",
        "max_orientation_error_deg",
        "rms_orientation_error_deg",
        "max_translation_error_mm",
        "hysteresis_deg",
        "frames",
        "dropped_frames",
        "samples",
    ):
        assert key in s
    cal = s["calibration"]
    if rig.sim:
        # the calibration found the plant's hidden phase (25°) and camera latency (40 ms)
        assert abs(cal["phase_offset_deg"] - 25.0) < 0.5
        assert abs(cal["camera_latency_ms"] - 40.0) < 3.0
    else:
        assert 0.0 <= cal["camera_latency_ms"] < 300.0
    assert s["tracked_frames"] >= 0.8 * s["frames"] > 0
    assert s["samples"] > 100 and s["max_current_a"] > 0 and s["jam_margin_a"] > 0
    assert set(s["per_direction"]) == {"forward", "backward"}
    rig_dir = out / "rig"
    for f in (
        "report.html",
        "trajectory.png",
        "error.png",
        "current.png",
        "sim_vs_measured.png",
        "log/servo.csv",
        "log/frames.csv",
        "log/poses.csv",
    ):
        assert (rig_dir / f).exists(), f
    html = (rig_dir / "report.html").read_text()
    assert "No simulation found, run <code>mpcmech sim" in html
    assert s["sim_comparison"] is None and "mpcmech sim" in s["sim_comparison_reason"]
    _no_leftovers()


def test_measured_error_matches_plant_truth(rig: Rig, calibrated: tuple[Path, int]) -> None:
    rig.need_sim("no ground truth of the follower pose (the plant's pose exists on --sim only)")
    out, code = calibrated
    s = summary_of(out)
    assert code == 0, s["reason"]
    # measured error = the plant's true error, within the tracking error
    t = s["truth"]
    tol = 3 * t["tracking_rms_orientation_deg"] + 0.05
    assert abs(s["rms_orientation_error_deg"] - t["rms_orientation_error_deg"]) < tol
    assert (
        abs(s["max_orientation_error_deg"] - t["max_orientation_error_deg"])
        < t["tracking_max_orientation_deg"] + 0.05
    )
    assert t["tracking_rms_orientation_deg"] < 0.1
    assert abs(s["hysteresis_deg"]) < 0.4  # no backlash in this plant


def test_backlash_of_one_degree_shows_as_hysteresis(
    rig: Rig, calibrated: tuple[Path, int], tmp_path: Path
) -> None:
    rig.need_sim("the backlash is a setting of the simulated plant")
    out = with_calibration(calibrated[0], rig.new_out(tmp_path / "b"))
    code = run_cli(["rig", "run", str(out), *rig.args, "--direction", "both", "--backlash", "1"])
    s = summary_of(out)
    assert code == 0, s["reason"]
    assert abs(s["hysteresis_deg"] - 1.0) < 0.3, s["hysteresis_deg"]
    assert s["per_direction"]["forward"]["lag_deg"] > 0.2
    assert s["per_direction"]["backward"]["lag_deg"] > 0.2


def test_backlash_present_during_calibration_shows_as_hysteresis(rig: Rig, tmp_path: Path) -> None:
    """The rig is calibrated through the 1° dead band (no saved calibration): the calibration
    must not absorb it into the phase or the latency, and the run must read it."""
    rig.need_sim("the backlash is a setting of the simulated plant")
    out = rig.new_out(tmp_path / "bc")
    code = run_cli(["rig", "run", str(out), *rig.args, "--direction", "both", "--backlash", "1"])
    s = summary_of(out)
    assert code == 0, s["reason"]
    cal = s["calibration"]
    assert abs(cal["phase_offset_deg"] - 25.0) < 0.1, cal
    assert abs(cal["backlash_deg"] - 1.0) < HYSTERESIS_TOL_DEG, cal
    assert abs(s["hysteresis_deg"] - 1.0) < HYSTERESIS_TOL_DEG, s["per_direction"]


@pytest.mark.parametrize("cls", ["1R", "3R"])
def test_other_examples_pass(
    cls: str, rig: Rig, calibrated: tuple[Path, int], tmp_path: Path
) -> None:
    rig.need_sim("one printed mechanism on the rig (the shared examples are --sim inputs)")
    # Same simulated rig (phase, latency) as the calibrated run: its calibration applies.
    out = with_calibration(calibrated[0], make_mechanism(tmp_path / cls, cls))
    # a few frames lost on the way: counted, not fatal
    code = run_cli(
        ["rig", "run", str(out), *rig.args, "--fault", "camera-drop=0.08", "--seed", "4"]
    )
    s = summary_of(out)
    assert code == 0, s["reason"]
    frames = read_csv(out / "rig" / "log" / "frames.csv")
    assert (
        s["dropped_frames"]
        == sum(r["dropped"] == "1" for r in frames if r["phase"] == "forward")
        > 0
    )
    t = s["truth"]
    assert (
        abs(s["rms_orientation_error_deg"] - t["rms_orientation_error_deg"])
        < 3 * t["tracking_rms_orientation_deg"] + 0.05
    )


def _fault_run(
    rig: Rig, calibrated: tuple[Path, int], tmp_path: Path, fault: str
) -> tuple[Path, int]:
    out = with_calibration(calibrated[0], rig.new_out(tmp_path / "f"))
    code = run_cli(["rig", "run", str(out), *rig.args, "--direction", "both", "--fault", fault])
    return out, code


def _check_partial(out: Path, words: str) -> dict:
    log = out / "rig" / "log"
    events = read_events(log / "events.jsonl")
    kinds = [e["event"] for e in events]
    assert "aborted" in kinds and "complete" not in kinds
    servo = read_csv(log / "servo.csv")
    assert len([r for r in servo if r["phase"] == "forward"]) > 20
    frames = read_csv(log / "frames.csv")
    saved = [r for r in frames if r["file"]]
    assert saved and all((log / r["file"]).exists() for r in saved)
    s = summary_of(out)
    assert s["status"] == "aborted" and s["complete"] is False
    assert words in s["reason"], s["reason"]
    assert "torque off" in s["reason"]
    assert s["samples"] > 20 and s["max_orientation_error_deg"] is not None
    assert "aborted" in (out / "rig" / "report.html").read_text()
    return s


@pytest.mark.parametrize(
    "fault,words",
    [
        ("bus-lost=0.8s", "bus lost"),
        ("overload=0.8s", "overload"),
        ("camera-lost=0.8s", "lost camera"),
    ],
)
def test_fault_ends_with_torque_off_exit_4_and_partial_report(
    rig: Rig, calibrated: tuple[Path, int], tmp_path: Path, fault: str, words: str
) -> None:
    rig.need_sim(
        f"a {words} cannot be injected on real hardware (unplugging the bus or the "
        "camera, or overloading the servo); Ctrl-C is tested there instead"
    )
    out, code = _fault_run(rig, calibrated, tmp_path, fault)
    assert code == 4
    s = _check_partial(out, words)
    if words == "lost camera":
        assert s["dropped_frames"] > 0
    from rig import run as rig_run

    vservo = rig_run.last_virtual_bus.servo(1)
    if words == "bus lost":
        # no packet can reach it: its own bus watchdog stops the shaft. It decelerates on
        # its profile, so on a loaded machine it may still be slowing when the run returns:
        # it must come to rest (vs 4.2 rad/s turning) within a second.
        deadline = time.monotonic() + 1.0
        omega = rig_run.last_virtual_bus.shaft_velocity(1)  # runs its physics up to now
        while abs(omega) >= 0.05 and time.monotonic() < deadline:
            time.sleep(0.02)
            omega = rig_run.last_virtual_bus.shaft_velocity(1)
        assert vservo.watchdog_tripped and abs(omega) < 0.05
    else:
        assert not vservo.torque_on
    _no_leftovers()


def _sigint_run(rig: Rig, calibrated: tuple[Path, int], out: Path) -> tuple[int, str]:
    """`mpcmech rig run` in a subprocess, Ctrl-C 0.8 s into the measured forward phase.

    The child restores Python's Ctrl-C handler first: a shell's background job (`.ci/run
    &`) starts with SIGINT ignored, Python then installs no KeyboardInterrupt handler,
    and the signal is lost (the run finished, exit 0)."""
    out = with_calibration(calibrated[0], out)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-c",
            "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
            "from mpcmech.cli import main; main()",
            "rig",
            "run",
            str(out),
            *rig.args,
            "--direction",
            "both",
        ],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        events = out / "rig" / "log" / "events.jsonl"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if events.exists() and '"phase": "forward"' in events.read_text():
                break
            time.sleep(0.05)
        else:
            pytest.fail("the run never reached the forward phase")
        time.sleep(0.8)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return proc.returncode, err


def test_report_rebuilds_from_a_partial_log(
    rig: Rig, calibrated: tuple[Path, int], tmp_path: Path
) -> None:
    if rig.sim:
        out, code = _fault_run(rig, calibrated, tmp_path, "overload=0.8s")
    else:  # the one fault a real rig can be given on purpose
        out = rig.new_out(tmp_path / "p")
        code, _ = _sigint_run(rig, calibrated, out)
    assert code == 4
    first = summary_of(out)
    rig_dir = out / "rig"
    for f in ("summary.json", "report.html", "log/poses.csv"):
        (rig_dir / f).unlink()
    # cut the servo log mid-line, as a killed process would leave it
    servo = rig_dir / "log" / "servo.csv"
    text = servo.read_text()
    torn = text[: len(text) - 7]
    servo.write_text(torn)
    assert run_cli(["rig", "report", str(out), "--quiet"]) == 4
    again = summary_of(out)
    assert again["status"] == "aborted"
    assert again["tracked_frames"] == first["tracked_frames"]
    # Only the torn row is lost: the report is that of the log cut cleanly before it.
    # (Not simply first − 1 samples: the stamp filter, segments_of, drops the samples
    # whose round trip is well above the segment's median, and one row fewer moves the
    # median; under load a sample near the threshold then flips — seen in CI,
    # 2026-12-24, 76 against 77.)
    servo.write_text(torn[: torn.rfind("\n") + 1])
    assert run_cli(["rig", "report", str(out), "--quiet"]) == 4
    clean = summary_of(out)
    assert clean["samples"] == again["samples"]
    assert clean["rms_orientation_error_deg"] == again["rms_orientation_error_deg"]
    servo.write_text(torn)
    # The errors are not compared with the first report: a frame whose exposure falls in
    # the lost row's interval is (rightly) no longer matched to a driver angle, which moves
    # the RMS of a short aborted run by more than any fixed tolerance. The rebuild itself
    # must be deterministic: rebuilding the same torn log again gives the same numbers.
    assert run_cli(["rig", "report", str(out), "--quiet"]) == 4
    third = summary_of(out)
    assert third["rms_orientation_error_deg"] == again["rms_orientation_error_deg"]
    assert third["samples"] == again["samples"]


def test_sigint_stops_safely_with_partial_log(
    rig: Rig, calibrated: tuple[Path, int], tmp_path: Path
) -> None:
    code, err = _sigint_run(rig, calibrated, rig.new_out(tmp_path / "s"))
    assert code == 4, err
    assert "interrupted (Ctrl-C)" in err and "torque off" in err
    _check_partial(tmp_path / "s", "interrupted")
    if not rig.sim:  # ask the servo itself
        from rig import dxl_table as T
        from rig.servo import ServoBus

        assert rig.port is not None
        with ServoBus(rig.port, rig.baud) as bus:
            assert bus.read_int(rig.servo_id, T.ADDR_TORQUE_ENABLE, 1) == 0


def test_missing_tags_is_an_input_error(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = make_mechanism(tmp_path / "nt", tags=False)
    assert run_cli(["rig", "run", str(out), "--sim", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "run mpcmech geometry first" in err and err.count("\n") == 1


def test_bad_fault_and_speed_are_input_errors(
    rig: Rig, tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = rig.new_out(tmp_path / "bf")
    if rig.sim:
        assert run_cli(["rig", "run", str(out), *rig.args, "--fault", "meteor=1s"]) == 2
        assert "unknown fault" in capsys.readouterr().err
    else:
        assert run_cli(["rig", "run", str(out), *rig.args, "--fault", "overload=1s"]) == 2
        assert "only be injected with --sim" in capsys.readouterr().err
    # the speed is checked against the servo's own velocity limit before anything moves
    assert run_cli(["rig", "run", str(out), *rig.args, "--rpm", "80", "--quiet"]) == 2
    assert "velocity limit" in capsys.readouterr().err
    _no_leftovers()


def test_sim_prediction_beside_the_measurement(
    rig: Rig, calibrated: tuple[Path, int], request: pytest.FixtureRequest, tmp_path: Path
) -> None:
    """`mpcmech sim` then `mpcmech rig run` on the same OUT: the report's sim_comparison is
    the sim's own trajectory.csv (upright run) beside the measured error."""
    if rig.sim:
        # a real synthesis of the 1R1T example (conftest), with stand-in tags for the rig
        out = request.getfixturevalue("copy_of_synth_1r1t")
        mech = json.loads((out / "mechanism.json").read_text())
        mech["tags"] = [t.to_dict() for t in example_layout()[0]]
        mech["tags_source"] = "test input: rig.simulated.camera.example_layout()"
        (out / "mechanism.json").write_text(json.dumps(mech))
    else:
        out = rig.new_out(tmp_path / "sim")
    with_calibration(calibrated[0], out)
    sim_code = run_cli(["sim", str(out), "--periods", "1", "--gravity", "0,0,-9.81", "--quiet"])
    assert sim_code in (0, 3)  # 3: the physics check failed (e.g. a jam); still a prediction
    sim_summary = json.loads((out / "sim" / "summary.json").read_text())
    rows = read_csv(out / "sim" / "trajectory.csv")
    assert rows and {r["run"] for r in rows} == {"0"}
    rec = sim_summary["runs"][0]
    rot = np.array([float(r["orientation_error_deg"]) for r in rows])
    tr = np.array([float(r["translation_error_mm"]) for r in rows])
    drv = np.array([float(r["driver_angle_deg"]) for r in rows])
    # the series is the run the summary describes
    assert rot.max() == pytest.approx(rec["max_orientation_error_deg"], abs=1e-9)
    assert np.sqrt(np.mean(rot**2)) == pytest.approx(rec["rms_orientation_error_deg"], abs=1e-9)
    assert len(rows) > 10 and drv[-1] > drv[0]

    code = run_cli(["rig", "run", str(out), *rig.args, "--direction", "both"])
    s = summary_of(out)
    assert code == 0, s["reason"]
    c = s["sim_comparison"]
    assert c is not None, s.get("sim_comparison_reason")
    assert c["file"] == "sim/trajectory.csv" and c["gravity"] == [0.0, 0.0, -9.81]
    status = "jam" if rec["jam"] else ("pass" if rec["pass"] else "fail")
    assert c["sim_status"] == status
    sim = c["sim"]
    assert sim["samples"] == len(rows)
    assert sim["max_orientation_error_deg"] == pytest.approx(rot.max(), abs=1e-5)
    assert sim["rms_orientation_error_deg"] == pytest.approx(np.sqrt(np.mean(rot**2)), abs=1e-5)
    assert sim["max_translation_error_mm"] == pytest.approx(tr.max(), abs=1e-5)
    assert sim["rms_translation_error_mm"] == pytest.approx(np.sqrt(np.mean(tr**2)), abs=1e-5)
    assert c["sim_driver_angle_range_deg"] == pytest.approx([drv.min(), drv.max()], abs=1e-5)
    meas = c["measured"]
    assert meas["max_orientation_error_deg"] == s["max_orientation_error_deg"]
    assert meas["rms_orientation_error_deg"] == s["rms_orientation_error_deg"]
    assert meas["frames"] == s["tracked_frames"]
    for k in (
        "max_orientation_error_deg",
        "rms_orientation_error_deg",
        "max_translation_error_mm",
        "rms_translation_error_mm",
    ):
        assert c["difference"][k] == pytest.approx(meas[k] - sim[k], abs=2e-5)
    assert c["measured_in_sim_range"]["frames"] <= meas["frames"]
    html = (out / "rig" / "report.html").read_text()
    assert "id='sim-comparison'" in html and f">{status}</b>" in html
    assert (out / "rig" / "sim_vs_measured.png").exists()


def test_log_reader_skips_a_torn_last_row(tmp_path: Path) -> None:
    from rig.log import CsvStream

    s = CsvStream(tmp_path / "t.csv", ("a", "b"))
    for i in range(5):
        s.append((i, float(i) / 3))
    s.close()
    p = tmp_path / "t.csv"
    p.write_text(p.read_text() + "5,0.33")  # no newline: a write cut short
    rows = read_csv(p)
    assert [int(r["a"]) for r in rows] == [0, 1, 2, 3, 4]
    assert math.isclose(float(rows[1]["b"]), 1 / 3)


def test_plant_backlash_dead_band(tmp_path: Path) -> None:
    from rig.simulated.plant import KinematicPlant, PlantConfig

    mech = json.loads((make_mechanism(tmp_path) / "mechanism.json").read_text())
    p = KinematicPlant(mech, PlantConfig(backlash_deg=2.0))
    half = math.radians(1.0)
    p._step(0.0)
    assert p.driver_angle(0.5) == pytest.approx(0.5 - half)  # forward: trails by half
    assert p.driver_angle(0.5 - half) == pytest.approx(0.5 - half)  # inside the band
    assert p.driver_angle(0.2) == pytest.approx(0.2 + half)  # back: trails the other way
    m_a, _ = p.follower_pose(0.3)
    assert np.allclose(m_a, p.follower_pose(0.3)[0])


# ---------------------------------------------------------------- mpcmech demo


def test_demo_reuses_mechanism_and_ends_with_the_report(
    rig: Rig, calibrated: tuple[Path, int], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    """The demo resumes from an existing mechanism.json and runs every later stage for real
    (the full demo with synthesis, ~2 min on 2 cores, is timed by hand for the README)."""
    rig.need_sim("the demo runs on simulated hardware")
    out = with_calibration(calibrated[0], make_mechanism(tmp_path / "demo"))
    assert run_cli(["demo", "-o", str(out)]) == 0
    cap = capsys.readouterr()
    assert "reusing" in cap.err
    assert "[5/6] simulated rig run" in cap.err
    report = out / "rig" / "report.html"
    assert f"report: {report.resolve()}" in cap.out and report.exists()
    s = summary_of(out)
    assert s["status"] == "pass" and s["direction"] == "both"
    assert s["hysteresis_deg"] is not None
    _no_leftovers()
