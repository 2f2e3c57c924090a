"""Virtual-servo-only tests: faults, CRC errors, loads, jams, safety exits, the CLI.

All traffic goes through the real dynamixel_sdk (PortHandler/PacketHandler, via the
driver or directly) over a real pty; the simulator's in-process API only applies loads
and faults and looks at the shaft, as the physics plant will.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from dynamixel_sdk import COMM_RX_TIMEOUT, COMM_SUCCESS, GroupSyncRead, PacketHandler

from mpcmech.errors import AbortedSafely
from rig import dxl_table as T
from rig.servo import (
    BusError,
    BusLost,
    BusWatchdogTripped,
    HardwareFault,
    JamDetected,
    JamDetector,
    ServoBus,
    ServoError,
    ServoStatusError,
)
from rig.simulated.motor import MotorParams
from rig.simulated.protocol import build_packet
from rig.simulated.servo_bus import FaultConfig, VirtualBus, VirtualServo


@pytest.fixture
def vbus(tmp_path: Path):  # type: ignore[no-untyped-def]
    bus = VirtualBus(ids=[1, 2], link=tmp_path / "dxl").start()
    yield bus
    bus.stop()


@pytest.fixture
def bus(vbus: VirtualBus):  # type: ignore[no-untyped-def]
    with ServoBus(vbus.port) as b:
        yield b


def _velocity_servo(bus: ServoBus, dxl_id: int = 1, current_limit_a: float = 1.2):
    s = bus.servo(dxl_id)
    s.configure(
        mode="velocity",
        profile_acceleration_rad_s2=math.radians(2000),
        current_limit_a=current_limit_a,
    )
    return s


# --- protocol ------------------------------------------------------------------------------


def test_bad_crc_is_answered_with_crc_error_and_ignored_on_broadcast(
    bus: ServoBus, vbus: VirtualBus
) -> None:
    port, ph = bus.port, PacketHandler(2.0)
    good = build_packet(1, T.INST_WRITE, bytes((T.ADDR_LED, 0, 1)))
    bad = good[:-1] + bytes([good[-1] ^ 0x55])
    port.clearPort()
    port.writePort(bad)
    port.setPacketTimeout(11)
    rx, comm = ph.rxPacket(port, False)
    assert comm == COMM_SUCCESS
    assert rx[4] == 1 and rx[8] == T.ERR_CRC
    assert bus.read_int(1, T.ADDR_LED, 1) == 0  # not executed
    # Broadcast with a bad CRC: nobody answers, nothing happens.
    good_b = build_packet(T.BROADCAST_ID, T.INST_WRITE, bytes((T.ADDR_LED, 0, 1)))
    port.clearPort()
    port.writePort(good_b[:-1] + bytes([good_b[-1] ^ 0x55]))
    port.setPacketTimeout(11)
    _, comm = ph.rxPacket(port, False)
    port.is_using = False
    assert comm == COMM_RX_TIMEOUT
    assert bus.read_int(2, T.ADDR_LED, 1) == 0


def test_wrong_length_and_unknown_instruction(bus: ServoBus) -> None:
    port, ph = bus.port, PacketHandler(2.0)
    for raw, code in (
        (build_packet(1, T.INST_READ, bytes((132, 0, 4))), T.ERR_DATA_LENGTH),
        (build_packet(1, 0x42, b""), T.ERR_INSTRUCTION),
    ):
        port.clearPort()
        port.writePort(raw)
        port.setPacketTimeout(11)
        rx, comm = ph.rxPacket(port, False)
        assert comm == COMM_SUCCESS and rx[8] == code


def test_return_delay_is_honoured(bus: ServoBus) -> None:
    def fastest_ping() -> float:
        best = math.inf
        for _ in range(20):
            t0 = time.perf_counter()
            assert bus.ping(1) == 1020
            best = min(best, time.perf_counter() - t0)
        return best

    # A lower bound only: the servo must wait at least 254 * 2 us before it answers (a
    # pty round trip without the delay is a fraction of that).
    bus.write_int(1, T.ADDR_RETURN_DELAY_TIME, 1, 254)
    assert fastest_ping() >= 254 * 2e-6


def test_fast_sync_read_two_ids(bus: ServoBus) -> None:
    group = GroupSyncRead(bus.port, PacketHandler(2.0), T.ADDR_MODEL_NUMBER, 2)
    group.addParam(1)
    group.addParam(2)
    assert group.fastSyncRead() == COMM_SUCCESS
    assert group.getData(1, 0, 2) == group.getData(2, 0, 2) == 1020


def test_factory_reset_keeps_id_and_restores_mode(bus: ServoBus) -> None:
    s = bus.servo(2)
    s.set_operating_mode("velocity")
    comm, err = PacketHandler(2.0).factoryReset(bus.port, 2, 0x02)
    assert (comm, err) == (COMM_SUCCESS, 0)
    time.sleep(0.01)
    assert bus.read_int(2, T.ADDR_OPERATING_MODE, 1) == T.MODE_POSITION
    assert bus.ping(2) == 1020


def test_xl430_reports_load_not_current(tmp_path: Path) -> None:
    with (
        VirtualBus(ids=[3], model="XL430-W250", link=tmp_path / "xl") as vb,
        ServoBus(vb.port) as bus,
    ):
        s = bus.servo(3)
        assert s.model.name == "XL430-W250" and not s.has_current_sensing
        with pytest.raises(ServoError):
            s.set_current_limit(1.0)
        with pytest.raises(ServoStatusError) as err:  # no Goal Current on this model
            bus.write_int(3, T.ADDR_GOAL_CURRENT, 2, 10)
        assert err.value.code == T.ERR_ACCESS
        s.configure(mode="extended")
        s.torque_on()
        vb.set_load_torque(3, 0.75)  # half the stall torque
        time.sleep(0.1)
        st = s.read_state()
        assert st.current_a is None
        assert st.load_fraction == pytest.approx(-0.5, abs=0.05)  # motor pushes back
        s.torque_off()


# --- loads and the motor model ------------------------------------------------------------


def test_load_torque_shows_as_current_and_current_limit_holds(
    bus: ServoBus, vbus: VirtualBus
) -> None:
    s = bus.servo(1)
    s.configure(mode="extended", current_limit_a=0.8)
    s.torque_on()
    kt = s.model.torque_constant
    vbus.set_load_torque(1, -1.0)
    time.sleep(0.15)
    st = s.read_state()
    assert st.current_a == pytest.approx(1.0 / kt, rel=0.1)  # 1 Nm at ~1.78 Nm/A
    assert abs(vbus.shaft_angle(1)) < math.radians(1.0)
    # Beyond what 0.8 A can hold: the servo is back-driven at the current limit.
    vbus.set_load_torque(1, -2.5)
    time.sleep(0.2)
    st = s.read_state()
    assert st.current_a == pytest.approx(0.8, abs=0.02)
    assert vbus.shaft_angle(1) < -math.radians(5.0)
    assert st.hardware_error == 0  # the limit is protection, not overload
    vbus.set_load_torque(1, 0.0)
    s.torque_off()


def test_load_function_follows_the_shaft(bus: ServoBus, vbus: VirtualBus) -> None:
    # A spring of 2 Nm/rad about 0: the servo holding 30 degrees feels about 1.05 Nm.
    s = bus.servo(1)
    s.configure(
        mode="extended",
        profile_velocity_rad_s=math.radians(180),
        profile_acceleration_rad_s2=math.radians(1000),
    )
    vbus.set_load_function(1, lambda theta, omega: -2.0 * theta)
    s.torque_on()
    s.move_to(math.radians(30))
    time.sleep(0.1)
    st = s.read_state()
    assert st.current_a * s.model.torque_constant == pytest.approx(2.0 * math.radians(30), rel=0.1)
    vbus.set_load_function(1, None)
    s.torque_off()


def test_velocity_run_stalls_when_load_exceeds_torque_limit(
    bus: ServoBus, vbus: VirtualBus
) -> None:
    s = _velocity_servo(bus, current_limit_a=0.5)
    s.torque_on()
    vbus.set_brake_torque(1, 3.0)  # 0.5 A gives ~0.9 Nm: cannot turn against 3 Nm
    log = s.run_velocity(math.radians(90), duration_s=0.4)
    assert max(abs(x.velocity_rad_s) for x in log) < math.radians(5)
    assert log[-1].current_a == pytest.approx(0.5, abs=0.03)
    vbus.set_brake_torque(1, 0.0)
    s.torque_off()


# --- faults --------------------------------------------------------------------------------


def test_retries_recover_dropped_and_corrupt_replies(bus: ServoBus, vbus: VirtualBus) -> None:
    s = bus.servo(1)
    vbus.faults.drop_next = 2
    st = s.read_state()
    assert st.voltage_v == pytest.approx(12.0)
    assert bus.stats.rx_timeouts == 2 and bus.stats.retries == 2
    vbus.faults.corrupt_next = 1
    assert bus.read_int(1, T.ADDR_MODEL_NUMBER, 2) == 1020
    assert bus.stats.rx_corrupt + bus.stats.rx_timeouts == 3
    assert bus.stats.retries == 3 and bus.stats.failures == 0
    assert vbus.replies_dropped == 2 and vbus.replies_corrupted == 1


def test_late_reply_is_not_taken_for_the_next_answer(bus: ServoBus, vbus: VirtualBus) -> None:
    """A write's status carries no data: if a late one were read as the answer to the next
    write, a refused goal would look accepted (seen once in CI on a loaded machine).

    Timeline (T = host receive timeout, 66 ms on a pty; every reply 40 ms slow): write A's
    reply is held back until 40 ms + 1.3 T. Without settling, the retry of A is answered at
    T + 40 ms, write B goes out then, and A's late reply lands inside B's wait."""
    s = bus.servo(1)
    s.set_operating_mode("velocity")
    limit = bus.read_int(1, T.ADDR_VELOCITY_LIMIT, 4)
    timeout_s = (bus.port.latency_timer_ms * 2.0 + 2.0) * 1e-3
    vbus.faults.latency_s = 0.040
    vbus.faults.late_next_s = 1.3 * timeout_s
    bus.write_int(1, T.ADDR_GOAL_VELOCITY, 4, limit // 2)  # accepted; its status comes late
    assert bus.stats.rx_timeouts == 1 and vbus.replies_late == 1
    with pytest.raises(ServoStatusError) as err:
        bus.write_int(1, T.ADDR_GOAL_VELOCITY, 4, limit + 1)
    assert err.value.code == T.ERR_DATA_LIMIT
    assert bus.stats.late_bytes_dropped == 11  # one status packet without data


def test_random_drops_and_corruption_with_latency(bus: ServoBus, vbus: VirtualBus) -> None:
    vbus.faults.drop_rate = 0.15
    vbus.faults.corrupt_rate = 0.15
    vbus.faults.latency_s = 0.002
    bus.retries = 6
    s = bus.servo(1)
    t0 = time.monotonic()
    for _ in range(40):
        assert s.read_state().voltage_v == pytest.approx(12.0)
    assert time.monotonic() - t0 > 40 * 0.002  # the latency is really there
    assert bus.stats.retries > 0
    assert bus.stats.failures == 0


def test_dead_bus_raises_then_recovers(bus: ServoBus, vbus: VirtualBus) -> None:
    s = bus.servo(1)
    vbus.faults.drop_rate = 1.0
    with pytest.raises(BusError):
        s.read_state()
    assert bus.stats.failures == 1
    vbus.faults.drop_rate = 0.0
    assert s.read_state().hardware_error == 0


def test_overload_shutdown_then_reboot(bus: ServoBus, vbus: VirtualBus) -> None:
    s = _velocity_servo(bus)
    s.torque_on()
    vbus.trigger_overload(1)
    st = s.read_state()
    assert st.hardware_error & T.HWERR_OVERLOAD
    assert not s.torque_enabled()  # Shutdown (63) includes overload by default
    with pytest.raises(HardwareFault) as err:
        s.torque_on()  # refused until reboot
    assert "overload" in str(err.value) and "reboot" in str(err.value)
    comm, error = PacketHandler(2.0).write1ByteTxRx(bus.port, 1, T.ADDR_TORQUE_ENABLE, 1)
    assert error == T.ERR_RESULT_FAIL | T.ERRBIT_ALERT
    s.reboot()
    assert s.read_state().hardware_error == 0
    s.torque_on()
    s.torque_off()


def test_real_overload_from_a_stall(tmp_path: Path) -> None:
    servo = VirtualServo(
        1,
        motor=MotorParams(
            stall_torque_nm=4.1, stall_current_a=2.3, no_load_speed_rad_s=4.8, overload_time_s=0.3
        ),
    )
    with VirtualBus(servos=[servo], link=tmp_path / "ov") as vb, ServoBus(vb.port) as bus:
        s = bus.servo(1)
        s.configure(mode="extended", current_limit_a=2.3 * 1.2)  # at the maximum
        s.torque_on()
        vb.set_brake_torque(1, 20.0)
        with pytest.raises(HardwareFault) as err:
            s.move_to(math.radians(90), timeout_s=3.0)
        assert "overload" in str(err.value)
        assert not vb.servo(1).torque_on


def test_voltage_error_is_reported_as_hardware_fault(bus: ServoBus, vbus: VirtualBus) -> None:
    s = _velocity_servo(bus)
    s.torque_on()
    vbus.set_supply_voltage(1, 8.0)
    with pytest.raises(HardwareFault) as err:
        s.run_velocity(math.radians(30), duration_s=1.0)
    assert "input voltage" in str(err.value)
    assert not vbus.servo(1).torque_on  # the driver turned it off


def test_fault_specs_parse() -> None:
    cfg = FaultConfig.parse(
        [
            "drop=0.1",
            "corrupt=5%",
            "latency=5ms",
            "overload=2s",
            "voltage=1.5",
            "disconnect=3s",
            "seed=7",
        ]
    )
    assert (cfg.drop_rate, cfg.corrupt_rate, cfg.latency_s) == (0.1, 0.05, 0.005)
    assert (cfg.overload_after_s, cfg.voltage_after_s, cfg.disconnect_after_s) == (2, 1.5, 3)
    for bad in ("drop=2", "latency=fast", "nonsense=1", "drop"):
        with pytest.raises(ValueError):
            FaultConfig.parse([bad])


def test_timed_overload_fault(tmp_path: Path) -> None:
    faults = FaultConfig(overload_after_s=0.2)
    with VirtualBus(ids=[1], link=tmp_path / "t", faults=faults) as vb, ServoBus(vb.port) as bus:
        s = _velocity_servo(bus)
        s.torque_on()
        with pytest.raises(HardwareFault):
            s.run_velocity(math.radians(60), duration_s=2.0)
        assert bus.last_states[1].hardware_error & T.HWERR_OVERLOAD


# --- safety --------------------------------------------------------------------------------


def test_jam_detector_stops_a_stalled_motion_with_torque_off(
    bus: ServoBus, vbus: VirtualBus
) -> None:
    s = _velocity_servo(bus, current_limit_a=1.2)
    jam = JamDetector(current_a=1.0, following_error_rad=math.radians(20), window_s=0.1)
    jammed_at: list[float] = []

    def on_state(st) -> None:  # type: ignore[no-untyped-def]
        if not jammed_at and st.position_rad > math.radians(45):
            vbus.set_brake_torque(1, 50.0)  # the printed part jams
            jammed_at.append(st.time)

    with pytest.raises(AbortedSafely) as err:
        # The jam detector is under test, not the bus watchdog: 0.5 s keeps a pause of
        # this loaded test process (CI once stalled it >0.1 s before 45°, and the servo
        # stopped itself) from ending the motion before the jam.
        with bus.guard(servo_watchdog_s=0.5):
            s.torque_on()
            s.run_velocity(math.radians(120), duration_s=3.0, jam=jam, on_state=on_state)
    msg = str(err.value)
    assert msg.startswith("jam on servo 1 at driver angle ")
    assert "current" in msg and msg.endswith("torque off")
    assert "\n" not in msg
    cause = err.value.__cause__
    assert isinstance(cause, JamDetected)
    assert cause.event.time - jammed_at[0] < 0.5  # window 0.1 s plus the current rise
    assert math.degrees(cause.event.position_rad) == pytest.approx(45, abs=10)
    assert not vbus.servo(1).torque_on
    assert vbus.servo(1).get("bus_watchdog") == 0  # disarmed again


def test_jam_by_following_error_in_position_mode(bus: ServoBus, vbus: VirtualBus) -> None:
    s = bus.servo(1)
    s.configure(
        mode="extended",
        profile_velocity_rad_s=math.radians(180),
        profile_acceleration_rad_s2=math.radians(1000),
        current_limit_a=3.0,
    )
    s.torque_on()
    vbus.set_brake_torque(1, 50.0)
    jam = JamDetector(current_a=None, following_error_rad=math.radians(10), window_s=0.05)
    with pytest.raises(JamDetected) as err:
        s.move_to(math.radians(180), jam=jam, timeout_s=3.0)
    assert "following error" in str(err.value)
    assert not vbus.servo(1).torque_on


def test_ctrl_c_turns_torque_off(bus: ServoBus, vbus: VirtualBus) -> None:
    s = _velocity_servo(bus)
    with pytest.raises(AbortedSafely) as err:
        with bus.guard():
            s.torque_on()
            s.set_goal_velocity(1.0)
            s.read_state()
            raise KeyboardInterrupt
    assert "interrupted" in str(err.value) and "torque off" in str(err.value)
    assert not vbus.servo(1).torque_on


def test_sigterm_turns_torque_off(bus: ServoBus, vbus: VirtualBus) -> None:
    s = _velocity_servo(bus)
    with pytest.raises(AbortedSafely) as err:
        with bus.guard():
            s.torque_on()
            s.set_goal_velocity(1.0)
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(100):
                s.read_state()
    assert "SIGTERM" in str(err.value)
    assert not vbus.servo(1).torque_on
    assert signal.getsignal(signal.SIGTERM) is not None  # handler restored


def test_host_watchdog_turns_torque_off_when_the_loop_stalls(
    bus: ServoBus, vbus: VirtualBus
) -> None:
    s = _velocity_servo(bus)
    with pytest.raises(AbortedSafely) as err:
        with bus.guard(host_watchdog_s=0.2, servo_watchdog_s=None):
            s.torque_on()
            s.set_goal_velocity(1.0)
            s.read_state()
            time.sleep(0.5)  # the control loop hangs (camera, plant, ...)
            assert not vbus.servo(1).torque_on  # already off, by the watchdog thread
            s.read_state()
    assert "watchdog" in str(err.value)


def test_lost_bus_is_one_line_and_the_servo_watchdog_stops_the_motor(
    bus: ServoBus, vbus: VirtualBus
) -> None:
    s = _velocity_servo(bus)
    with pytest.raises(AbortedSafely) as err:
        with bus.guard(servo_watchdog_s=0.1):
            s.torque_on()
            threading.Timer(0.3, vbus.disconnect).start()
            s.run_velocity(math.radians(90), duration_s=3.0)
    msg = str(err.value)
    assert "bus lost" in msg and "driver angle" in msg and "bus watchdog" in msg
    assert isinstance(err.value.__cause__, BusLost)
    # Nobody can switch it off over the wire now; the servo's own watchdog stops it.
    time.sleep(0.25)
    assert abs(vbus.shaft_velocity(1)) < 0.05  # (this also brings the model up to now)
    assert vbus.servo(1).get("bus_watchdog") == -1  # Bus Watchdog Error
    assert vbus.servo(1).torque_on  # stopped, not limp: that is what the servo does
    assert not os.path.exists(vbus.port)  # the link went with the bus


def test_a_stalled_host_loop_stopped_by_the_servo_watchdog_ends_the_run(
    bus: ServoBus, vbus: VirtualBus
) -> None:
    s = _velocity_servo(bus)
    stalled: list[float] = []

    def on_state(st) -> None:  # type: ignore[no-untyped-def]
        if not stalled and st.position_rad > math.radians(20):
            stalled.append(st.position_rad)
            time.sleep(0.3)  # the loop hangs longer than the servo's 0.1 s bus watchdog

    with pytest.raises(AbortedSafely) as err:
        with bus.guard(servo_watchdog_s=0.1):
            s.torque_on()
            s.run_velocity(math.radians(90), duration_s=3.0, on_state=on_state)
    msg = str(err.value)
    assert msg.startswith("servo 1 stopped by its bus watchdog at driver angle ")
    assert msg.endswith("torque off") and "\n" not in msg
    assert isinstance(err.value.__cause__, BusWatchdogTripped)
    # It stopped where the loop hung, not 3 s of commanded motion later.
    assert math.degrees(err.value.__cause__.position_rad) < 20 + 90 * 0.3 + 5
    assert not vbus.servo(1).torque_on
    assert vbus.servo(1).get("bus_watchdog") == 0  # cleared again on the way out


def test_timed_disconnect_fault(tmp_path: Path) -> None:
    with (
        VirtualBus(ids=[1], link=tmp_path / "d", faults=FaultConfig(disconnect_after_s=0.2)) as vb,
        ServoBus(vb.port) as bus,
    ):
        s = bus.servo(1)
        with pytest.raises(BusLost):
            for _ in range(10000):
                s.read_state()


# --- command line --------------------------------------------------------------------------

CLI = [sys.executable, "-c", "from mpcmech.cli import main; main()"]


def _run(*args: str, timeout: float = 30) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def servo_sim(tmp_path: Path):  # type: ignore[no-untyped-def]
    procs: list[subprocess.Popen[str]] = []

    def start(*args: str) -> Path:
        link = tmp_path / f"sim{len(procs)}"
        p = subprocess.Popen(
            [*CLI, "servo-sim", "--link", str(link), *args], stderr=subprocess.PIPE, text=True
        )
        procs.append(p)
        for _ in range(200):
            if link.is_symlink():
                return link
            if p.poll() is not None:
                break
            time.sleep(0.025)
        raise AssertionError(f"servo-sim did not start: {p.stderr.read() if p.stderr else ''}")

    yield start
    for p in procs:
        if p.poll() is None:
            p.terminate()
        p.wait(timeout=10)


def test_cli_servo_sim_scan_move_and_clean_exit(servo_sim) -> None:  # type: ignore[no-untyped-def]
    link = servo_sim("--ids", "1,2", "--model", "XM430-W210")
    r = _run("servo", "scan", "--port", str(link))
    assert r.returncode == 0, r.stderr
    assert "ID   1  XM430-W210" in r.stdout and "ID   2  XM430-W210" in r.stdout
    r = _run("servo", "move", "--port", str(link), "--id", "2", "--by", "45", "--speed", "180")
    assert r.returncode == 0, r.stderr
    final_deg = float(r.stdout.splitlines()[-1].split()[1].rstrip("°"))
    assert final_deg == pytest.approx(45.0, abs=1.0)  # move_to settles within 1°
    r = _run("servo", "info", "--port", str(link), "--id", "2", "--json")
    assert r.returncode == 0 and '"torque_enabled": false' in r.stdout
    r = _run("servo", "torque-off", "--port", str(link))
    assert r.returncode == 0 and "torque off: 1, 2" in r.stdout


def test_cli_overload_fault_aborts_safely(servo_sim) -> None:  # type: ignore[no-untyped-def]
    link = servo_sim("--fault", "overload=0.3s")
    r = _run("servo", "move", "--port", str(link), "--velocity", "60", "--duration", "3")
    assert r.returncode == 4
    assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
    assert r.stderr.startswith("mpcmech: servo 1 hardware error: overload at driver angle ")
    assert r.stderr.strip().endswith("torque off")
    r = _run("servo", "move", "--port", str(link), "--by", "10")
    assert r.returncode == 4 and "reboot" in r.stderr
    r = _run("servo", "reboot", "--port", str(link))
    assert r.returncode == 0 and "hardware error: none" in r.stdout


def test_cli_errors_are_one_line(tmp_path: Path) -> None:
    r = _run("servo", "scan", "--port", str(tmp_path / "nothing"))
    assert r.returncode == 2 and r.stderr.startswith("mpcmech: ") and "Traceback" not in r.stderr
    r = _run("servo-sim", "--link", str(tmp_path / "x"), "--fault", "bogus=1")
    assert r.returncode == 2 and "--fault" in r.stderr and "Traceback" not in r.stderr


def test_servo_sim_removes_its_link_on_sigterm(tmp_path: Path) -> None:
    link = tmp_path / "l"
    p = subprocess.Popen(
        [*CLI, "servo-sim", "--link", str(link)], stderr=subprocess.PIPE, text=True
    )
    try:
        for _ in range(200):
            if link.is_symlink():
                break
            time.sleep(0.025)
        assert link.is_symlink()
        with ServoBus(str(link)) as bus:
            assert bus.ping(1) == 1020
        p.send_signal(signal.SIGTERM)
        assert p.wait(timeout=10) == 0
        assert not link.exists() and not link.is_symlink()
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
