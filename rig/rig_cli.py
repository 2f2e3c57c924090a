"""`mpcmech rig run|report` and `mpcmech demo` (docs/rig.md)."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import click
import yaml

from mpcmech.errors import CheckFailed, InputError


def _progress(quiet: bool, as_json: bool) -> Any:
    if quiet or as_json or not sys.stderr.isatty():
        return None
    from rich.console import Console

    console = Console(stderr=True)
    return lambda msg: console.print(f"[cyan]rig[/cyan] {msg}")


def load_thresholds(path: str | None, overrides: dict[str, float | None]) -> Any:
    from rig.report import Thresholds

    th = Thresholds()
    if path:
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise InputError(
                path, None, f"cannot read thresholds ({exc.__class__.__name__})"
            ) from None
        if not isinstance(data, dict):
            raise InputError(path, None, "must be a mapping of threshold names to numbers")
        for k, v in data.items():
            if k not in th.__dict__:
                raise InputError(path, k, f"unknown threshold (known: {', '.join(th.__dict__)})")
            try:
                setattr(th, k, float(v))
            except (TypeError, ValueError):
                raise InputError(path, k, "must be a number") from None
    for k, v in overrides.items():
        if v is not None:
            setattr(th, k, float(v))
    return th


def print_summary(s: dict[str, Any]) -> None:
    def f(v: Any, unit: str) -> str:
        return "n/a" if v is None else f"{v:.3f}{unit}"

    lines = [
        f"rig run: {s['status'].upper()} — {s.get('reason', '')}",
        f"  orientation error  rms {f(s.get('rms_orientation_error_deg'), '°')}  "
        f"max {f(s.get('max_orientation_error_deg'), '°')}",
        f"  translation error  max {f(s.get('max_translation_error_mm'), ' mm')}",
        f"  hysteresis {f(s.get('hysteresis_deg'), '°')}  phase lag "
        f"{f(s.get('phase_lag_deg'), '°')}",
        f"  frames {s.get('frames')} (dropped {s.get('dropped_frames')}, tracked "
        f"{s.get('tracked_frames')}), servo samples {s.get('samples')}, "
        f"complete {s.get('complete')}",
    ]
    if s.get("max_current_a") is not None:
        lines.append(
            f"  servo current max {s['max_current_a']:.3f} A, jam margin "
            f"{f(s.get('jam_margin_a'), ' A')}"
        )
    if s.get("truth"):
        t = s["truth"]
        lines.append(
            f"  plant truth: orientation error rms "
            f"{f(t['rms_orientation_error_deg'], '°')}"
            f" max {f(t['max_orientation_error_deg'], '°')}; tracking error rms "
            f"{f(t['tracking_rms_orientation_deg'], '°')}"
        )
    c = s.get("sim_comparison")
    if c:
        lines.append(
            f"  MuJoCo ({c['sim_status']}: {c['sim_status_detail']}): orientation "
            f"error rms {f(c['sim']['rms_orientation_error_deg'], '°')} max "
            f"{f(c['sim']['max_orientation_error_deg'], '°')}; measured − sim rms "
            f"{f(c['difference']['rms_orientation_error_deg'], '°')}"
        )
    elif s.get("simulation_note"):
        lines.append(f"  {s['simulation_note']}")
    for line in lines:
        click.echo(line, err=True)


def _overrides(
    orientation: float | None, translation: float | None, hysteresis: float | None
) -> dict[str, float | None]:
    """Threshold overrides from the command line (None: not given)."""
    return {
        "max_orientation_error_deg": orientation,
        "max_translation_error_mm": translation,
        "max_hysteresis_deg": hysteresis,
    }


def _show(summary: dict[str, Any], as_json: bool, quiet: bool, out: str | None = None) -> None:
    """Print a run's summary: one JSON line, or the table (and where the report is)."""
    if as_json:
        click.echo(json.dumps(summary))
    elif not quiet:
        print_summary(summary)
        if out is not None:
            click.echo(f"report: {Path(out) / 'rig' / 'report.html'}", err=True)


def _exit_for(summary: dict[str, Any]) -> None:
    if summary["status"] == "fail":
        raise CheckFailed(f"rig run failed: {summary['reason']}")
    if summary["status"] == "aborted":
        from mpcmech.errors import AbortedSafely

        raise AbortedSafely(f"rig run aborted: {summary['reason']}")


_THRESHOLD_OPTIONS = [
    click.option(
        "--thresholds",
        "thresholds_file",
        type=click.Path(),
        default=None,
        help="YAML of threshold names → values (see docs/rig.md)",
    ),
    click.option("--max-orientation-error", type=float, default=None, help="deg"),
    click.option("--max-translation-error", type=float, default=None, help="mm"),
    click.option("--max-hysteresis", type=float, default=None, help="deg"),
]


def _thresholds_opts(fn: Any) -> Any:
    for opt in reversed(_THRESHOLD_OPTIONS):
        fn = opt(fn)
    return fn


@click.group("rig")
def rig_group() -> None:
    """Hardware-in-the-loop validation on a servo + camera rig (real or simulated)."""


@rig_group.command("run")
@click.argument("out", type=click.Path())
@click.option("--port", default=None, help="servo bus serial port (not needed with --sim)")
@click.option("--camera", default=None, help="camera device (index, /dev/videoN) or video")
@click.option("--camera-calib", type=click.Path(), default=None, help="camera.yaml")
@click.option("--rpm", type=float, default=30.0, show_default=True, help="driver speed")
@click.option("--periods", type=float, default=1.0, show_default=True)
@click.option(
    "--direction", type=click.Choice(["forward", "both"]), default="forward", show_default=True
)
@click.option("--sim", is_flag=True, help="virtual servo bus, kinematic plant, virtual camera")
@click.option(
    "--backlash",
    "backlash_deg",
    type=float,
    default=0.0,
    show_default=True,
    help="--sim: dead band on the driver angle (deg)",
)
@click.option(
    "--compliance",
    "compliance",
    type=float,
    default=0.0,
    show_default=True,
    help="--sim: driver compliance (deg per Nm)",
)
@click.option(
    "--friction",
    type=float,
    default=0.05,
    show_default=True,
    help="--sim: mechanism friction torque (Nm)",
)
@click.option(
    "--plant-phase",
    type=float,
    default=25.0,
    show_default=True,
    help="--sim: servo angle (deg) where the mechanism is at t = 0",
)
@click.option(
    "--camera-latency-ms",
    type=float,
    default=40.0,
    show_default=True,
    help="--sim: the virtual camera's timestamp latency (the run measures it)",
)
@click.option(
    "--fault",
    "faults",
    multiple=True,
    help="--sim: bus-lost=1.5s, overload=1.5s, jam=1.5s, camera-lost=1.5s, "
    "camera-drop=0.05, drop=/corrupt=/latency= (virtual bus)",
)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--id", "servo_id", type=int, default=1, show_default=True)
@click.option("--baud", type=int, default=57600, show_default=True)
@click.option("--fps", type=float, default=15.0, show_default=True)
@click.option(
    "--current-limit",
    type=float,
    default=1.0,
    show_default=True,
    help="servo current limit (A); the jam threshold is 95 %% of it",
)
@click.option("--recalibrate", is_flag=True, help="redo the rig calibration sweeps")
@_thresholds_opts
@click.option("--quiet", is_flag=True)
@click.option("--json", "as_json", is_flag=True)
def rig_run_command(
    out: str,
    port: str | None,
    camera: str | None,
    camera_calib: str | None,
    rpm: float,
    periods: float,
    direction: str,
    sim: bool,
    backlash_deg: float,
    compliance: float,
    friction: float,
    plant_phase: float,
    camera_latency_ms: float,
    faults: tuple[str, ...],
    seed: int,
    servo_id: int,
    baud: int,
    fps: float,
    current_limit: float,
    recalibrate: bool,
    thresholds_file: str | None,
    max_orientation_error: float | None,
    max_translation_error: float | None,
    max_hysteresis: float | None,
    quiet: bool,
    as_json: bool,
) -> None:
    """Run the driver N periods, record servo and camera, compare with the target."""
    from mpcmech.errors import AbortedSafely
    from rig.run import RunOptions, SimOptions, run_rig

    th = load_thresholds(
        thresholds_file,
        _overrides(max_orientation_error, max_translation_error, max_hysteresis),
    )
    opts = RunOptions(
        out=Path(out),
        port=port,
        camera=camera,
        camera_calib=Path(camera_calib) if camera_calib else None,
        rpm=rpm,
        periods=periods,
        direction=direction,
        sim=sim,
        servo_id=servo_id,
        baud=baud,
        fps=fps,
        current_limit_a=current_limit,
        recalibrate=recalibrate,
        thresholds=th,
        sim_options=SimOptions(
            backlash_deg=backlash_deg,
            compliance_deg_per_nm=compliance,
            friction_nm=friction,
            phase_offset_deg=plant_phase,
            camera_latency_s=camera_latency_ms / 1000.0,
            faults=list(faults),
            seed=seed,
        ),
        progress=_progress(quiet, as_json),
    )
    try:
        summary = run_rig(opts)
    except AbortedSafely:
        path = Path(out) / "rig" / "summary.json"
        if path.exists():
            _show(json.loads(path.read_text()), as_json, quiet)
        raise
    _show(summary, as_json, quiet, out)
    _exit_for(summary)


@rig_group.command("report")
@click.argument("out", type=click.Path())
@click.option(
    "--camera-calib",
    type=click.Path(),
    default=None,
    help="camera.yaml (needed to track frames of a real camera)",
)
@_thresholds_opts
@click.option("--quiet", is_flag=True)
@click.option("--json", "as_json", is_flag=True)
def rig_report_command(
    out: str,
    camera_calib: str | None,
    thresholds_file: str | None,
    max_orientation_error: float | None,
    max_translation_error: float | None,
    max_hysteresis: float | None,
    quiet: bool,
    as_json: bool,
) -> None:
    """Rebuild OUT/rig/ (summary.json, plots, report.html) from the log, complete or not."""
    from rig.run import report_from_log

    overrides = _overrides(max_orientation_error, max_translation_error, max_hysteresis)
    th = None
    if thresholds_file or any(v is not None for v in overrides.values()):
        th = load_thresholds(thresholds_file, overrides)
    summary = report_from_log(
        Path(out), thresholds=th, camera_calib=Path(camera_calib) if camera_calib else None
    )
    _show(summary, as_json, quiet, out)
    _exit_for(summary)


@click.command("demo")
@click.option("-o", "--output", "out", type=click.Path(), default="mpcmech-demo", show_default=True)
@click.option("--workers", type=int, default=2, show_default=True, help="synthesis workers")
@click.option("--quiet", is_flag=True)
def demo_command(out: str, workers: int, quiet: bool) -> None:
    """The whole pipeline on the bundled example, on simulated hardware."""
    from rig.demo import run_demo

    code = run_demo(Path(out), workers=workers, quiet=quiet)
    if code:
        raise SystemExit(code)  # the rig run's verdict: 3 fail, 4 aborted
