"""`mpcmech servo scan|info|move|torque-off` and `mpcmech servo-sim`.

Bench tools: they talk to a real servo, or to the virtual bus that `servo-sim` serves on
a pty, through the same driver (`rig.servo`). Angles on the command line are degrees.
"""

from __future__ import annotations

import json
import math
import signal
import sys

import click

from mpcmech.errors import AbortedSafely, InputError
from rig import dxl_table as T
from rig.servo import DEFAULT_BAUD, JamDetector, ServoBus, ServoState


def _parse_ids(text: str | None, option: str = "--ids") -> list[int] | None:
    """ "1,2,5-7" -> [1, 2, 5, 6, 7]."""
    if text is None:
        return None
    ids: list[int] = []
    try:
        for part in text.split(","):
            part = part.strip()
            if not part:
                continue
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                ids.extend(range(lo, hi + 1))
            else:
                ids.append(int(part))
    except ValueError:
        raise InputError("command line", option, f"{text!r} is not a list of IDs") from None
    bad = [i for i in ids if not 0 <= i <= T.MAX_ID]
    if bad or not ids:
        raise InputError("command line", option, f"IDs must be in 0..{T.MAX_ID}, got {text!r}")
    return sorted(set(ids))


def _port_options(f):  # type: ignore[no-untyped-def]
    f = click.option(
        "--baud", default=DEFAULT_BAUD, show_default=True, type=int, help="bus baud rate"
    )(f)
    f = click.option("--port", required=True, help="serial port, e.g. /dev/ttyUSB0")(f)
    return f


@click.group("servo")
def servo_group() -> None:
    """Bench tools for a Dynamixel X-series servo (real, or `mpcmech servo-sim`)."""


@servo_group.command("scan")
@_port_options
@click.option("--ids", default=None, help="ping only these IDs (e.g. 1-10); default broadcast")
@click.option("--json", "as_json", is_flag=True, help="print the result as JSON")
def scan_command(port: str, baud: int, ids: str | None, as_json: bool) -> None:
    """List the servos on the bus: ID, model."""
    with ServoBus(port, baud) as bus:
        found = bus.scan(_parse_ids(ids))
    rows = [
        {
            "id": i,
            "model_number": n,
            "model": (T.model_by_number(n).name if T.model_by_number(n) else "unknown"),
        }
        for i, n in found.items()
    ]
    if as_json:
        click.echo(json.dumps(rows))
        return
    if not rows:
        click.echo(f"no servo answered on {port} at {baud} bit/s")
    for r in rows:
        click.echo(f"ID {r['id']:3d}  {r['model']}  (model number {r['model_number']})")


@servo_group.command("info")
@_port_options
@click.option("--id", "dxl_id", default=1, show_default=True, type=int)
@click.option("--json", "as_json", is_flag=True)
def info_command(port: str, baud: int, dxl_id: int, as_json: bool) -> None:
    """Model, firmware, mode, limits and present state of one servo."""
    with ServoBus(port, baud) as bus:
        info = bus.servo(dxl_id).info()
        bus.servos.clear()  # looking is not touching: leave the torque as it was
    if as_json:
        click.echo(json.dumps(info))
        return
    for k, v in info.items():
        if k == "position_rad":
            k, v = "position_deg", round(math.degrees(float(v)), 2)  # type: ignore[arg-type]
        elif isinstance(v, float):
            v = round(v, 3)
        click.echo(f"{k:22s} {v}")


@servo_group.command("move")
@_port_options
@click.option("--id", "dxl_id", default=1, show_default=True, type=int)
@click.option(
    "--to",
    "to_deg",
    type=float,
    default=None,
    help="go to this angle (degrees, extended position mode)",
)
@click.option("--by", "by_deg", type=float, default=None, help="turn by this many degrees")
@click.option(
    "--velocity",
    "vel_deg_s",
    type=float,
    default=None,
    help="turn at this speed (deg/s, velocity mode) for --duration seconds",
)
@click.option("--duration", type=float, default=2.0, show_default=True)
@click.option(
    "--speed",
    "speed_deg_s",
    type=float,
    default=60.0,
    show_default=True,
    help="profile velocity for --to/--by (deg/s)",
)
@click.option(
    "--accel",
    "accel_deg_s2",
    type=float,
    default=360.0,
    show_default=True,
    help="profile acceleration (deg/s^2)",
)
@click.option(
    "--current-limit",
    "current_limit",
    type=float,
    default=1.0,
    show_default=True,
    help="current limit set in the servo and jam threshold (A; XM only)",
)
@click.option(
    "--max-lag",
    "max_lag_deg",
    type=float,
    default=15.0,
    show_default=True,
    help="jam when the shaft lags the profile by more (degrees)",
)
def move_command(
    port: str,
    baud: int,
    dxl_id: int,
    to_deg: float | None,
    by_deg: float | None,
    vel_deg_s: float | None,
    duration: float,
    speed_deg_s: float,
    accel_deg_s2: float,
    current_limit: float,
    max_lag_deg: float,
) -> None:
    """Move one servo, with the jam detector on and torque off at the end."""
    chosen = [x is not None for x in (to_deg, by_deg, vel_deg_s)]
    if sum(chosen) != 1:
        raise InputError("command line", "--to/--by/--velocity", "give exactly one of them")
    for name, value in (
        ("--speed", speed_deg_s),
        ("--accel", accel_deg_s2),
        ("--current-limit", current_limit),
        ("--duration", duration),
    ):
        if not math.isfinite(value) or value <= 0:
            raise InputError("command line", name, f"must be a positive number, got {value}")
    with ServoBus(port, baud) as bus:
        servo = bus.servo(dxl_id)
        mode = "velocity" if vel_deg_s is not None else "extended"
        servo.configure(
            mode=mode,
            profile_velocity_rad_s=math.radians(speed_deg_s),
            profile_acceleration_rad_s2=math.radians(accel_deg_s2),
            current_limit_a=current_limit,
        )
        jam = JamDetector(
            current_a=0.95 * current_limit if servo.has_current_sensing else None,
            load_fraction=None if servo.has_current_sensing else 0.8,
            following_error_rad=math.radians(max_lag_deg),
        )
        with bus.guard():
            servo.torque_on()
            start = servo.read_state()
            if vel_deg_s is not None:
                log = servo.run_velocity(math.radians(vel_deg_s), duration_s=duration, jam=jam)
                end = log[-1]
            else:
                goal = (
                    math.radians(to_deg)
                    if to_deg is not None
                    else start.position_rad + math.radians(by_deg or 0.0)
                )
                end = servo.move_to(goal, jam=jam)
        click.echo(_state_line(start, "from") + "\n" + _state_line(end, "to"))


def _state_line(st: ServoState, label: str) -> str:
    effort = (
        f"{st.current_a:.2f} A"
        if st.current_a is not None
        else f"load {100 * (st.load_fraction or 0):.0f} %"
    )
    return (
        f"{label:4s} {st.position_deg:9.2f}°  {math.degrees(st.velocity_rad_s):7.1f}°/s  "
        f"{effort}  {st.voltage_v:.1f} V  {st.temperature_c:.0f} °C"
    )


@servo_group.command("reboot")
@_port_options
@click.option("--id", "dxl_id", default=1, show_default=True, type=int)
def reboot_command(port: str, baud: int, dxl_id: int) -> None:
    """Reboot one servo: clears a hardware error (overload, ...) after a shutdown."""
    with ServoBus(port, baud) as bus:
        servo = bus.servo(dxl_id)
        servo.reboot()
        bits = servo.hardware_error()
    click.echo(f"servo {dxl_id} rebooted; hardware error: {T.describe_hardware_error(bits)}")


@servo_group.command("torque-off")
@_port_options
@click.option("--ids", default=None, help="IDs (default: every servo that answers a scan)")
def torque_off_command(port: str, baud: int, ids: str | None) -> None:
    """Turn torque off, on every servo found or on the IDs given."""
    with ServoBus(port, baud) as bus:
        targets = _parse_ids(ids) or sorted(bus.scan())
        confirmed = bus.torque_off_all(targets)
    missing = sorted(set(targets) - confirmed)
    click.echo(
        f"torque off: {', '.join(map(str, sorted(confirmed))) or 'none'}"
        + (f"; not confirmed: {', '.join(map(str, missing))}" if missing else "")
    )
    if missing:
        raise AbortedSafely(f"torque off not confirmed on ID {', '.join(map(str, missing))}")


@click.command("servo-sim")
@click.option(
    "--link",
    required=True,
    type=click.Path(dir_okay=False),
    help="symlink to create for the pty (give it to --port)",
)
@click.option("--ids", default="1", show_default=True, help="servo IDs, e.g. 1,2")
@click.option(
    "--model", default="XM430-W350", show_default=True, type=click.Choice(sorted(T.MODELS))
)
@click.option(
    "--fault",
    "faults",
    multiple=True,
    help="drop=RATE, corrupt=RATE, latency=5ms, overload=2s, voltage=1s, "
    "disconnect=3s, seed=N (repeatable)",
)
def servo_sim_command(link: str, ids: str, model: str, faults: tuple[str, ...]) -> None:
    """Serve a virtual Dynamixel bus on a pty linked at --link, until killed."""
    from rig.simulated.servo_bus import FaultConfig, VirtualBus

    try:
        cfg = FaultConfig.parse(faults)
    except ValueError as exc:
        raise InputError("command line", "--fault", str(exc)) from None
    id_list = _parse_ids(ids) or [1]
    bus = VirtualBus(id_list, model, link=link, faults=cfg)
    try:
        bus.open()
    except OSError as exc:
        raise InputError(link, "--link", f"cannot create the link: {exc}") from None

    def on_signal(signum: int, frame: object) -> None:
        bus.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    print(
        f"servo-sim: {model} ID {','.join(map(str, id_list))} on {bus.port} ({bus.slave_name})",
        file=sys.stderr,
        flush=True,
    )
    try:
        bus.serve_forever()
    finally:
        bus.close()
