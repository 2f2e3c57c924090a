"""Servo driver against a servo: the virtual bus over a pty, or a real one (-m hardware).

Every test here runs twice: against `VirtualBus` (served from a thread, reached through
a real pty by the real dynamixel_sdk PortHandler/PacketHandler), and against a real
servo when `--dxl-port` is given (`pytest -m hardware --dxl-port /dev/ttyUSB0`).
Tests that need two IDs or the simulator's in-process API are in test_servo_sim.py or
skip on hardware with the reason.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import pytest
from dynamixel_sdk import (
    COMM_SUCCESS,
    GroupBulkRead,
    GroupBulkWrite,
    GroupSyncRead,
    GroupSyncWrite,
    PacketHandler,
)

from rig import dxl_table as T
from rig.servo import JamDetected, JamDetector, ServoBus, ServoStatusError, XSeriesServo
from rig.simulated.motor import trapezoid_time
from rig.simulated.servo_bus import VirtualBus


@dataclass
class Target:
    port: str
    baud: int
    ids: list[int]
    virtual: VirtualBus | None


@pytest.fixture(params=["virtual", pytest.param("hardware", marks=pytest.mark.hardware)])
def target(request: pytest.FixtureRequest, tmp_path) -> Target:  # type: ignore[no-untyped-def]
    if request.param == "virtual":
        vbus = VirtualBus(ids=[1, 2], model="XM430-W350", link=tmp_path / "dxl").start()
        request.addfinalizer(vbus.stop)
        return Target(vbus.port, 57600, [1, 2], vbus)
    port = request.config.getoption("--dxl-port")
    return Target(
        port, request.config.getoption("--dxl-baud"), [request.config.getoption("--dxl-id")], None
    )


@pytest.fixture
def bus(target: Target):  # type: ignore[no-untyped-def]
    with ServoBus(target.port, target.baud) as b:
        yield b


@pytest.fixture
def servo(bus: ServoBus, target: Target) -> XSeriesServo:
    s = bus.servo(target.ids[0])
    s.torque_off()
    s.set_operating_mode("extended")
    s.set_profile(None, None)
    return s


def test_ping_reports_a_supported_model(bus: ServoBus, target: Target) -> None:
    number = bus.ping(target.ids[0])
    assert number in {m.number for m in T.MODELS.values()}
    assert bus.servo(target.ids[0]).model.number == number
    assert bus.ping(200) is None  # nobody at 200: the SDK times out, we say None
    assert bus.stats.rx_timeouts == bus.retries + 1


def test_scan_finds_every_servo(bus: ServoBus, target: Target) -> None:
    found = bus.scan()
    assert set(target.ids) <= set(found)
    assert bus.scan(ids=[target.ids[0], 199]) == {target.ids[0]: found[target.ids[0]]}


def test_mode_change_and_eeprom_lock(servo: XSeriesServo) -> None:
    servo.set_operating_mode("velocity")
    assert servo.bus.read_int(servo.id, T.ADDR_OPERATING_MODE, 1) == T.MODE_VELOCITY
    servo.set_operating_mode("extended")
    assert servo.bus.read_int(servo.id, T.ADDR_OPERATING_MODE, 1) == T.MODE_EXTENDED_POSITION
    servo.torque_on()
    try:
        with pytest.raises(ServoStatusError) as err:
            servo.set_operating_mode("velocity")
        assert err.value.code == T.ERR_ACCESS
        assert "EEPROM" in str(err.value)
        # RAM items stay writable with torque on.
        servo.bus.write_int(servo.id, T.ADDR_PROFILE_VELOCITY, 4, 100)
    finally:
        servo.torque_off()
    assert servo.bus.read_int(servo.id, T.ADDR_OPERATING_MODE, 1) == T.MODE_EXTENDED_POSITION


@pytest.mark.parametrize(
    "address,size,value,code",
    [
        (T.ADDR_STATUS_RETURN_LEVEL, 1, 3, T.ERR_DATA_RANGE),
        (T.ADDR_OPERATING_MODE, 1, 2, T.ERR_DATA_RANGE),
        (T.ADDR_PRESENT_POSITION, 4, 0, T.ERR_ACCESS),  # read-only
        (T.ADDR_MODEL_NUMBER, 2, 7, T.ERR_ACCESS),
        (T.ADDR_GOAL_POSITION, 1, 0, T.ERR_DATA_LENGTH),  # 1 byte of a 4-byte item
    ],
)
def test_range_and_access_errors(
    servo: XSeriesServo, address: int, size: int, value: int, code: int
) -> None:
    with pytest.raises(ServoStatusError) as err:
        servo.bus.write_int(servo.id, address, size, value)
    assert err.value.code == code


def test_goal_beyond_limit_is_refused(servo: XSeriesServo) -> None:
    limit = servo.bus.read_int(servo.id, T.ADDR_VELOCITY_LIMIT, 4)
    servo.set_operating_mode("velocity")
    with pytest.raises(ServoStatusError) as err:
        servo.bus.write_int(servo.id, T.ADDR_GOAL_VELOCITY, 4, limit + 1)
    assert err.value.code == T.ERR_DATA_LIMIT
    servo.set_operating_mode("position")
    servo.torque_on()
    try:
        with pytest.raises(ServoStatusError) as err:
            servo.bus.write_int(servo.id, T.ADDR_GOAL_POSITION, 4, 5000)  # > Max Position Limit
        assert err.value.code == T.ERR_DATA_LIMIT
    finally:
        servo.torque_off()


def test_profiled_move_takes_the_profile_time(servo: XSeriesServo) -> None:
    v, a = math.radians(180.0), math.radians(720.0)
    servo.set_profile(v, a)
    # What the servo will really use, after rounding to its units.
    v_used = T.velocity_units_to_rad_s(T.rad_s_to_velocity_units(v))
    a_used = T.accel_units_to_rad_s2(T.rad_s2_to_accel_units(a))
    servo.torque_on()
    try:
        start = servo.read_state()
        goal = start.position_rad + math.radians(270.0)
        expected = trapezoid_time(goal - start.position_rad, v_used, a_used)
        samples = []
        t0 = time.monotonic()
        end = servo.move_to(goal, on_state=samples.append, settle_rad=math.radians(0.5))
        took = end.time - t0
    finally:
        servo.torque_off()
    assert abs(end.position_rad - goal) < math.radians(0.5)
    # Real time on both sides; generous bounds, the profile is 1.75 s long.
    assert expected * 0.9 < took < expected * 1.25 + 0.15, (took, expected)
    peak = max(abs(s.velocity_rad_s) for s in samples)
    assert v_used * 0.9 < peak < v_used * 1.1
    # Mid-move the servo's own trajectory says the same speed.
    assert max(abs(s.velocity_trajectory_rad_s) for s in samples) == pytest.approx(v_used, 0.02)


def test_velocity_mode_runs_at_the_goal_speed(servo: XSeriesServo) -> None:
    servo.set_operating_mode("velocity")
    servo.set_profile(None, math.radians(1000.0))
    servo.torque_on()
    try:
        log = servo.run_velocity(math.radians(120.0), duration_s=0.8)
    finally:
        servo.torque_off()
    cruise = [s for s in log if s.time > log[0].time + 0.4]
    speed = sum(s.velocity_rad_s for s in cruise) / len(cruise)
    assert speed == pytest.approx(math.radians(120.0), rel=0.05)
    travelled = log[-1].position_rad - log[0].position_rad
    assert travelled == pytest.approx(math.radians(120.0) * (log[-1].time - log[0].time), rel=0.15)


def test_state_is_plausible(servo: XSeriesServo) -> None:
    st = servo.read_state()
    assert 5.0 < st.voltage_v < 17.0
    assert 0.0 < st.temperature_c < 80.0
    assert st.hardware_error == 0
    if servo.has_current_sensing:
        assert st.current_a is not None and st.load_fraction is None
    else:
        assert st.current_a is None and st.load_fraction is not None
    # The indirect block says what a plain read of each item says.
    pos = servo.bus.read_int(servo.id, T.ADDR_PRESENT_POSITION, 4, signed=True)
    assert T.rad_to_ticks(st.position_rad) == pytest.approx(pos, abs=2)
    volts = servo.bus.read_int(servo.id, T.ADDR_PRESENT_INPUT_VOLTAGE, 2)
    assert st.voltage_v == pytest.approx(volts * 0.1, abs=0.25)


def test_sync_and_bulk_read_write_two_ids(bus: ServoBus, target: Target) -> None:
    if len(target.ids) < 2:
        pytest.skip("needs two servos on the bus")
    a, b = target.ids[:2]
    port, ph = bus.port, PacketHandler(2.0)
    for i in (a, b):
        assert ph.write1ByteTxRx(port, i, T.ADDR_TORQUE_ENABLE, 0)[0] == COMM_SUCCESS
    # SYNC_WRITE one item to both, SYNC_READ it back from both.
    sw = GroupSyncWrite(port, ph, T.ADDR_PROFILE_VELOCITY, 4)
    sw.addParam(a, list(T.pack(111, 4)))
    sw.addParam(b, list(T.pack(222, 4)))
    assert sw.txPacket() == COMM_SUCCESS
    sr = GroupSyncRead(port, ph, T.ADDR_PROFILE_VELOCITY, 4)
    sr.addParam(a)
    sr.addParam(b)
    assert sr.txRxPacket() == COMM_SUCCESS
    assert (
        sr.getData(a, T.ADDR_PROFILE_VELOCITY, 4),
        sr.getData(b, T.ADDR_PROFILE_VELOCITY, 4),
    ) == (111, 222)
    # BULK_WRITE different items, BULK_READ different items.
    bw = GroupBulkWrite(port, ph)
    bw.addParam(a, T.ADDR_PROFILE_ACCELERATION, 4, list(T.pack(33, 4)))
    bw.addParam(b, T.ADDR_LED, 1, [1])
    assert bw.txPacket() == COMM_SUCCESS
    br = GroupBulkRead(port, ph)
    br.addParam(a, T.ADDR_PROFILE_ACCELERATION, 4)
    br.addParam(b, T.ADDR_LED, 1)
    assert br.txRxPacket() == COMM_SUCCESS
    assert br.getData(a, T.ADDR_PROFILE_ACCELERATION, 4) == 33
    assert br.getData(b, T.ADDR_LED, 1) == 1
    # The driver's own wrappers and the state read of both in one sync read.
    bus.bulk_write([(a, T.ADDR_LED, 1, 0), (b, T.ADDR_LED, 1, 0)])
    assert bus.bulk_read([(a, T.ADDR_LED, 1), (b, T.ADDR_MODEL_NUMBER, 2)])[b] == T.pack(
        bus.ping(b) or 0, 2
    )
    states = bus.read_states([bus.servo(a), bus.servo(b)])
    assert set(states) == {a, b}
    assert states[a].time == states[b].time  # one transaction


def test_byte_stuffing_both_ways(servo: XSeriesServo, target: Target) -> None:
    # -131073 ticks (32 turns back, in extended position range) is FF FF FD FF on the
    # wire: the instruction and the status packet both need a stuffed FD.
    value = -131073
    assert T.pack(value, 4) == bytes((0xFF, 0xFF, 0xFD, 0xFF))
    servo.bus.write_int(servo.id, T.ADDR_GOAL_POSITION, 4, value)  # torque is off
    if target.virtual is not None:
        assert b"\xff\xff\xfd\xfd\xff" in target.virtual.last_raw  # stuffed on the way in
    assert servo.bus.read_int(servo.id, T.ADDR_GOAL_POSITION, 4, signed=True) == value
    # The raw bytes, as the servo sent them (stuffed) and the SDK unstuffed them.
    data = servo.bus.read(servo.id, T.ADDR_GOAL_POSITION, 4)
    assert data == bytes((0xFF, 0xFF, 0xFD, 0xFF))
    # Leave the goal where the shaft is, so no later torque-on chases 32 turns.
    here = servo.bus.read_int(servo.id, T.ADDR_PRESENT_POSITION, 4, signed=True)
    servo.bus.write_int(servo.id, T.ADDR_GOAL_POSITION, 4, here)


def test_reg_write_waits_for_action(servo: XSeriesServo) -> None:
    port, ph = servo.bus.port, PacketHandler(2.0)
    comm, err = ph.regWriteTxRx(port, servo.id, T.ADDR_LED, 1, [1])
    assert (comm, err) == (COMM_SUCCESS, 0)
    assert servo.bus.read_int(servo.id, T.ADDR_REGISTERED_INSTRUCTION, 1) == 1
    assert servo.bus.read_int(servo.id, T.ADDR_LED, 1) == 0
    assert ph.action(port, T.BROADCAST_ID) == COMM_SUCCESS
    time.sleep(0.01)
    assert servo.bus.read_int(servo.id, T.ADDR_LED, 1) == 1
    assert servo.bus.read_int(servo.id, T.ADDR_REGISTERED_INSTRUCTION, 1) == 0
    servo.bus.write_int(servo.id, T.ADDR_LED, 1, 0)


def test_status_return_level(servo: XSeriesServo) -> None:
    port, ph = servo.bus.port, PacketHandler(2.0)
    try:
        # The write that sets level 1 is itself not answered (level applies at once).
        ph.write1ByteTxRx(port, servo.id, T.ADDR_STATUS_RETURN_LEVEL, 1)
        assert servo.bus.read_int(servo.id, T.ADDR_STATUS_RETURN_LEVEL, 1) == 1
        # Level 1: reads answer, writes do not (the SDK sees a timeout, the write happens).
        comm, _ = ph.write1ByteTxRx(port, servo.id, T.ADDR_LED, 1)
        assert comm != COMM_SUCCESS
        assert servo.bus.read_int(servo.id, T.ADDR_LED, 1) == 1
        assert ph.ping(port, servo.id)[1] == COMM_SUCCESS
    finally:
        ph.write1ByteTxRx(port, servo.id, T.ADDR_STATUS_RETURN_LEVEL, 2)
        servo.bus.write_int(servo.id, T.ADDR_LED, 1, 0)
    assert servo.bus.read_int(servo.id, T.ADDR_STATUS_RETURN_LEVEL, 1) == 2


def test_reboot_resets_ram(servo: XSeriesServo) -> None:
    servo.bus.write_int(servo.id, T.ADDR_PROFILE_VELOCITY, 4, 77)
    servo.torque_on()
    servo.reboot()
    assert servo.bus.read_int(servo.id, T.ADDR_PROFILE_VELOCITY, 4) == 0
    assert not servo.torque_enabled()
    # EEPROM survives a reboot.
    assert servo.operating_mode == T.MODE_EXTENDED_POSITION
    assert servo.read_state().hardware_error == 0


def test_jam_detector_trips_and_turns_torque_off(servo: XSeriesServo) -> None:
    # A threshold of zero trips on the first effort reading: safe on a real bench servo
    # with nothing attached, and it runs the whole stop path (the stall itself is in
    # test_servo_sim.py, where a load can be applied).
    servo.set_operating_mode("velocity")
    servo.set_profile(None, math.radians(500.0))
    jam = JamDetector(current_a=0.0, load_fraction=0.0, following_error_rad=None, window_s=0.05)
    servo.torque_on()
    with pytest.raises(JamDetected) as err:
        servo.run_velocity(math.radians(60.0), duration_s=3.0, jam=jam)
    assert err.value.event.reason.startswith(("current", "load"))
    assert not servo.torque_enabled()
