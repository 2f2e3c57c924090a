"""Dynamixel X-series driver and the safety layer around it, on `dynamixel_sdk`.

`ServoBus` owns one serial port (PortHandler + Protocol 2.0 PacketHandler) and does
every transaction through the SDK, with retries on RX timeouts and corrupt packets and
counters of both (`ServoBus.stats`). `XSeriesServo` is one servo on it: model check,
operating mode, profile, current limit, torque, goals, and `read_state()`, which is one
sync read of position, velocity, current (or load), voltage, temperature, hardware
error and the profile trajectory, mapped next to each other with the indirect address
feature so one short packet carries all of it.

Safety, because a jammed printed mechanism breaks under a servo's torque:

- the current limit (38) is set in the servo (`configure(current_limit_a=...)`);
- `JamDetector` stops the motion and turns torque off when the current, or the
  following error, stays above its bound for longer than a short window;
- `ServoBus.guard()` turns torque off on every way out (exception, Ctrl-C, SIGTERM, lost
  bus), arms the servo's own Bus Watchdog (98) so a dead host or cable stops it too, runs
  a host-side watchdog over the control loop, and turns what happened into one
  `AbortedSafely` line that names the driver angle.

Angles are radians and speeds rad/s everywhere here; degrees only in messages.
"""

from __future__ import annotations

import contextlib
import math
import os
import signal
import termios
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field

import serial
from dynamixel_sdk import (
    COMM_RX_CORRUPT,
    COMM_RX_TIMEOUT,
    COMM_SUCCESS,
    GroupBulkRead,
    GroupBulkWrite,
    GroupSyncRead,
    GroupSyncWrite,
    PortHandler,
    Protocol2PacketHandler,
)

from mpcmech.errors import AbortedSafely, InputError, MpcmechError
from rig import dxl_table as T

SUPPORTED_MODELS = ("XM430-W350", "XL430-W250", "XM430-W210")
DEFAULT_BAUD = 57600

# --- errors -------------------------------------------------------------------------------


class ServoError(MpcmechError):
    """A servo or bus problem; the CLI prints one line and exits 4."""

    exit_code = 4


class BusError(ServoError):
    """No valid answer after all retries."""


class BusLost(BusError):
    """The port itself went away (unplugged adapter, closed pty)."""


class ServoStatusError(ServoError):
    """The servo answered with an error in its status packet (range, access, ...)."""

    def __init__(self, dxl_id: int, what: str, error: int) -> None:
        self.dxl_id = dxl_id
        self.error = error
        self.code = error & ~T.ERRBIT_ALERT
        hint = ""
        if self.code == T.ERR_ACCESS:
            hint = " (read-only, undefined, or EEPROM while torque is on)"
        super().__init__(f"servo {dxl_id}: {what}: {T.describe_status_error(error)}{hint}")


class HardwareFault(ServoError):
    """The servo reports a hardware error (overload, voltage, overheating, ...)."""

    def __init__(self, dxl_id: int, bits: int, position_rad: float | None, note: str = "") -> None:
        self.dxl_id = dxl_id
        self.bits = bits
        self.position_rad = position_rad
        where = f" at driver angle {_deg(position_rad)}" if position_rad is not None else ""
        super().__init__(
            f"servo {dxl_id} hardware error: {T.describe_hardware_error(bits)}{where}{note}"
        )


class JamDetected(ServoError):
    def __init__(self, event: JamEvent) -> None:
        self.event = event
        super().__init__(
            f"jam on servo {event.servo_id} at driver angle "
            f"{_deg(event.position_rad)}: {event.reason}"
        )


class WatchdogExpired(ServoError):
    pass


class BusWatchdogTripped(ServoError):
    """The servo's own Bus Watchdog fired: it stopped the motion by itself because no
    packet came for longer than the armed time (a stalled host loop), and it ignores
    goal writes until the watchdog is cleared. A motion recorded after this is not the
    commanded one, so the run stops here instead of carrying on with a still shaft."""

    def __init__(self, dxl_id: int, position_rad: float) -> None:
        self.dxl_id = dxl_id
        self.position_rad = position_rad
        super().__init__(
            f"servo {dxl_id} stopped by its bus watchdog at driver angle "
            f"{_deg(position_rad)}: the host did not talk to it within the armed time "
            "(a stalled control loop)"
        )


class _Terminated(BaseException):
    """SIGTERM, raised in the main thread so the guard's cleanup runs."""


def _deg(rad: float | None) -> str:
    return "unknown" if rad is None else f"{math.degrees(rad):.1f}°"


# --- data ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class ServoState:
    """One sync-read sample of one servo. SI units; `time` is time.monotonic()."""

    id: int
    time: float
    position_rad: float
    velocity_rad_s: float
    current_a: float | None  # None on models without current sensing (XL430)
    load_fraction: float | None  # -1..1 of maximum torque, XL430 only
    voltage_v: float
    temperature_c: float
    hardware_error: int
    moving: bool
    position_trajectory_rad: float  # the servo's own profile reference
    velocity_trajectory_rad_s: float
    # Bus Watchdog (98) reads -1 once it fired: the servo stopped itself because the
    # host went quiet for longer than the armed time, and ignores goal writes since.
    bus_watchdog_tripped: bool = False

    @property
    def position_deg(self) -> float:
        return math.degrees(self.position_rad)


@dataclass
class CommStats:
    transactions: int = 0
    retries: int = 0
    rx_timeouts: int = 0
    rx_corrupt: int = 0
    other_failures: int = 0
    failures: int = 0  # transactions that failed after all retries
    late_bytes_dropped: int = 0  # late answers to timed-out requests, discarded before a retry


# The state block: (address, size) read through Indirect Data 1.. in one sync read.
STATE_BLOCK: tuple[tuple[int, int], ...] = (
    (T.ADDR_HARDWARE_ERROR_STATUS, 1),
    (T.ADDR_MOVING, 1),
    (T.ADDR_PRESENT_CURRENT, 2),
    (T.ADDR_PRESENT_VELOCITY, 4),
    (T.ADDR_PRESENT_POSITION, 4),
    (T.ADDR_VELOCITY_TRAJECTORY, 4),
    (T.ADDR_POSITION_TRAJECTORY, 4),
    (T.ADDR_PRESENT_INPUT_VOLTAGE, 2),
    (T.ADDR_PRESENT_TEMPERATURE, 1),
    (T.ADDR_BUS_WATCHDOG, 1),  # inside 70..146, so the direct fallback read has it too
)
STATE_BLOCK_LEN = sum(size for _, size in STATE_BLOCK)


def _block_offsets(direct: bool) -> dict[int, int]:
    if direct:  # fallback: one contiguous read from 70 to 146
        return {addr: addr - T.ADDR_HARDWARE_ERROR_STATUS for addr, _ in STATE_BLOCK}
    out, off = {}, 0
    for addr, size in STATE_BLOCK:
        out[addr] = off
        off += size
    return out


_DIRECT_LEN = T.ADDR_PRESENT_TEMPERATURE + 1 - T.ADDR_HARDWARE_ERROR_STATUS


def _decode_state(
    dxl_id: int, model: T.ModelSpec, data: bytes, direct: bool, stamp: float
) -> ServoState:
    off = _block_offsets(direct)

    def get(addr: int, size: int, signed: bool = False) -> int:
        i = off[addr]
        return T.unpack(data[i : i + size], signed)

    raw_effort = get(T.ADDR_PRESENT_CURRENT, 2, True)
    return ServoState(
        id=dxl_id,
        time=stamp,
        position_rad=T.ticks_to_rad(get(T.ADDR_PRESENT_POSITION, 4, True)),
        velocity_rad_s=T.velocity_units_to_rad_s(get(T.ADDR_PRESENT_VELOCITY, 4, True)),
        current_a=T.current_units_to_a(raw_effort) if model.has_current_sensing else None,
        load_fraction=None if model.has_current_sensing else raw_effort * T.LOAD_FRACTION_PER_UNIT,
        voltage_v=get(T.ADDR_PRESENT_INPUT_VOLTAGE, 2) * T.V_PER_VOLTAGE_UNIT,
        temperature_c=float(get(T.ADDR_PRESENT_TEMPERATURE, 1)),
        hardware_error=get(T.ADDR_HARDWARE_ERROR_STATUS, 1),
        moving=bool(get(T.ADDR_MOVING, 1)),
        position_trajectory_rad=T.ticks_to_rad(get(T.ADDR_POSITION_TRAJECTORY, 4, True)),
        velocity_trajectory_rad_s=T.velocity_units_to_rad_s(
            get(T.ADDR_VELOCITY_TRAJECTORY, 4, True)
        ),
        bus_watchdog_tripped=get(T.ADDR_BUS_WATCHDOG, 1, True) == -1,
    )


# --- port ---------------------------------------------------------------------------------


class _Port(PortHandler):
    """The SDK's PortHandler with two settings it hard-codes made adjustable.

    - Reads block for up to 2 ms instead of polling with timeout 0: the SDK's receive
      loop then sleeps in select() rather than spinning a core (and holding the GIL,
      which would starve a virtual bus served from a thread of the same process).
    - The receive timeout is the SDK's formula with the USB latency timer as a value:
      read from sysfs for FTDI adapters, 32 ms for a pty, else the SDK's 16 ms.
    """

    READ_BLOCK_S = 0.002

    def __init__(self, port_name: str, latency_timer_ms: float | None = None) -> None:
        super().__init__(port_name)
        self.latency_timer_ms = (
            latency_timer_ms if latency_timer_ms is not None else _sysfs_latency_timer(port_name)
        )

    def setupPort(self, cflag_baud: int) -> bool:  # noqa: N802 (SDK name)
        ok = super().setupPort(cflag_baud)
        self.ser.timeout = self.READ_BLOCK_S
        return ok

    def discard_late_answers(self) -> int:
        """Read and drop bytes until the line has been quiet for one latency window.

        After a timed-out request its status packet may still arrive. The SDK flushes the
        input before each transmit, but a status that lands after that flush is read as
        the answer to the next request; a write's status carries no data, so nothing in it
        tells the two apart. Waiting for silence first makes the retry's answer its own.
        Returns the number of bytes dropped."""
        quiet_s = (self.latency_timer_ms * 2.0 + 2.0) * 1e-3  # the SDK's receive timeout
        dropped = 0
        last = time.monotonic()
        while time.monotonic() - last < quiet_s:
            got = self.ser.read(self.ser.in_waiting or 1)
            if got:
                dropped += len(got)
                last = time.monotonic()
        return dropped

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = (
            self.tx_time_per_byte * packet_length + self.latency_timer_ms * 2.0 + 2.0
        )


PTY_LATENCY_MS = 32.0


def _sysfs_latency_timer(port_name: str) -> float:
    real = os.path.realpath(port_name)
    if real.startswith("/dev/pts/"):
        # A pty has no USB latency; what delays the answer is the scheduling of the
        # process behind it (a virtual bus on a loaded CI machine). Give it more room.
        return PTY_LATENCY_MS
    try:
        dev = os.path.basename(real)
        with open(f"/sys/bus/usb-serial/devices/{dev}/latency_timer") as fh:
            return float(fh.read().strip())
    except (OSError, ValueError):
        return 16.0


def _check_length(comm: int, datas: Iterable[Sequence[int]], length: int) -> int:
    """A "successful" reply with the wrong amount of data is a stale status packet (a
    late answer to an earlier, timed-out request): count it as corrupt and retry."""
    if comm == COMM_SUCCESS and any(len(d) != length for d in datas):
        return COMM_RX_CORRUPT
    return comm


class _PacketHandler(Protocol2PacketHandler):
    """Protocol 2.0 handler with the byte-stuffing fix.

    In dynamixel_sdk 4.1.0 `addStuffing` builds the stuffed packet in a new list when
    stuffing is needed, and `txPacket` ignores the return value, so a payload holding
    FF FF FD goes out unstuffed (the servo would take the rest as a new header). Copy the
    stuffed packet back into the caller's list, as the C++ SDK does in place.
    """

    def addStuffing(self, packet: list[int]) -> list[int]:  # noqa: N802 (SDK name)
        stuffed = super().addStuffing(packet)
        if stuffed is not packet:
            packet[:] = stuffed
        return packet


# --- bus ----------------------------------------------------------------------------------


class ServoBus:
    """One Dynamixel bus (serial port), Protocol 2.0, through dynamixel_sdk.

    Thread-safe: every transaction holds `lock`, so a watchdog thread can turn torque
    off between two cycles of the control loop.
    """

    def __init__(
        self,
        port: str,
        baudrate: int = DEFAULT_BAUD,
        *,
        retries: int = 3,
        latency_timer_ms: float | None = None,
    ) -> None:
        self.port_name = str(port)
        self.baudrate = int(baudrate)
        self.retries = int(retries)
        self.stats = CommStats()
        self.lock = threading.RLock()
        self.last_states: dict[int, ServoState] = {}
        self.servos: dict[int, XSeriesServo] = {}
        self._latency = latency_timer_ms
        self._port: _Port | None = None
        self._ph = _PacketHandler()
        self._watchdog: Watchdog | None = None
        self._sync_readers: dict[tuple[int, ...], tuple[GroupSyncRead, bool]] = {}

    # lifecycle

    def open(self) -> ServoBus:
        if self._port is not None:
            return self
        port = _Port(self.port_name, self._latency)
        try:
            ok = port.openPort() and port.setBaudRate(self.baudrate)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise InputError(self.port_name, None, f"cannot open serial port: {exc}") from None
        if not ok:
            raise InputError(self.port_name, "baud", f"unsupported baud rate {self.baudrate}")
        self._port = port
        return self

    def close(self) -> None:
        if self._watchdog is not None:
            self._watchdog.stop()
            self._watchdog = None
        if self._port is not None:
            with contextlib.suppress(Exception):
                self._port.closePort()
            self._port = None

    def __enter__(self) -> ServoBus:
        return self.open()

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        # Torque off on the way out whatever happened; then let the exception go on.
        if self._port is not None and self.servos:
            self.torque_off_all()
        self.close()

    @property
    def is_open(self) -> bool:
        return self._port is not None

    # transactions

    def _call(
        self, what: str, fn: Callable[[], tuple[int, int]], *, dxl_id: int | None = None
    ) -> int:
        """Run one SDK transaction with retries. `fn` returns (comm_result, error)."""
        if self._port is None:
            raise BusError(f"{self.port_name}: bus is not open")
        if self._watchdog is not None and self._watchdog.expired:
            raise WatchdogExpired(
                f"control loop stalled for more than {self._watchdog.timeout_s:.2f} s; "
                "watchdog turned torque off"
            )
        comm = COMM_SUCCESS
        with self.lock:
            for attempt in range(self.retries + 1):
                self.stats.transactions += 1
                try:
                    if attempt > 0:
                        self.stats.retries += 1
                        self.stats.late_bytes_dropped += self._port.discard_late_answers()
                    comm, error = fn()
                except (serial.SerialException, OSError, termios.error) as exc:
                    # termios.error: tcflush on a port whose other side has gone.
                    self.stats.failures += 1
                    why = "device disconnected" if "readiness to read" in str(exc) else str(exc)
                    raise BusLost(f"{self.port_name}: bus lost during {what}: {why}") from None
                if comm == COMM_SUCCESS:
                    if attempt > 0:
                        # The timed-out attempt's answer may still be on its way; if this
                        # answer was that one, this attempt's own follows. Drop either here
                        # rather than let the next request read it.
                        self.stats.late_bytes_dropped += self._port.discard_late_answers()
                    if error & ~T.ERRBIT_ALERT:
                        raise ServoStatusError(dxl_id if dxl_id is not None else -1, what, error)
                    return error
                if comm == COMM_RX_TIMEOUT:
                    self.stats.rx_timeouts += 1
                elif comm == COMM_RX_CORRUPT:
                    self.stats.rx_corrupt += 1
                else:
                    self.stats.other_failures += 1
        self.stats.failures += 1
        raise BusError(
            f"{self.port_name}: {what}: {self._ph.getTxRxResult(comm).strip()} "
            f"after {self.retries + 1} attempts"
        )

    @property
    def port(self) -> PortHandler:
        if self._port is None:
            raise BusError(f"{self.port_name}: bus is not open")
        return self._port

    @property
    def packet_handler(self) -> Protocol2PacketHandler:
        return self._ph

    def ping(self, dxl_id: int) -> int | None:
        """Model number of `dxl_id`, or None if nothing answers (after retries)."""
        out: list[int] = []

        def fn() -> tuple[int, int]:
            model, comm, error = self._ph.ping(self.port, dxl_id)
            out.append(model)
            return comm, error

        try:
            self._call(f"ping ID {dxl_id}", fn, dxl_id=dxl_id)
        except BusError as exc:
            if isinstance(exc, BusLost):
                raise
            return None
        return out[-1]

    def scan(self, ids: Iterable[int] | None = None) -> dict[int, int]:
        """{id: model number} of the servos present: broadcast ping, or ping each ID."""
        if ids is not None:
            found = {}
            for i in ids:
                model = self.ping(i)
                if model is not None:
                    found[i] = model
            return found
        with self.lock:
            try:
                data, comm = self._ph.broadcastPing(self.port)
            except (serial.SerialException, OSError) as exc:
                raise BusLost(f"{self.port_name}: bus lost during scan: {exc}") from None
        if comm not in (COMM_SUCCESS, COMM_RX_TIMEOUT, COMM_RX_CORRUPT):
            raise BusError(f"{self.port_name}: scan: {self._ph.getTxRxResult(comm)}")
        return {i: v[0] for i, v in sorted(data.items())}

    def read(self, dxl_id: int, address: int, length: int) -> bytes:
        out: list[list[int]] = []

        def fn() -> tuple[int, int]:
            data, comm, error = self._ph.readTxRx(self.port, dxl_id, address, length)
            out.append(data)
            return _check_length(comm, [data], length), error

        self._call(f"read {length} bytes at {address}", fn, dxl_id=dxl_id)
        return bytes(out[-1])

    def read_int(self, dxl_id: int, address: int, size: int, signed: bool = False) -> int:
        return T.unpack(self.read(dxl_id, address, size), signed)

    def write(
        self, dxl_id: int, address: int, data: bytes | Sequence[int], what: str | None = None
    ) -> None:
        payload = list(bytes(data))

        def fn() -> tuple[int, int]:
            return self._ph.writeTxRx(self.port, dxl_id, address, len(payload), payload)

        self._call(what or f"write {len(payload)} bytes at {address}", fn, dxl_id=dxl_id)

    def write_int(
        self, dxl_id: int, address: int, size: int, value: int, what: str | None = None
    ) -> None:
        self.write(dxl_id, address, T.pack(value, size), what)

    def reboot(self, dxl_id: int) -> None:
        self._call("reboot", lambda: self._ph.reboot(self.port, dxl_id), dxl_id=dxl_id)
        # A real servo is deaf while it restarts: wait until it answers again.
        deadline = time.monotonic() + 2.0
        time.sleep(0.05)
        while self.ping(dxl_id) is None:
            if time.monotonic() > deadline:
                raise BusError(f"servo {dxl_id} did not come back after reboot")

    def sync_read(self, ids: Sequence[int], address: int, length: int) -> dict[int, bytes]:
        group = GroupSyncRead(self.port, self._ph, address, length)
        for i in ids:
            group.addParam(i)
        self._call(
            f"sync read {length} bytes at {address}",
            lambda: (
                _check_length(group.txRxPacket(), [group.data_dict[i] for i in ids], length),
                0,
            ),
        )
        return {i: bytes(group.data_dict[i]) for i in ids}

    def sync_write(self, address: int, size: int, values: dict[int, int]) -> None:
        group = GroupSyncWrite(self.port, self._ph, address, size)
        for i, v in values.items():
            group.addParam(i, list(T.pack(v, size)))
        # Broadcast: no status comes back, so "retry" only covers a failed transmit.
        self._call(f"sync write at {address}", lambda: (group.txPacket(), 0))

    def bulk_read(self, requests: Sequence[tuple[int, int, int]]) -> dict[int, bytes]:
        """[(id, address, length)] -> {id: data}: one BULK_READ instruction."""
        group = GroupBulkRead(self.port, self._ph)
        for i, addr, length in requests:
            group.addParam(i, addr, length)

        def fn() -> tuple[int, int]:
            comm = group.txRxPacket()
            if comm == COMM_SUCCESS and any(
                len(group.data_dict[i][0]) != n for i, _, n in requests
            ):
                comm = COMM_RX_CORRUPT
            return comm, 0

        self._call("bulk read", fn)
        return {i: bytes(group.data_dict[i][0]) for i, _, _ in requests}

    def bulk_write(self, writes: Sequence[tuple[int, int, int, int]]) -> None:
        """[(id, address, size, value)]: one BULK_WRITE instruction."""
        group = GroupBulkWrite(self.port, self._ph)
        for i, addr, size, value in writes:
            group.addParam(i, addr, size, list(T.pack(value, size)))
        self._call("bulk write", lambda: (group.txPacket(), 0))

    # servos

    def servo(self, dxl_id: int, *, models: Sequence[str] = SUPPORTED_MODELS) -> XSeriesServo:
        """Ping `dxl_id`, check its model, map its state block; the servo is remembered so
        that torque goes off on exit."""
        if dxl_id in self.servos:
            return self.servos[dxl_id]
        number = self.ping(dxl_id)
        if number is None:
            raise BusError(f"{self.port_name}: no servo answers at ID {dxl_id}")
        spec = T.model_by_number(number)
        if spec is None or spec.name not in models:
            name = spec.name if spec else f"model number {number}"
            raise ServoError(f"servo {dxl_id} is a {name}; supported: {', '.join(models)}")
        s = XSeriesServo(self, dxl_id, spec)
        self.servos[dxl_id] = s
        s.map_state_block()
        return s

    def read_states(self, servos: Sequence[XSeriesServo] | None = None) -> dict[int, ServoState]:
        """One sync read of every servo's state block."""
        servos = list(servos if servos is not None else self.servos.values())
        ids = tuple(s.id for s in servos)
        direct = any(s.direct_block for s in servos)
        key = ids + ((-1,) if direct else ())
        if key not in self._sync_readers:
            addr = T.ADDR_HARDWARE_ERROR_STATUS if direct else T.ADDR_INDIRECT_DATA_1
            length = _DIRECT_LEN if direct else STATE_BLOCK_LEN
            group = GroupSyncRead(self.port, self._ph, addr, length)
            for i in ids:
                group.addParam(i)
            self._sync_readers[key] = (group, direct)
        group, direct = self._sync_readers[key]
        t0 = time.monotonic()
        length = group.data_length
        self._call(
            "sync read of state",
            lambda: (
                _check_length(group.txRxPacket(), [group.data_dict[i] for i in ids], length),
                0,
            ),
        )
        stamp = 0.5 * (t0 + time.monotonic())  # the reply was made about half-way
        states = {}
        for s in servos:
            st = _decode_state(s.id, s.model, bytes(group.data_dict[s.id]), direct, stamp)
            states[s.id] = st
            self.last_states[s.id] = st
        if self._watchdog is not None:
            self._watchdog.kick()
        return states

    def torque_off_all(self, ids: Iterable[int] | None = None) -> set[int]:
        """Best effort, never raises: torque off everywhere; returns the IDs confirmed.

        A sync write goes first because it needs no reply (works on a half-broken bus);
        then each servo is written and confirmed separately.
        """
        ids = sorted(set(ids) if ids is not None else set(self.servos))
        confirmed: set[int] = set()
        if self._port is None or not ids:
            return confirmed
        got = self.lock.acquire(timeout=1.0)
        # A signal may have interrupted the SDK mid-transaction and left its busy flag set.
        self._port.is_using = False
        try:
            with contextlib.suppress(Exception):
                self.sync_write(T.ADDR_TORQUE_ENABLE, 1, {i: 0 for i in ids})
            for i in ids:
                for _ in range(3):
                    try:
                        self.write_int(i, T.ADDR_TORQUE_ENABLE, 1, 0, "torque off")
                        confirmed.add(i)
                        break
                    except BusLost:
                        return confirmed
                    except (ServoError, WatchdogExpired):
                        continue
        finally:
            if got:
                self.lock.release()
        return confirmed

    # safety

    @contextlib.contextmanager
    def guard(
        self, *, host_watchdog_s: float | None = 1.0, servo_watchdog_s: float | None = 0.1
    ) -> Iterator[ServoBus]:
        """Torque off on every exit path; one clear `AbortedSafely` line on a fault.

        Arms the servos' Bus Watchdog (`servo_watchdog_s`, 20 ms steps) so the servo
        stops by itself if the host or the cable dies, and a host-side watchdog that turns
        torque off if the control loop does not call `read_states()` for
        `host_watchdog_s`. Catches Ctrl-C and SIGTERM (main thread only).
        """
        old_term = None
        in_main = threading.current_thread() is threading.main_thread()
        if in_main:

            def on_term(signum: int, frame: object) -> None:
                raise _Terminated()

            old_term = signal.signal(signal.SIGTERM, on_term)
        armed: list[int] = []
        try:
            if servo_watchdog_s:
                units = max(1, min(127, int(round(servo_watchdog_s / T.BUS_WATCHDOG_UNIT_S))))
                for s in self.servos.values():
                    self.write_int(s.id, T.ADDR_BUS_WATCHDOG, 1, 0, "clear bus watchdog")
                    self.write_int(s.id, T.ADDR_BUS_WATCHDOG, 1, units, "arm bus watchdog")
                    armed.append(s.id)
            if host_watchdog_s:
                self._watchdog = Watchdog(host_watchdog_s, self._watchdog_expired)
                self._watchdog.start()
            yield self
        except BaseException as exc:
            confirmed = self._stop_all()
            self._disarm(armed if confirmed else [])
            abort = self._abort(exc, confirmed, bool(armed))
            if abort is exc:
                raise
            raise abort from exc
        finally:
            if self._watchdog is not None:
                self._watchdog.stop()
                self._watchdog = None
            if in_main:
                signal.signal(signal.SIGTERM, old_term)
        # Normal exit: stop and disarm (a tripped watchdog makes goals read-only).
        self._stop_all()
        self._disarm(armed)

    def _disarm(self, ids: Iterable[int]) -> None:
        for i in ids:
            with contextlib.suppress(ServoError):
                self.write_int(i, T.ADDR_BUS_WATCHDOG, 1, 0, "disarm bus watchdog")

    def _watchdog_expired(self) -> None:
        self.torque_off_all()

    def _stop_all(self) -> set[int]:
        if self._watchdog is not None:
            self._watchdog.stop()
            self._watchdog = None
        return self.torque_off_all()

    def _abort(self, exc: BaseException, confirmed: set[int], armed: bool) -> BaseException:
        ids = sorted(self.servos)
        if ids and set(ids) <= confirmed:
            safe = "torque off"
        elif armed:
            safe = (
                "torque off not confirmed; the servo's bus watchdog stops it" if ids else "no servo"
            )
        else:
            safe = "torque off NOT confirmed: switch the servo power off"
        angle = ""
        if self.last_states:
            last = self.last_states[min(self.last_states)]
            angle = f" at driver angle {_deg(last.position_rad)}"
        if isinstance(exc, JamDetected | HardwareFault | BusWatchdogTripped):
            return AbortedSafely(f"{exc}; {safe}")
        if isinstance(exc, KeyboardInterrupt):
            return AbortedSafely(f"interrupted (Ctrl-C){angle}; {safe}")
        if isinstance(exc, _Terminated):
            return AbortedSafely(f"terminated (SIGTERM){angle}; {safe}")
        if isinstance(exc, ServoError):
            return AbortedSafely(f"{exc}{angle}; {safe}")
        return exc  # a bug: torque is off, now let it show as it is


class Watchdog:
    """Calls `on_expire` once if `kick()` is not called for `timeout_s`."""

    def __init__(self, timeout_s: float, on_expire: Callable[[], None]) -> None:
        self.timeout_s = float(timeout_s)
        self._on_expire = on_expire
        self._last = time.monotonic()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.expired = False

    def start(self) -> None:
        self._last = time.monotonic()
        self._thread = threading.Thread(target=self._run, name="servo-watchdog", daemon=True)
        self._thread.start()

    def kick(self) -> None:
        self._last = time.monotonic()

    def stop(self) -> None:
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout=2.0)
        self._thread = None

    def _run(self) -> None:
        step = min(0.02, self.timeout_s / 4)
        while not self._stop.wait(step):
            if time.monotonic() - self._last > self.timeout_s:
                # Act first, then flag: once `expired` is set the bus refuses transactions.
                with contextlib.suppress(Exception):
                    self._on_expire()
                self.expired = True
                return


# --- jam detection ------------------------------------------------------------------------


@dataclass(frozen=True)
class JamEvent:
    servo_id: int
    time: float
    position_rad: float
    reason: str


@dataclass
class JamDetector:
    """Current (or load) above a threshold, or following error above a bound, for longer
    than `window_s` => jam. In velocity mode the following error is the integral of the
    velocity error (how far the shaft has fallen behind the profile)."""

    current_a: float | None = None
    load_fraction: float | None = None
    following_error_rad: float | None = math.radians(15.0)
    window_s: float = 0.1
    _over_since: float | None = field(default=None, repr=False)
    _lag_since: float | None = field(default=None, repr=False)
    _lag: float = field(default=0.0, repr=False)
    _last_t: float | None = field(default=None, repr=False)

    def reset(self) -> None:
        self._over_since = self._lag_since = self._last_t = None
        self._lag = 0.0

    def update(self, state: ServoState, *, velocity_mode: bool) -> JamEvent | None:
        t = state.time
        dt = 0.0 if self._last_t is None else max(0.0, t - self._last_t)
        self._last_t = t
        reason_over = None
        if self.current_a is not None and state.current_a is not None:
            if abs(state.current_a) > self.current_a:
                reason_over = f"current {abs(state.current_a):.2f} A above {self.current_a:.2f} A"
        if self.load_fraction is not None and state.load_fraction is not None:
            if abs(state.load_fraction) > self.load_fraction:
                reason_over = (
                    f"load {100 * abs(state.load_fraction):.0f} % above "
                    f"{100 * self.load_fraction:.0f} %"
                )
        if velocity_mode:
            self._lag += (state.velocity_trajectory_rad_s - state.velocity_rad_s) * dt
            lag = self._lag
        else:
            lag = state.position_trajectory_rad - state.position_rad
        reason_lag = None
        if self.following_error_rad is not None and abs(lag) > self.following_error_rad:
            reason_lag = (
                f"following error {math.degrees(abs(lag)):.1f}° above "
                f"{math.degrees(self.following_error_rad):.1f}°"
            )
        self._over_since = (self._over_since or t) if reason_over else None
        self._lag_since = (self._lag_since or t) if reason_lag else None
        for since, reason in ((self._over_since, reason_over), (self._lag_since, reason_lag)):
            if since is not None and reason and t - since >= self.window_s:
                return JamEvent(state.id, t, state.position_rad, f"{reason} for {t - since:.2f} s")
        return None


# --- one servo ----------------------------------------------------------------------------

_MODE_ALIASES = {
    "velocity": T.MODE_VELOCITY,
    "position": T.MODE_POSITION,
    "extended": T.MODE_EXTENDED_POSITION,
    "extended-position": T.MODE_EXTENDED_POSITION,
    "current": T.MODE_CURRENT,
    "pwm": T.MODE_PWM,
}


class XSeriesServo:
    """One X-series servo on a `ServoBus`; get it with `bus.servo(id)`."""

    def __init__(self, bus: ServoBus, dxl_id: int, model: T.ModelSpec) -> None:
        self.bus = bus
        self.id = dxl_id
        self.model = model
        self.direct_block = False
        self._mode: int | None = None

    def __repr__(self) -> str:
        return f"XSeriesServo(id={self.id}, model={self.model.name})"

    @property
    def has_current_sensing(self) -> bool:
        return self.model.has_current_sensing

    def map_state_block(self) -> None:
        """Point Indirect Address 1.. at the state items, so one read gets them all."""
        addrs: list[int] = []
        for addr, size in STATE_BLOCK:
            addrs.extend(range(addr, addr + size))
        payload = b"".join(T.pack(a, 2) for a in addrs)
        try:
            self.bus.write(self.id, T.ADDR_INDIRECT_ADDRESS_1, payload, "map state block")
            self.direct_block = False
        except ServoStatusError:
            # Some firmware refuses it (e.g. with torque on): read 70..146 in one go.
            self.direct_block = True

    # configuration

    @property
    def operating_mode(self) -> int:
        if self._mode is None:
            self._mode = self.bus.read_int(self.id, T.ADDR_OPERATING_MODE, 1)
        return self._mode

    def set_operating_mode(self, mode: int | str) -> None:
        """EEPROM item: the servo refuses it (access error) while torque is on."""
        value = _MODE_ALIASES[mode] if isinstance(mode, str) else int(mode)
        if value not in self.model.operating_modes:
            raise ServoError(
                f"servo {self.id} ({self.model.name}) has no operating mode "
                f"{T.MODE_NAMES.get(value, value)}"
            )
        self.bus.write_int(self.id, T.ADDR_OPERATING_MODE, 1, value, "set operating mode")
        self._mode = value

    def set_profile(self, velocity_rad_s: float | None, acceleration_rad_s2: float | None) -> None:
        """Profile Velocity / Acceleration; None or 0 means the servo's maximum."""
        v = 0 if not velocity_rad_s else max(1, T.rad_s_to_velocity_units(abs(velocity_rad_s)))
        a = (
            0
            if not acceleration_rad_s2
            else max(1, T.rad_s2_to_accel_units(abs(acceleration_rad_s2)))
        )
        self.bus.write_int(self.id, T.ADDR_PROFILE_ACCELERATION, 4, a, "set profile accel")
        self.bus.write_int(self.id, T.ADDR_PROFILE_VELOCITY, 4, v, "set profile velocity")

    def set_current_limit(self, amps: float) -> None:
        if not self.has_current_sensing:
            raise ServoError(f"servo {self.id} ({self.model.name}) has no current limit")
        units = T.a_to_current_units(amps)
        self.bus.write_int(self.id, T.ADDR_CURRENT_LIMIT, 2, units, "set current limit")

    def current_limit(self) -> float | None:
        if not self.has_current_sensing:
            return None
        return T.current_units_to_a(self.bus.read_int(self.id, T.ADDR_CURRENT_LIMIT, 2))

    def configure(
        self,
        *,
        mode: int | str | None = None,
        profile_velocity_rad_s: float | None = None,
        profile_acceleration_rad_s2: float | None = None,
        current_limit_a: float | None = None,
    ) -> None:
        """Torque off, then the EEPROM items (mode, current limit), then the profile."""
        self.torque_off()
        if mode is not None:
            self.set_operating_mode(mode)
        if current_limit_a is not None and self.has_current_sensing:
            self.set_current_limit(current_limit_a)
        self.set_profile(profile_velocity_rad_s, profile_acceleration_rad_s2)

    # torque and goals

    def torque_on(self) -> None:
        try:
            self.bus.write_int(self.id, T.ADDR_TORQUE_ENABLE, 1, 1, "torque on")
        except ServoStatusError as exc:
            if not exc.error & T.ERRBIT_ALERT:
                raise
            # After a shutdown the servo refuses torque until it is rebooted: say so.
            raise HardwareFault(
                self.id,
                self.hardware_error(),
                None,
                " (torque refused: reboot the servo to clear it)",
            ) from None

    def torque_off(self) -> None:
        self.bus.write_int(self.id, T.ADDR_TORQUE_ENABLE, 1, 0, "torque off")

    def torque_enabled(self) -> bool:
        return bool(self.bus.read_int(self.id, T.ADDR_TORQUE_ENABLE, 1))

    def set_goal_position(self, rad: float) -> None:
        self.bus.write_int(
            self.id, T.ADDR_GOAL_POSITION, 4, T.rad_to_ticks(rad), "set goal position"
        )

    def set_goal_velocity(self, rad_s: float) -> None:
        self.bus.write_int(
            self.id, T.ADDR_GOAL_VELOCITY, 4, T.rad_s_to_velocity_units(rad_s), "set goal velocity"
        )

    def hardware_error(self) -> int:
        return self.bus.read_int(self.id, T.ADDR_HARDWARE_ERROR_STATUS, 1)

    def reboot(self) -> None:
        """Clears a hardware error (the only way after a shutdown); remaps the block."""
        self.bus.reboot(self.id)
        self._mode = None
        self.map_state_block()

    def read_state(self) -> ServoState:
        return self.bus.read_states([self])[self.id]

    def info(self) -> dict[str, object]:
        """Identity and settings, for `mpcmech servo info`."""
        b, i = self.bus, self.id
        out: dict[str, object] = {
            "id": i,
            "model": self.model.name,
            "model_number": self.model.number,
            "firmware": b.read_int(i, T.ADDR_FIRMWARE_VERSION, 1),
            "baud": T.BAUD_CODES.get(b.read_int(i, T.ADDR_BAUD_RATE, 1)),
            "return_delay_us": 2 * b.read_int(i, T.ADDR_RETURN_DELAY_TIME, 1),
            "operating_mode": T.MODE_NAMES.get(self.operating_mode, self.operating_mode),
            "torque_enabled": self.torque_enabled(),
            "velocity_limit_rad_s": T.velocity_units_to_rad_s(
                b.read_int(i, T.ADDR_VELOCITY_LIMIT, 4)
            ),
            "status_return_level": b.read_int(i, T.ADDR_STATUS_RETURN_LEVEL, 1),
        }
        if self.has_current_sensing:
            out["current_limit_a"] = self.current_limit()
        st = self.read_state()
        out.update(
            position_rad=st.position_rad,
            voltage_v=st.voltage_v,
            temperature_c=st.temperature_c,
            hardware_error=T.describe_hardware_error(st.hardware_error),
        )
        return out

    # motions with safety checks

    def _check(self, st: ServoState, jam: JamDetector | None, velocity_mode: bool) -> None:
        if st.hardware_error:
            self._emergency_stop(velocity_mode)
            raise HardwareFault(self.id, st.hardware_error, st.position_rad)
        if st.bus_watchdog_tripped:
            self._emergency_stop(velocity_mode)
            raise BusWatchdogTripped(self.id, st.position_rad)
        if jam is not None:
            event = jam.update(st, velocity_mode=velocity_mode)
            if event is not None:
                self._emergency_stop(velocity_mode)
                raise JamDetected(event)

    def _emergency_stop(self, velocity_mode: bool) -> None:
        """Stop the motion and take the torque away at once (the guard confirms it)."""
        with contextlib.suppress(ServoError):
            self.bus.sync_write(T.ADDR_TORQUE_ENABLE, 1, {self.id: 0})
        with contextlib.suppress(ServoError):
            self.torque_off()

    def move_to(
        self,
        rad: float,
        *,
        timeout_s: float = 30.0,
        jam: JamDetector | None = None,
        on_state: Callable[[ServoState], None] | None = None,
        settle_rad: float = math.radians(1.0),
    ) -> ServoState:
        """Profiled move to `rad` (position modes), polling the state until it arrives."""
        if jam is not None:
            jam.reset()
        self.set_goal_position(rad)
        t_end = time.monotonic() + timeout_s
        while True:
            st = self.read_state()
            if on_state is not None:
                on_state(st)
            self._check(st, jam, velocity_mode=False)
            if not st.moving and abs(st.position_rad - rad) <= settle_rad:
                return st
            if time.monotonic() > t_end:
                raise ServoError(
                    f"servo {self.id}: move to {_deg(rad)} not finished after "
                    f"{timeout_s:.1f} s (at {_deg(st.position_rad)})"
                )

    def run_velocity(
        self,
        rad_s: float,
        *,
        duration_s: float | None = None,
        until_rad: float | None = None,
        jam: JamDetector | None = None,
        on_state: Callable[[ServoState], None] | None = None,
        period_s: float = 0.0,
        stop: bool = True,
    ) -> list[ServoState]:
        """Turn at `rad_s` (velocity mode) for `duration_s` or until the position passes
        `until_rad`, logging every sync read; returns the states read."""
        if duration_s is None and until_rad is None:
            raise ValueError("run_velocity needs duration_s or until_rad")
        if jam is not None:
            jam.reset()
        log: list[ServoState] = []
        start = self.read_state()
        self.set_goal_velocity(rad_s)
        t_end = start.time + duration_s if duration_s is not None else math.inf
        direction = 1.0 if rad_s >= 0 else -1.0
        next_t = time.monotonic()
        try:
            while True:
                st = self.read_state()
                log.append(st)
                if on_state is not None:
                    on_state(st)
                self._check(st, jam, velocity_mode=True)
                if st.time >= t_end:
                    break
                if until_rad is not None and (st.position_rad - until_rad) * direction >= 0:
                    break
                if period_s:
                    next_t += period_s
                    delay = next_t - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
        finally:
            if stop:
                with contextlib.suppress(ServoError):
                    self.set_goal_velocity(0.0)
        return log
