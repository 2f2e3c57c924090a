"""Virtual Dynamixel bus: X-series servos answering Protocol 2.0 on a pseudo-terminal.

`VirtualBus` opens a pty, optionally symlinks its slave side at a path, and answers
every packet the real `dynamixel_sdk` sends there, byte for byte as a servo would:
header, byte stuffing, CRC-16, length checks, status return level, return delay, the
error codes, the control table with its access rules, and a motor model behind it
(`rig.simulated.motor`). It runs in a thread of the calling process (`start()`, or as a
context manager) or in the foreground (`serve_forever()`, what `mpcmech servo-sim` does).

In-process API for tests and a physics plant: `set_load_torque(id, nm)`,
`set_load_function(id, fn)`, `set_brake_torque(id, nm)`, `shaft_angle(id)`,
`shaft_velocity(id)`, `servo(id)`, `set_supply_voltage(id, volts)`,
`trigger_overload(id)`, `disconnect()`, and `faults` (a `FaultConfig` that may be changed
while the bus runs).
"""

from __future__ import annotations

import math
import os
import random
import select
import threading
import time
import tty
from collections.abc import Callable, Iterable
from dataclasses import dataclass

from rig import dxl_table as T
from rig.simulated.motor import MotorModel, MotorParams
from rig.simulated.protocol import Packet, PacketParser, build_packet, build_status, crc16

AMBIENT_C = 30.0
NOMINAL_SUPPLY_V = 12.0
FAULT_SUPPLY_V = 8.0  # below every X-series minimum voltage limit


class _WriteError(Exception):
    def __init__(self, code: int) -> None:
        super().__init__(code)
        self.code = code


@dataclass
class FaultConfig:
    """Faults the bus injects. Rates are per reply packet; times in seconds.

    `overload_after_s` / `voltage_after_s`: seconds after a servo's torque is first
    enabled; `disconnect_after_s`: seconds after the first instruction packet.
    `drop_next` / `corrupt_next` are one-shot counters (handy in tests); `late_next_s`
    holds the next reply back that long while the bus goes on serving, so it reaches the
    host after the host has given up on it (what a starved bus process does).
    """

    drop_rate: float = 0.0
    corrupt_rate: float = 0.0
    latency_s: float = 0.0
    overload_after_s: float | None = None
    voltage_after_s: float | None = None
    disconnect_after_s: float | None = None
    drop_next: int = 0
    corrupt_next: int = 0
    late_next_s: float = 0.0
    seed: int = 0

    @classmethod
    def parse(cls, specs: Iterable[str]) -> FaultConfig:
        """Parse `--fault` values: drop=0.1, corrupt=0.05, latency=5ms, overload=2s,
        voltage=1s, disconnect=3s (a bare number is seconds, or a rate for drop/corrupt)."""
        cfg = cls()
        for spec in specs:
            name, _, value = spec.partition("=")
            name = name.strip().lower()
            value = value.strip()
            if not value:
                raise ValueError(f"fault {spec!r}: expected NAME=VALUE")
            if name in ("drop", "corrupt"):
                rate = float(value.rstrip("%")) / (100.0 if value.endswith("%") else 1.0)
                if not 0.0 <= rate <= 1.0:
                    raise ValueError(f"fault {spec!r}: rate must be in [0, 1]")
                setattr(cfg, f"{name}_rate", rate)
                continue
            seconds = _parse_seconds(value, spec)
            if name == "latency":
                cfg.latency_s = seconds
            elif name == "overload":
                cfg.overload_after_s = seconds
            elif name == "voltage":
                cfg.voltage_after_s = seconds
            elif name == "disconnect":
                cfg.disconnect_after_s = seconds
            elif name == "seed":
                cfg.seed = int(value)
            else:
                raise ValueError(
                    f"fault {spec!r}: unknown fault (drop, corrupt, latency, overload, "
                    "voltage, disconnect)"
                )
        return cfg


def _parse_seconds(value: str, spec: str) -> float:
    try:
        if value.endswith("ms"):
            s = float(value[:-2]) / 1000.0
        elif value.endswith("s"):
            s = float(value[:-1])
        else:
            s = float(value)
    except ValueError:
        raise ValueError(f"fault {spec!r}: {value!r} is not a duration") from None
    if not math.isfinite(s) or s < 0:
        raise ValueError(f"fault {spec!r}: duration must be >= 0")
    return s


class VirtualServo:
    """One X-series servo: control table, instruction semantics and motor model."""

    def __init__(
        self,
        dxl_id: int,
        model: T.ModelSpec | str = "XM430-W350",
        *,
        motor: MotorParams | None = None,
    ) -> None:
        self.model = T.MODELS[model] if isinstance(model, str) else model
        self._motor_params = motor
        self._factory_id = dxl_id
        self.table = bytearray(T.TABLE_SIZE)
        self._reset_table(eeprom=True, keep_id=False, keep_baud=False)
        self.table[T.ADDR_ID] = dxl_id
        self.motor = MotorModel(
            motor
            or MotorParams(
                stall_torque_nm=self.model.stall_torque_nm,
                stall_current_a=self.model.stall_current_a,
                no_load_speed_rad_s=self.model.no_load_speed_rad_s,
            )
        )
        self.supply_v = NOMINAL_SUPPLY_V
        self.temperature = AMBIENT_C
        self.hardware_error = 0
        self.registered: tuple[int, bytes] | None = None
        self.pos_offset_ticks = 0  # multi-turn part removed by a mode change or reboot
        self.first_torque_on: float | None = None
        self.last_packet = time.monotonic()
        self.watchdog_tripped = False
        self.fired: set[str] = set()  # timed faults already injected
        self.born = time.monotonic()
        self._t = self.born  # model time: the motor has been simulated up to here
        self._now = self.born  # the instant of the last advance_to (≥ _t, < _t + dt)
        self._apply_limits()
        self._refresh()

    # --- table helpers ----------------------------------------------------------------

    @property
    def id(self) -> int:
        return self.table[T.ADDR_ID]

    def get(self, name: str) -> int:
        f = self.model.field(name)
        return T.unpack(self.table[f.address : f.address + f.size], f.signed)

    def _set(self, f: T.Field, value: int) -> None:
        self.table[f.address : f.address + f.size] = T.pack(value, f.size)

    def _setn(self, name: str, value: int) -> None:
        self._set(self.model.field(name), value)

    def _reset_table(self, *, eeprom: bool, keep_id: bool = True, keep_baud: bool = True) -> None:
        saved_id = self.table[T.ADDR_ID]
        saved_baud = self.table[T.ADDR_BAUD_RATE]
        for f in self.model.fields.values():
            if f.eeprom and not eeprom:
                continue
            self._set(f, f.initial)
        if eeprom:
            if keep_id:
                self.table[T.ADDR_ID] = saved_id
            if keep_baud:
                self.table[T.ADDR_BAUD_RATE] = saved_baud

    @property
    def torque_on(self) -> bool:
        return bool(self.table[T.ADDR_TORQUE_ENABLE])

    def _resolve(self, address: int) -> int:
        """The control-table address an access to `address` really touches (indirect)."""
        for ia, da in (
            (T.ADDR_INDIRECT_ADDRESS_1, T.ADDR_INDIRECT_DATA_1),
            (T.ADDR_INDIRECT_ADDRESS_29, T.ADDR_INDIRECT_DATA_29),
        ):
            if da <= address < da + T.INDIRECT_COUNT:
                i = address - da
                target = self.table[ia + 2 * i] | (self.table[ia + 2 * i + 1] << 8)
                if _is_indirect_data(target):
                    return address  # unmapped: plain storage byte
                return target
        return address

    # --- time -------------------------------------------------------------------------

    def advance_to(self, now: float, faults: FaultConfig | None = None) -> None:
        m = self.motor
        elapsed = now - self._t
        if elapsed <= 0:
            return
        if faults is not None and self.first_torque_on is not None:
            # Timed faults fire once per servo, so a REBOOT (or a restored supply) clears
            # them like the real thing.
            since = now - self.first_torque_on
            if (
                faults.overload_after_s is not None
                and since >= faults.overload_after_s
                and "overload" not in self.fired
            ):
                self.fired.add("overload")
                m.overloaded = True
            if (
                faults.voltage_after_s is not None
                and since >= faults.voltage_after_s
                and "voltage" not in self.fired
            ):
                self.fired.add("voltage")
                self.supply_v = FAULT_SUPPLY_V
        # Long idle gaps with nothing moving need no integration.
        idle = not m.torque_on and m.omega == 0.0 and m.load_torque == 0.0 and m.load_fn is None
        if idle or elapsed > 30.0:
            self._t = now
        else:
            dt = m.p.dt
            while self._t + dt <= now:
                self._check_watchdog(self._t)
                m.advance(dt)
                self._t += dt
        self._now = now
        self._check_hardware()
        # First-order heating: the winding loss is ~ I^2; a 60 s time constant.
        amps = m.current_a
        target = AMBIENT_C + 12.0 * (amps / self.model.stall_current_a) ** 2 * 3.0
        self.temperature += (target - self.temperature) * min(1.0, elapsed / 60.0)
        self._refresh()

    def _check_watchdog(self, now: float) -> None:
        wd = T.to_signed(self.table[T.ADDR_BUS_WATCHDOG], 1)
        if wd <= 0 or not self.torque_on or self.watchdog_tripped:
            return
        if now - self.last_packet > wd * T.BUS_WATCHDOG_UNIT_S:
            # The e-manual: the servo stops with Profile Acceleration/Velocity taken as 0,
            # the watchdog reads -1 and the goal values become read-only.
            self.watchdog_tripped = True
            self.table[T.ADDR_BUS_WATCHDOG] = 0xFF
            m = self.motor
            m.a_max = math.inf
            m.goal_omega = 0.0
            m.goal_theta = m.theta
            m.ref_theta = m.theta
            m.ref_omega = 0.0

    def _check_hardware(self) -> None:
        lo = self.get("min_voltage_limit") * T.V_PER_VOLTAGE_UNIT
        hi = self.get("max_voltage_limit") * T.V_PER_VOLTAGE_UNIT
        if not lo <= self.supply_v <= hi:
            self.hardware_error |= T.HWERR_INPUT_VOLTAGE
        if self.motor.overloaded:
            self.hardware_error |= T.HWERR_OVERLOAD
        if self.temperature > self.table[T.ADDR_TEMPERATURE_LIMIT]:
            self.hardware_error |= T.HWERR_OVERHEATING
        self.motor.supply_scale = max(0.0, min(1.2, self.supply_v / NOMINAL_SUPPLY_V))
        if self.hardware_error & self.table[T.ADDR_SHUTDOWN] and self.torque_on:
            self.table[T.ADDR_TORQUE_ENABLE] = 0
            self.motor.set_torque(False)

    def shaft_angle_now(self) -> float:
        """Shaft angle at the instant of the last `advance_to` (rad). The physics runs in
        whole steps of `dt`, so the state is up to one step old; carrying it forward at the
        shaft's speed gives the angle at that instant, as a real encoder read would. (Read
        off the step grid, the 100 Hz servo loop keeps one phase to the 1 ms grid for a whole
        sweep: a per-sweep timing bias of 0–1 ms, which moved the measured lag — and the
        hysteresis — by up to 0.25° at 40 rpm.)"""
        m = self.motor
        return m.theta + m.omega * max(0.0, min(m.p.dt, self._now - self._t))

    def _refresh(self) -> None:
        """Write the motor state into the read-only part of the table."""
        m = self.motor
        homing = self.get("homing_offset")
        frac = max(0.0, min(m.p.dt, self._now - self._t))  # see shaft_angle_now
        pos_ticks = (
            int(math.floor(self.shaft_angle_now() / T.RAD_PER_TICK + 0.5)) - self.pos_offset_ticks
        )
        traj_ticks = (
            int(math.floor((m.ref_theta + m.ref_omega * frac) / T.RAD_PER_TICK + 0.5))
            - self.pos_offset_ticks
        )
        self._setn("present_position", pos_ticks + homing)
        self._setn("position_trajectory", traj_ticks + homing)
        self._setn("present_velocity", int(round(m.omega / T.RAD_S_PER_VELOCITY_UNIT)))
        self._setn("velocity_trajectory", int(round(m.ref_omega / T.RAD_S_PER_VELOCITY_UNIT)))
        if self.model.has_current_sensing:
            self._setn("present_current", int(round(m.current_a / T.A_PER_CURRENT_UNIT)))
        else:
            self._setn("present_load", int(round(m.load_fraction / T.LOAD_FRACTION_PER_UNIT)))
        pwm = 885.0 * m.torque / max(1e-9, m.p.stall_torque_nm)
        self._setn("present_pwm", int(round(max(-885.0, min(885.0, pwm)))))
        self._setn("present_input_voltage", int(round(self.supply_v / T.V_PER_VOLTAGE_UNIT)))
        self.table[T.ADDR_PRESENT_TEMPERATURE] = max(0, min(255, int(round(self.temperature))))
        self.table[T.ADDR_HARDWARE_ERROR_STATUS] = self.hardware_error
        threshold = self.get("moving_threshold") * T.RAD_S_PER_VELOCITY_UNIT
        moving = abs(m.omega) > threshold or (m.torque_on and not m.profile_done)
        self.table[T.ADDR_MOVING] = int(moving)
        in_position = (
            not m.mode_velocity
            and m.profile_done
            and abs(m.theta - m.goal_theta) < 4 * T.RAD_PER_TICK
        )
        profiling = m.torque_on and not m.profile_done
        self.table[T.ADDR_MOVING_STATUS] = int(in_position) | (int(profiling) << 1)
        self._setn("realtime_tick", int((self._t - self.born) * 1000.0) % 32768)
        self.table[T.ADDR_REGISTERED_INSTRUCTION] = int(self.registered is not None)

    def _apply_limits(self) -> None:
        m = self.motor
        vlim = self.get("velocity_limit") * T.RAD_S_PER_VELOCITY_UNIT
        pv = self.get("profile_velocity")
        pa = self.get("profile_acceleration")
        # Velocity mode ignores Profile Velocity (Goal Velocity is the speed asked for).
        m.v_max = min(vlim, pv * T.RAD_S_PER_VELOCITY_UNIT) if pv and not m.mode_velocity else vlim
        if m.v_max <= 0:
            m.v_max = 1e-9
        m.a_max = pa * T.RAD_S2_PER_ACCEL_UNIT if pa else math.inf
        if self.model.has_current_sensing:
            m.torque_limit = self.get("current_limit") * T.A_PER_CURRENT_UNIT * m.p.kt
        else:
            m.torque_limit = m.p.stall_torque_nm

    # --- access -----------------------------------------------------------------------

    def read(self, address: int, length: int) -> tuple[int, bytes]:
        if length < 0 or address < 0 or address + length > T.TABLE_SIZE:
            return T.ERR_ACCESS, bytes(max(0, length))
        data = bytes(self.table[self._resolve(a)] for a in range(address, address + length))
        return 0, data

    def write(self, address: int, data: bytes, *, apply: bool = True) -> int:
        """Validate (and apply) a write; returns the status error number (0 = ok)."""
        try:
            updates = self._validate_write(address, data)
        except _WriteError as exc:
            return exc.code
        if apply:
            self._apply_updates(updates)
        return 0

    def _validate_write(self, address: int, data: bytes) -> list[tuple[T.Field | int, int]]:
        if not data or address < 0 or address + len(data) > T.TABLE_SIZE:
            raise _WriteError(T.ERR_ACCESS)
        # Map each byte to its real address, then group bytes into fields.
        targets: dict[int, int] = {}
        for i, b in enumerate(data):
            targets[self._resolve(address + i)] = b
        updates: list[tuple[T.Field | int, int]] = []
        done: set[int] = set()
        for a in sorted(targets):
            if a in done:
                continue
            if _is_indirect_data(a):
                updates.append((a, targets[a]))
                done.add(a)
                continue
            f = self._field_containing(a)
            if f is None:
                raise _WriteError(T.ERR_ACCESS)
            span = range(f.address, f.address + f.size)
            if any(x not in targets for x in span):
                raise _WriteError(T.ERR_DATA_LENGTH)
            done.update(span)
            if not f.writable:
                raise _WriteError(T.ERR_ACCESS)
            if f.eeprom and self.torque_on:
                raise _WriteError(T.ERR_ACCESS)
            value = T.unpack(bytes(targets[x] for x in span), f.signed)
            self._check_value(f, value)
            updates.append((f, value))
        return updates

    def _field_containing(self, a: int) -> T.Field | None:
        for start in range(a, max(-1, a - 4), -1):
            f = self.model.field_at(start)
            if f is not None and f.address <= a < f.address + f.size:
                return f
        return None

    def _check_value(self, f: T.Field, value: int) -> None:
        if f.lo is not None and not f.lo <= value <= (f.hi if f.hi is not None else value):
            raise _WriteError(T.ERR_DATA_RANGE)
        name = f.name
        if name == "operating_mode" and value not in self.model.operating_modes:
            raise _WriteError(T.ERR_DATA_RANGE)
        if name == "bus_watchdog" and value < 0:
            raise _WriteError(T.ERR_DATA_RANGE)
        if name in ("goal_position", "goal_velocity", "goal_current", "goal_pwm"):
            if self.watchdog_tripped:
                raise _WriteError(T.ERR_DATA_RANGE)  # read-only after a watchdog error
        mode = self.table[T.ADDR_OPERATING_MODE]
        if name == "goal_position" and mode == T.MODE_POSITION:
            if not self.get("min_position_limit") <= value <= self.get("max_position_limit"):
                raise _WriteError(T.ERR_DATA_LIMIT)
        if name == "goal_velocity" and abs(value) > self.get("velocity_limit"):
            raise _WriteError(T.ERR_DATA_LIMIT)
        if name == "goal_current" and abs(value) > self.get("current_limit"):
            raise _WriteError(T.ERR_DATA_LIMIT)
        if name == "goal_pwm" and abs(value) > self.get("pwm_limit"):
            raise _WriteError(T.ERR_DATA_LIMIT)
        if (
            name == "torque_enable"
            and value == 1
            and self.hardware_error & self.table[T.ADDR_SHUTDOWN]
        ):
            # After a shutdown only a REBOOT gives the torque back.
            raise _WriteError(T.ERR_RESULT_FAIL)

    def _apply_updates(self, updates: list[tuple[T.Field | int, int]]) -> None:
        m = self.motor
        for f, value in updates:
            if isinstance(f, int):
                self.table[f] = value
                continue
            self._set(f, value)
            name = f.name
            if name == "torque_enable":
                if value and not m.torque_on:
                    if self.first_torque_on is None:
                        self.first_torque_on = time.monotonic()
                    m.set_torque(True)
                    self._setn("goal_position", self._ticks_of(m.theta))
                elif not value:
                    m.set_torque(False)
            elif name == "operating_mode":
                m.set_velocity_mode(value == T.MODE_VELOCITY)
                self._setn("goal_velocity", 0)
                if value == T.MODE_POSITION:
                    self._drop_turns()
            elif name == "goal_position":
                m.set_goal_position(self._rad_of(value))
            elif name == "goal_velocity":
                m.set_goal_velocity(value * T.RAD_S_PER_VELOCITY_UNIT)
            elif name == "bus_watchdog" and value == 0:
                self.watchdog_tripped = False
        self._apply_limits()
        self._refresh()

    def _ticks_of(self, theta: float) -> int:
        ticks = int(math.floor(theta / T.RAD_PER_TICK + 0.5)) - self.pos_offset_ticks
        return ticks + self.get("homing_offset")

    def _rad_of(self, ticks: int) -> float:
        return (ticks - self.get("homing_offset") + self.pos_offset_ticks) * T.RAD_PER_TICK

    def _drop_turns(self) -> None:
        """Position mode and reboot report a single turn: forget the multi-turn count."""
        ticks = int(math.floor(self.motor.theta / T.RAD_PER_TICK + 0.5))
        self.pos_offset_ticks = (ticks // T.TICKS_PER_REV) * T.TICKS_PER_REV

    # --- instructions -----------------------------------------------------------------

    def reboot(self) -> None:
        self.motor.set_torque(False)
        self._reset_table(eeprom=False)
        self.hardware_error = 0
        self.motor.overloaded = False
        self.motor.saturated_for = 0.0
        self.registered = None
        self.watchdog_tripped = False
        self._drop_turns()
        self.motor.set_velocity_mode(self.table[T.ADDR_OPERATING_MODE] == T.MODE_VELOCITY)
        self._apply_limits()
        self._refresh()

    def factory_reset(self, option: int) -> int:
        if option not in (0x01, 0x02, 0xFF):
            return T.ERR_DATA_RANGE
        if self.torque_on:
            return T.ERR_ACCESS  # like EEPROM writes: refused while torque is on
        keep_id = option in (0x01, 0x02)
        keep_baud = option == 0x02
        self._reset_table(eeprom=True, keep_id=keep_id, keep_baud=keep_baud)
        if not keep_id:
            self.table[T.ADDR_ID] = 1
        self.reboot()
        return 0

    def clear_multi_turn(self) -> int:
        if abs(self.motor.omega) > 1e-3:
            return T.ERR_RESULT_FAIL
        self._drop_turns()
        self._refresh()
        return 0


def _is_indirect_data(a: int) -> bool:
    return (
        T.ADDR_INDIRECT_DATA_1 <= a < T.ADDR_INDIRECT_DATA_1 + T.INDIRECT_COUNT
        or T.ADDR_INDIRECT_DATA_29 <= a < T.ADDR_INDIRECT_DATA_29 + T.INDIRECT_COUNT
    )


class VirtualBus:
    """Several virtual servos on one pty; serve from a thread or the foreground."""

    def __init__(
        self,
        ids: Iterable[int] = (1,),
        model: str = "XM430-W350",
        *,
        link: str | os.PathLike[str] | None = None,
        faults: FaultConfig | None = None,
        servos: Iterable[VirtualServo] | None = None,
    ) -> None:
        self._servos: list[VirtualServo] = (
            list(servos) if servos is not None else [VirtualServo(i, model) for i in ids]
        )
        if len({s.id for s in self._servos}) != len(self._servos):
            raise ValueError("duplicate servo IDs on one bus")
        self.link = os.fspath(link) if link is not None else None
        self.faults = faults or FaultConfig()
        self._rng = random.Random(self.faults.seed)
        self._lock = threading.RLock()
        self._parser = PacketParser()
        self._master: int | None = None
        self._slave: int | None = None
        self._slave_name: str | None = None
        self._wake_r, self._wake_w = -1, -1
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._first_packet: float | None = None
        self.disconnected = False
        self.packets_received = 0
        self.replies_sent = 0
        self.replies_dropped = 0
        self.replies_corrupted = 0
        self.replies_late = 0
        self._write_lock = threading.Lock()
        self.last_raw = b""  # the last instruction packet as it came off the wire
        now = time.monotonic()
        for s in self._servos:
            s._t = now

    # --- lifecycle --------------------------------------------------------------------

    @property
    def port(self) -> str:
        """What to give `PortHandler`: the symlink if there is one, else the pty slave."""
        if self._slave_name is None:
            raise RuntimeError("bus not open")
        return self.link or self._slave_name

    def open(self) -> VirtualBus:
        if self._master is not None:
            return self
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no line discipline: the bytes go through as they are
        tty.setraw(master)
        self._master, self._slave = master, slave
        self._slave_name = os.ttyname(slave)
        os.set_blocking(master, False)
        self._wake_r, self._wake_w = os.pipe()
        if self.link:
            if os.path.islink(self.link):
                os.unlink(self.link)  # a stale link from an earlier run
            elif os.path.exists(self.link):
                self.close()
                raise FileExistsError(f"{self.link} exists and is not a symlink")
            os.symlink(self._slave_name, self.link)
        return self

    def start(self) -> VirtualBus:
        """Open and serve from a daemon thread of this process."""
        self.open()
        self._stop.clear()
        self._thread = threading.Thread(
            target=self.serve_forever, name="virtual-dxl-bus", daemon=True
        )
        self._thread.start()
        return self

    @property
    def slave_name(self) -> str | None:
        return self._slave_name

    def request_stop(self) -> None:
        """Ask the serving loop to return (safe from a signal handler)."""
        self._stop.set()
        if self._wake_w >= 0:
            try:
                os.write(self._wake_w, b"x")
            except OSError:
                pass

    def stop(self) -> None:
        self.request_stop()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        self._thread = None
        self.close()

    def close(self) -> None:
        for fd in (self._master, self._slave, self._wake_r, self._wake_w):
            if fd is not None and fd >= 0:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None
        self._wake_r = self._wake_w = -1
        if self.link and os.path.islink(self.link):
            try:
                if os.readlink(self.link) == self._slave_name:
                    os.unlink(self.link)
            except OSError:
                pass

    def __enter__(self) -> VirtualBus:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def serve_forever(self) -> None:
        """Answer packets until `stop()` or the bus is disconnected."""
        if self._master is None:
            self.open()
        master = self._master
        assert master is not None
        wake = self._wake_r
        while not self._stop.is_set() and not self.disconnected:
            try:
                ready, _, _ = select.select([master, wake], [], [], 0.02)
            except (OSError, ValueError):
                break  # an fd closed under us: disconnect() or stop()
            if wake in ready or self._master != master:
                break
            now = time.monotonic()
            f = self.faults
            if (
                f.disconnect_after_s is not None
                and self._first_packet is not None
                and now - self._first_packet >= f.disconnect_after_s
            ):
                self.disconnect()
                break
            if master not in ready:
                with self._lock:
                    for s in self._servos:
                        s.advance_to(now, self.faults)
                continue
            try:
                with self._lock:  # disconnect() closes the fd under this lock
                    if self._master != master:
                        break
                    data = os.read(master, 4096)
            except BlockingIOError:
                continue
            except OSError:
                # EIO: no process has the slave open right now (we keep ours, so rare).
                time.sleep(0.005)
                continue
            for packet in self._parser.feed(data):
                self._handle(packet)

    def disconnect(self) -> None:
        """The bus disappears: the pty closes (the client gets EIO) and the link goes."""
        with self._lock:
            # Close first: the client sees EIO from this instant; flags after.
            master, slave = self._master, self._slave
            self._master = self._slave = None
            link, self.link = self.link, None
            for fd in (master, slave):
                if fd is not None:
                    try:
                        os.close(fd)
                    except OSError:
                        pass
            if link and os.path.islink(link):
                try:
                    os.unlink(link)
                except OSError:
                    pass
            self.disconnected = True
            self._stop.set()

    # --- in-process API ---------------------------------------------------------------

    @property
    def ids(self) -> list[int]:
        return [s.id for s in self._servos]

    def servo(self, dxl_id: int) -> VirtualServo:
        for s in self._servos:
            if s.id == dxl_id:
                return s
        raise KeyError(f"no virtual servo with ID {dxl_id}")

    def _sync(self, dxl_id: int) -> VirtualServo:
        s = self.servo(dxl_id)
        s.advance_to(time.monotonic(), self.faults)
        return s

    def set_load_torque(self, dxl_id: int, nm: float) -> None:
        """External torque on the output shaft (Nm, signed, + in the + angle direction)."""
        with self._lock:
            self._sync(dxl_id).motor.load_torque = float(nm)

    def set_load_function(self, dxl_id: int, fn: Callable[[float, float], float] | None) -> None:
        """Load torque (Nm) as `fn(shaft_angle_rad, shaft_velocity_rad_s)`, evaluated at
        every 1 ms physics step in the bus thread (keep it quick; None removes it)."""
        with self._lock:
            self._sync(dxl_id).motor.load_fn = fn

    def set_brake_torque(self, dxl_id: int, nm: float) -> None:
        """Friction holding the shaft, up to `nm` (a jammed mechanism is a large brake)."""
        with self._lock:
            self._sync(dxl_id).motor.brake_torque = abs(float(nm))

    def shaft_angle(self, dxl_id: int) -> float:
        """Physical output-shaft angle in rad (continuous, independent of offsets)."""
        with self._lock:
            return self._sync(dxl_id).shaft_angle_now()

    def shaft_velocity(self, dxl_id: int) -> float:
        with self._lock:
            return self._sync(dxl_id).motor.omega

    def set_supply_voltage(self, dxl_id: int | None, volts: float) -> None:
        with self._lock:
            for s in self._servos if dxl_id is None else [self.servo(dxl_id)]:
                s.supply_v = float(volts)
                s.advance_to(time.monotonic(), self.faults)

    def trigger_overload(self, dxl_id: int) -> None:
        with self._lock:
            s = self._sync(dxl_id)
            s.motor.overloaded = True
            s.advance_to(time.monotonic() + 1e-9, self.faults)

    # --- packet handling --------------------------------------------------------------

    def _handle(self, packet: Packet) -> None:
        with self._lock:
            now = time.monotonic()
            self.packets_received += 1
            self.last_raw = packet.raw
            if self._first_packet is None:
                self._first_packet = now
            for s in self._servos:
                s.advance_to(now, self.faults)
                if packet.id in (s.id, T.BROADCAST_ID):
                    s.last_packet = now
            replies = self._dispatch(packet)
        for dxl_id, raw in replies:
            self._send(dxl_id, raw)

    def _dispatch(self, p: Packet) -> list[tuple[int, bytes]]:
        inst, params = p.instruction, p.params
        target = None if p.id == T.BROADCAST_ID else self._find(p.id)
        if p.id != T.BROADCAST_ID and target is None:
            return []  # nobody with that ID: silence, exactly like a real bus
        if not p.crc_ok:
            if target is not None and self._answers(target, inst):
                return [self._status(target, T.ERR_CRC)]
            return []
        if inst == T.INST_PING:
            servos = self._servos if target is None else [target]
            return [
                self._status(
                    s, 0, T.pack(s.model.number, 2) + bytes([s.table[T.ADDR_FIRMWARE_VERSION]])
                )
                for s in servos
            ]
        if inst == T.INST_SYNC_READ or inst == T.INST_FAST_SYNC_READ:
            return self._sync_read(p.id, params, fast=inst == T.INST_FAST_SYNC_READ)
        if inst == T.INST_SYNC_WRITE:
            self._sync_write(p.id, params)
            return []
        if inst == T.INST_BULK_READ:
            return self._bulk_read(p.id, params)
        if inst == T.INST_BULK_WRITE:
            self._bulk_write(p.id, params)
            return []
        servos = self._servos if target is None else [target]
        replies = []
        for s in servos:
            error, data = self._unicast(s, inst, params)
            if target is not None and self._answers(s, inst):
                replies.append(self._status(s, error, data))
        return replies

    def _find(self, dxl_id: int) -> VirtualServo | None:
        for s in self._servos:
            if s.id == dxl_id:
                return s
        return None

    @staticmethod
    def _answers(s: VirtualServo, inst: int) -> bool:
        level = s.table[T.ADDR_STATUS_RETURN_LEVEL]
        if inst == T.INST_PING:
            return True
        if inst in (T.INST_READ, T.INST_SYNC_READ, T.INST_BULK_READ, T.INST_FAST_SYNC_READ):
            return level >= 1
        return level >= 2

    def _unicast(self, s: VirtualServo, inst: int, params: bytes) -> tuple[int, bytes]:
        if inst == T.INST_READ:
            if len(params) != 4:
                return T.ERR_DATA_LENGTH, b""
            addr = params[0] | params[1] << 8
            length = params[2] | params[3] << 8
            return s.read(addr, length)
        if inst in (T.INST_WRITE, T.INST_REG_WRITE):
            if len(params) < 3:
                return T.ERR_DATA_LENGTH, b""
            addr = params[0] | params[1] << 8
            data = params[2:]
            if inst == T.INST_WRITE:
                return s.write(addr, data), b""
            error = s.write(addr, data, apply=False)
            if not error:
                s.registered = (addr, bytes(data))
                s._refresh()
            return error, b""
        if inst == T.INST_ACTION:
            if s.registered is None:
                return T.ERR_INSTRUCTION, b""  # ACTION with nothing registered
            addr, data = s.registered
            s.registered = None
            return s.write(addr, data), b""
        if inst == T.INST_REBOOT:
            s.reboot()
            return 0, b""
        if inst == T.INST_FACTORY_RESET:
            if len(params) != 1:
                return T.ERR_DATA_LENGTH, b""
            return s.factory_reset(params[0]), b""
        if inst == T.INST_CLEAR:
            if bytes(params) != bytes((0x01, 0x44, 0x58, 0x4C, 0x22)):
                return T.ERR_DATA_RANGE, b""
            return s.clear_multi_turn(), b""
        return T.ERR_INSTRUCTION, b""

    def _sync_read(self, pid: int, params: bytes, *, fast: bool) -> list[tuple[int, bytes]]:
        if pid != T.BROADCAST_ID or len(params) < 5:
            return []
        addr = params[0] | params[1] << 8
        length = params[2] | params[3] << 8
        listed = [self._find(i) for i in params[4:]]
        servos = [s for s in listed if s is not None and self._answers(s, T.INST_SYNC_READ)]
        if not fast:
            out = []
            for s in servos:
                error, data = s.read(addr, length)
                out.append(self._status(s, error, data))
            return out
        if not servos:
            return []
        # FAST_SYNC_READ: one status packet from the broadcast ID carrying, per servo,
        # ERR ID DATA CRC (each CRC over the packet so far, as the servos chain it).
        head = bytearray(T.HEADER + bytes([T.BROADCAST_ID, 0, 0, T.INST_STATUS]))
        body = bytearray()
        for s in servos:
            error, data = s.read(addr, length)
            seg = bytes([error | self._alert(s), s.id]) + data
            body += seg
            crc = crc16(head + body)
            body += bytes([crc & 0xFF, crc >> 8])
        raw = build_packet(T.BROADCAST_ID, T.INST_STATUS, bytes(body))
        return [(servos[-1].id, raw)]

    def _sync_write(self, pid: int, params: bytes) -> None:
        if pid != T.BROADCAST_ID or len(params) < 4:
            return
        addr = params[0] | params[1] << 8
        length = params[2] | params[3] << 8
        rest = params[4:]
        if length == 0 or len(rest) % (length + 1):
            return
        for i in range(0, len(rest), length + 1):
            s = self._find(rest[i])
            if s is not None:
                s.write(addr, rest[i + 1 : i + 1 + length])

    def _bulk_read(self, pid: int, params: bytes) -> list[tuple[int, bytes]]:
        if pid != T.BROADCAST_ID or len(params) % 5 or not params:
            return []
        out = []
        for i in range(0, len(params), 5):
            s = self._find(params[i])
            if s is None or not self._answers(s, T.INST_BULK_READ):
                continue
            addr = params[i + 1] | params[i + 2] << 8
            length = params[i + 3] | params[i + 4] << 8
            error, data = s.read(addr, length)
            out.append(self._status(s, error, data))
        return out

    def _bulk_write(self, pid: int, params: bytes) -> None:
        if pid != T.BROADCAST_ID:
            return
        i = 0
        while i + 5 <= len(params):
            s = self._find(params[i])
            addr = params[i + 1] | params[i + 2] << 8
            length = params[i + 3] | params[i + 4] << 8
            data = params[i + 5 : i + 5 + length]
            if len(data) != length:
                return
            if s is not None:
                s.write(addr, data)
            i += 5 + length

    @staticmethod
    def _alert(s: VirtualServo) -> int:
        return T.ERRBIT_ALERT if s.hardware_error else 0

    def _status(self, s: VirtualServo, error: int, data: bytes = b"") -> tuple[int, bytes]:
        return s.id, build_status(s.id, error | self._alert(s), data)

    def _send(self, dxl_id: int, raw: bytes) -> None:
        f = self.faults
        s = self._find(dxl_id)
        delay = f.latency_s
        if s is not None:
            delay += s.table[T.ADDR_RETURN_DELAY_TIME] * T.RETURN_DELAY_UNIT_S
        if delay > 0:
            time.sleep(delay)
        if f.drop_next > 0 or (f.drop_rate and self._rng.random() < f.drop_rate):
            f.drop_next = max(0, f.drop_next - 1)
            self.replies_dropped += 1
            return
        if f.corrupt_next > 0 or (f.corrupt_rate and self._rng.random() < f.corrupt_rate):
            f.corrupt_next = max(0, f.corrupt_next - 1)
            buf = bytearray(raw)
            i = self._rng.randrange(7, len(buf))  # past the header: the CRC must catch it
            buf[i] ^= 1 << self._rng.randrange(8)
            raw = bytes(buf)
            self.replies_corrupted += 1
        if f.late_next_s > 0:
            late, f.late_next_s = f.late_next_s, 0.0
            self.replies_late += 1
            timer = threading.Timer(late, self._write_master, (raw,))
            timer.daemon = True
            timer.start()
            return
        self._write_master(raw)

    def _write_master(self, raw: bytes) -> None:
        with self._write_lock:  # a late reply is written from a timer thread
            master = self._master
            if master is None:
                return
            view = memoryview(raw)
            while view:
                try:
                    n = os.write(master, view)
                    view = view[n:]
                except BlockingIOError:
                    select.select([], [master], [], 0.01)
                except OSError:
                    return
            self.replies_sent += 1
