"""Dynamixel X-series (Protocol 2.0) control table, model numbers and unit conversions.

One place for every number the driver (`rig.servo`) and the virtual servo
(`rig.simulated.servo_bus`) share, mirrored from the ROBOTIS e-manual pages of the
XM430-W350, XM430-W210 and XL430-W250 (and DESIGN.md, "Dynamixel facts"). Keeping both
sides on one table means a wrong address shows up as a failing test on real hardware,
not as two modules that agree with each other and with nothing else.

Units: raw control-table values are ints; everything leaving this module is SI
(radians, rad/s, A, V, Nm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

# --- Protocol 2.0 -------------------------------------------------------------------------

HEADER = bytes((0xFF, 0xFF, 0xFD, 0x00))
BROADCAST_ID = 0xFE
MAX_ID = 252

INST_PING = 0x01
INST_READ = 0x02
INST_WRITE = 0x03
INST_REG_WRITE = 0x04
INST_ACTION = 0x05
INST_FACTORY_RESET = 0x06
INST_REBOOT = 0x08
INST_CLEAR = 0x10
INST_STATUS = 0x55
INST_SYNC_READ = 0x82
INST_SYNC_WRITE = 0x83
INST_FAST_SYNC_READ = 0x8A
INST_BULK_READ = 0x92
INST_BULK_WRITE = 0x93
INST_FAST_BULK_READ = 0x9A

# Status packet error byte: bit 7 is the alert flag, the low 7 bits one error number.
ERRBIT_ALERT = 0x80
ERR_RESULT_FAIL = 1
ERR_INSTRUCTION = 2
ERR_CRC = 3
ERR_DATA_RANGE = 4
ERR_DATA_LENGTH = 5
ERR_DATA_LIMIT = 6
ERR_ACCESS = 7

ERROR_NAMES = {
    ERR_RESULT_FAIL: "result fail",
    ERR_INSTRUCTION: "instruction error",
    ERR_CRC: "CRC error",
    ERR_DATA_RANGE: "data range error",
    ERR_DATA_LENGTH: "data length error",
    ERR_DATA_LIMIT: "data limit error",
    ERR_ACCESS: "access error",
}

# Hardware Error Status (70) bits; Shutdown (63) uses the same bit layout.
HWERR_INPUT_VOLTAGE = 0x01
HWERR_OVERHEATING = 0x04
HWERR_MOTOR_ENCODER = 0x08
HWERR_ELECTRICAL_SHOCK = 0x10
HWERR_OVERLOAD = 0x20

HWERR_NAMES = {
    HWERR_INPUT_VOLTAGE: "input voltage error",
    HWERR_OVERHEATING: "overheating",
    HWERR_MOTOR_ENCODER: "motor encoder error",
    HWERR_ELECTRICAL_SHOCK: "electrical shock",
    HWERR_OVERLOAD: "overload",
}


def describe_hardware_error(bits: int) -> str:
    """Human-readable list of the Hardware Error Status bits, e.g. "overload"."""
    names = [name for bit, name in HWERR_NAMES.items() if bits & bit]
    unknown = bits & ~sum(HWERR_NAMES)
    if unknown:
        names.append(f"unknown bits 0x{unknown:02x}")
    return ", ".join(names) if names else "none"


def describe_status_error(error: int) -> str:
    """The error byte of a status packet as words ("access error", "alert")."""
    parts = []
    code = error & ~ERRBIT_ALERT
    if code:
        parts.append(ERROR_NAMES.get(code, f"unknown error {code}"))
    if error & ERRBIT_ALERT:
        parts.append("hardware alert")
    return ", ".join(parts) if parts else "no error"


# Baud Rate (8) codes -> bit/s.
BAUD_CODES = {
    0: 9600,
    1: 57600,
    2: 115200,
    3: 1_000_000,
    4: 2_000_000,
    5: 3_000_000,
    6: 4_000_000,
    7: 4_500_000,
}

# Operating Mode (11)
MODE_CURRENT = 0
MODE_VELOCITY = 1
MODE_POSITION = 3
MODE_EXTENDED_POSITION = 4
MODE_CURRENT_POSITION = 5
MODE_PWM = 16

MODE_NAMES = {
    MODE_CURRENT: "current",
    MODE_VELOCITY: "velocity",
    MODE_POSITION: "position",
    MODE_EXTENDED_POSITION: "extended-position",
    MODE_CURRENT_POSITION: "current-based-position",
    MODE_PWM: "pwm",
}

# --- Control table addresses (X-series, Protocol 2.0) ---------------------------------------

ADDR_MODEL_NUMBER = 0
ADDR_MODEL_INFORMATION = 2
ADDR_FIRMWARE_VERSION = 6
ADDR_ID = 7
ADDR_BAUD_RATE = 8
ADDR_RETURN_DELAY_TIME = 9
ADDR_DRIVE_MODE = 10
ADDR_OPERATING_MODE = 11
ADDR_SECONDARY_ID = 12
ADDR_PROTOCOL_TYPE = 13
ADDR_HOMING_OFFSET = 20
ADDR_MOVING_THRESHOLD = 24
ADDR_TEMPERATURE_LIMIT = 31
ADDR_MAX_VOLTAGE_LIMIT = 32
ADDR_MIN_VOLTAGE_LIMIT = 34
ADDR_PWM_LIMIT = 36
ADDR_CURRENT_LIMIT = 38
ADDR_VELOCITY_LIMIT = 44
ADDR_MAX_POSITION_LIMIT = 48
ADDR_MIN_POSITION_LIMIT = 52
ADDR_SHUTDOWN = 63
EEPROM_END = 64  # addresses below this are EEPROM: writable only while torque is off

ADDR_TORQUE_ENABLE = 64
ADDR_LED = 65
ADDR_STATUS_RETURN_LEVEL = 68
ADDR_REGISTERED_INSTRUCTION = 69
ADDR_HARDWARE_ERROR_STATUS = 70
ADDR_VELOCITY_I_GAIN = 76
ADDR_VELOCITY_P_GAIN = 78
ADDR_POSITION_D_GAIN = 80
ADDR_POSITION_I_GAIN = 82
ADDR_POSITION_P_GAIN = 84
ADDR_FEEDFORWARD_2ND_GAIN = 88
ADDR_FEEDFORWARD_1ST_GAIN = 90
ADDR_BUS_WATCHDOG = 98
ADDR_GOAL_PWM = 100
ADDR_GOAL_CURRENT = 102
ADDR_GOAL_VELOCITY = 104
ADDR_PROFILE_ACCELERATION = 108
ADDR_PROFILE_VELOCITY = 112
ADDR_GOAL_POSITION = 116
ADDR_REALTIME_TICK = 120
ADDR_MOVING = 122
ADDR_MOVING_STATUS = 123
ADDR_PRESENT_PWM = 124
ADDR_PRESENT_CURRENT = 126  # Present Load (0.1 %) on models without current sensing
ADDR_PRESENT_LOAD = 126
ADDR_PRESENT_VELOCITY = 128
ADDR_PRESENT_POSITION = 132
ADDR_VELOCITY_TRAJECTORY = 136
ADDR_POSITION_TRAJECTORY = 140
ADDR_PRESENT_INPUT_VOLTAGE = 144
ADDR_PRESENT_TEMPERATURE = 146
ADDR_INDIRECT_ADDRESS_1 = 168  # 28 entries of 2 bytes: 168..223
ADDR_INDIRECT_DATA_1 = 224  # 28 entries of 1 byte: 224..251
ADDR_INDIRECT_ADDRESS_29 = 578  # 578..633
ADDR_INDIRECT_DATA_29 = 634  # 634..661
INDIRECT_COUNT = 28
TABLE_SIZE = 662

# --- Field descriptions -------------------------------------------------------------------


@dataclass(frozen=True)
class Field:
    """One control-table item: where it is, how big, who may write it, its range."""

    name: str
    address: int
    size: int
    access: str  # "R" or "RW"
    initial: int = 0
    lo: int | None = None  # fixed range of the item (Data Range Error outside it)
    hi: int | None = None
    signed: bool = False

    @property
    def eeprom(self) -> bool:
        return self.address < EEPROM_END

    @property
    def writable(self) -> bool:
        return self.access == "RW"


def _common_fields() -> list[Field]:
    f = Field
    return (
        [
            f("model_number", ADDR_MODEL_NUMBER, 2, "R"),
            f("model_information", ADDR_MODEL_INFORMATION, 4, "R"),
            f("firmware_version", ADDR_FIRMWARE_VERSION, 1, "R", 46),
            f("id", ADDR_ID, 1, "RW", 1, 0, 252),
            f("baud_rate", ADDR_BAUD_RATE, 1, "RW", 1, 0, 7),
            f("return_delay_time", ADDR_RETURN_DELAY_TIME, 1, "RW", 250, 0, 254),
            f("drive_mode", ADDR_DRIVE_MODE, 1, "RW", 0, 0, 13),
            f("operating_mode", ADDR_OPERATING_MODE, 1, "RW", MODE_POSITION, 0, 16),
            f("secondary_id", ADDR_SECONDARY_ID, 1, "RW", 255, 0, 255),
            f("protocol_type", ADDR_PROTOCOL_TYPE, 1, "RW", 2, 1, 2),
            f("homing_offset", ADDR_HOMING_OFFSET, 4, "RW", 0, -1_044_479, 1_044_479, True),
            f("moving_threshold", ADDR_MOVING_THRESHOLD, 4, "RW", 10, 0, 1023),
            f("temperature_limit", ADDR_TEMPERATURE_LIMIT, 1, "RW", 80, 0, 100),
            f("pwm_limit", ADDR_PWM_LIMIT, 2, "RW", 885, 0, 885),
            f("max_position_limit", ADDR_MAX_POSITION_LIMIT, 4, "RW", 4095, 0, 4095),
            f("min_position_limit", ADDR_MIN_POSITION_LIMIT, 4, "RW", 0, 0, 4095),
            f("shutdown", ADDR_SHUTDOWN, 1, "RW", 52, 0, 255),
            f("torque_enable", ADDR_TORQUE_ENABLE, 1, "RW", 0, 0, 1),
            f("led", ADDR_LED, 1, "RW", 0, 0, 1),
            f("status_return_level", ADDR_STATUS_RETURN_LEVEL, 1, "RW", 2, 0, 2),
            f("registered_instruction", ADDR_REGISTERED_INSTRUCTION, 1, "R"),
            f("hardware_error_status", ADDR_HARDWARE_ERROR_STATUS, 1, "R"),
            f("position_d_gain", ADDR_POSITION_D_GAIN, 2, "RW", 0, 0, 16383),
            f("position_i_gain", ADDR_POSITION_I_GAIN, 2, "RW", 0, 0, 16383),
            f("feedforward_2nd_gain", ADDR_FEEDFORWARD_2ND_GAIN, 2, "RW", 0, 0, 16383),
            f("feedforward_1st_gain", ADDR_FEEDFORWARD_1ST_GAIN, 2, "RW", 0, 0, 16383),
            f("bus_watchdog", ADDR_BUS_WATCHDOG, 1, "RW", 0, -1, 127, True),
            f("goal_pwm", ADDR_GOAL_PWM, 2, "RW", 0, -885, 885, True),
            f("goal_velocity", ADDR_GOAL_VELOCITY, 4, "RW", 0, -1023, 1023, True),
            f("profile_acceleration", ADDR_PROFILE_ACCELERATION, 4, "RW", 0, 0, 32767),
            f("profile_velocity", ADDR_PROFILE_VELOCITY, 4, "RW", 0, 0, 32767),
            f("goal_position", ADDR_GOAL_POSITION, 4, "RW", 0, -1_048_575, 1_048_575, True),
            f("realtime_tick", ADDR_REALTIME_TICK, 2, "R"),
            f("moving", ADDR_MOVING, 1, "R"),
            f("moving_status", ADDR_MOVING_STATUS, 1, "R"),
            f("present_pwm", ADDR_PRESENT_PWM, 2, "R", signed=True),
            f("present_velocity", ADDR_PRESENT_VELOCITY, 4, "R", signed=True),
            f("present_position", ADDR_PRESENT_POSITION, 4, "R", signed=True),
            f("velocity_trajectory", ADDR_VELOCITY_TRAJECTORY, 4, "R", signed=True),
            f("position_trajectory", ADDR_POSITION_TRAJECTORY, 4, "R", signed=True),
            f("present_input_voltage", ADDR_PRESENT_INPUT_VOLTAGE, 2, "R"),
            f("present_temperature", ADDR_PRESENT_TEMPERATURE, 1, "R"),
        ]
        + [
            f(
                f"indirect_address_{i + 1}",
                ADDR_INDIRECT_ADDRESS_1 + 2 * i,
                2,
                "RW",
                ADDR_INDIRECT_DATA_1 + i,
                64,
                TABLE_SIZE - 1,
            )
            for i in range(INDIRECT_COUNT)
        ]
        + [
            f(f"indirect_data_{i + 1}", ADDR_INDIRECT_DATA_1 + i, 1, "RW", 0, 0, 255)
            for i in range(INDIRECT_COUNT)
        ]
        + [
            f(
                f"indirect_address_{i + 29}",
                ADDR_INDIRECT_ADDRESS_29 + 2 * i,
                2,
                "RW",
                ADDR_INDIRECT_DATA_29 + i,
                64,
                TABLE_SIZE - 1,
            )
            for i in range(INDIRECT_COUNT)
        ]
        + [
            f(f"indirect_data_{i + 29}", ADDR_INDIRECT_DATA_29 + i, 1, "RW", 0, 0, 255)
            for i in range(INDIRECT_COUNT)
        ]
    )


# --- Models -------------------------------------------------------------------------------


@dataclass(frozen=True)
class ModelSpec:
    """A servo model: its control table and the motor data the virtual servo needs."""

    name: str
    number: int
    has_current_sensing: bool
    operating_modes: tuple[int, ...]
    stall_torque_nm: float  # at 12 V
    stall_current_a: float  # at 12 V
    no_load_speed_rpm: float  # at 12 V
    fields: dict[int, Field] = field(repr=False, default_factory=dict)

    @property
    def torque_constant(self) -> float:
        """Nm per A at the output shaft, from the stall point (what the e-manual gives)."""
        return self.stall_torque_nm / self.stall_current_a

    @property
    def no_load_speed_rad_s(self) -> float:
        return self.no_load_speed_rpm * 2.0 * math.pi / 60.0

    def field_at(self, address: int) -> Field | None:
        return self.fields.get(address)

    def field(self, name: str) -> Field:
        for f in self.fields.values():
            if f.name == name:
                return f
        raise KeyError(name)


def _make_model(
    name: str,
    number: int,
    *,
    current: bool,
    modes: tuple[int, ...],
    stall_nm: float,
    stall_a: float,
    rpm: float,
    overrides: dict[str, dict],
    extra: list[Field],
) -> ModelSpec:
    fields: dict[int, Field] = {}
    for f in _common_fields() + extra:
        if f.name in overrides:
            f = Field(**{**f.__dict__, **overrides[f.name]})
        fields[f.address] = f
    fields[ADDR_MODEL_NUMBER] = Field("model_number", ADDR_MODEL_NUMBER, 2, "R", number)
    return ModelSpec(name, number, current, modes, stall_nm, stall_a, rpm, fields)


def _xm_extra(current_limit: int, velocity_limit: int) -> list[Field]:
    return [
        Field("max_voltage_limit", ADDR_MAX_VOLTAGE_LIMIT, 2, "RW", 160, 95, 160),
        Field("min_voltage_limit", ADDR_MIN_VOLTAGE_LIMIT, 2, "RW", 95, 95, 160),
        Field("current_limit", ADDR_CURRENT_LIMIT, 2, "RW", current_limit, 0, current_limit),
        Field("velocity_limit", ADDR_VELOCITY_LIMIT, 4, "RW", velocity_limit, 0, 1023),
        Field("velocity_i_gain", ADDR_VELOCITY_I_GAIN, 2, "RW", 1920, 0, 16383),
        Field("velocity_p_gain", ADDR_VELOCITY_P_GAIN, 2, "RW", 100, 0, 16383),
        Field("position_p_gain", ADDR_POSITION_P_GAIN, 2, "RW", 800, 0, 16383),
        Field("goal_current", ADDR_GOAL_CURRENT, 2, "RW", 0, -current_limit, current_limit, True),
        Field("present_current", ADDR_PRESENT_CURRENT, 2, "R", signed=True),
    ]


XM_MODES = (
    MODE_CURRENT,
    MODE_VELOCITY,
    MODE_POSITION,
    MODE_EXTENDED_POSITION,
    MODE_CURRENT_POSITION,
    MODE_PWM,
)
XL_MODES = (MODE_VELOCITY, MODE_POSITION, MODE_EXTENDED_POSITION, MODE_PWM)

MODELS: dict[str, ModelSpec] = {
    # Stall torque / current / no-load speed at 12 V from the e-manual specification tables.
    "XM430-W350": _make_model(
        "XM430-W350",
        1020,
        current=True,
        modes=XM_MODES,
        stall_nm=4.1,
        stall_a=2.3,
        rpm=46.0,
        overrides={},
        extra=_xm_extra(current_limit=1193, velocity_limit=200),
    ),
    "XM430-W210": _make_model(
        "XM430-W210",
        1030,
        current=True,
        modes=XM_MODES,
        stall_nm=3.0,
        stall_a=2.3,
        rpm=77.0,
        overrides={},
        extra=_xm_extra(current_limit=1193, velocity_limit=330),
    ),
    "XL430-W250": _make_model(
        "XL430-W250",
        1060,
        current=False,
        modes=XL_MODES,
        stall_nm=1.5,
        stall_a=1.4,
        rpm=61.0,
        overrides={},
        extra=[
            Field("max_voltage_limit", ADDR_MAX_VOLTAGE_LIMIT, 2, "RW", 140, 60, 140),
            Field("min_voltage_limit", ADDR_MIN_VOLTAGE_LIMIT, 2, "RW", 60, 60, 140),
            Field("velocity_limit", ADDR_VELOCITY_LIMIT, 4, "RW", 265, 0, 1023),
            Field("velocity_i_gain", ADDR_VELOCITY_I_GAIN, 2, "RW", 1000, 0, 16383),
            Field("velocity_p_gain", ADDR_VELOCITY_P_GAIN, 2, "RW", 100, 0, 16383),
            Field("position_p_gain", ADDR_POSITION_P_GAIN, 2, "RW", 640, 0, 16383),
            # No current sensing: 126 is Present Load, 0.1 % of maximum torque.
            Field("present_load", ADDR_PRESENT_LOAD, 2, "R", signed=True),
        ],
    ),
}
MODELS_BY_NUMBER: dict[int, ModelSpec] = {m.number: m for m in MODELS.values()}


def model_by_number(number: int) -> ModelSpec | None:
    return MODELS_BY_NUMBER.get(number)


# --- Unit conversions ---------------------------------------------------------------------

TICKS_PER_REV = 4096
RAD_PER_TICK = 2.0 * math.pi / TICKS_PER_REV
RPM_PER_VELOCITY_UNIT = 0.229
RAD_S_PER_VELOCITY_UNIT = RPM_PER_VELOCITY_UNIT * 2.0 * math.pi / 60.0
# Profile Acceleration unit, velocity-based profile: 214.577 rev/min^2.
RAD_S2_PER_ACCEL_UNIT = 214.577 * 2.0 * math.pi / 3600.0
A_PER_CURRENT_UNIT = 2.69e-3
V_PER_VOLTAGE_UNIT = 0.1
LOAD_FRACTION_PER_UNIT = 1e-3  # 0.1 %
BUS_WATCHDOG_UNIT_S = 0.020
RETURN_DELAY_UNIT_S = 2e-6


def ticks_to_rad(ticks: int) -> float:
    return ticks * RAD_PER_TICK


def rad_to_ticks(rad: float) -> int:
    return int(round(rad / RAD_PER_TICK))


def velocity_units_to_rad_s(units: int) -> float:
    return units * RAD_S_PER_VELOCITY_UNIT


def rad_s_to_velocity_units(rad_s: float) -> int:
    return int(round(rad_s / RAD_S_PER_VELOCITY_UNIT))


def accel_units_to_rad_s2(units: int) -> float:
    return units * RAD_S2_PER_ACCEL_UNIT


def rad_s2_to_accel_units(rad_s2: float) -> int:
    return int(round(rad_s2 / RAD_S2_PER_ACCEL_UNIT))


def current_units_to_a(units: int) -> float:
    return units * A_PER_CURRENT_UNIT


def a_to_current_units(amps: float) -> int:
    return int(round(amps / A_PER_CURRENT_UNIT))


def to_signed(value: int, size: int) -> int:
    """Two's complement of a `size`-byte unsigned control-table value."""
    bits = 8 * size
    value &= (1 << bits) - 1
    return value - (1 << bits) if value >= 1 << (bits - 1) else value


def to_unsigned(value: int, size: int) -> int:
    return value & ((1 << (8 * size)) - 1)


def pack(value: int, size: int) -> bytes:
    """Little-endian bytes of a control-table value (signed values wrap like the servo)."""
    return to_unsigned(value, size).to_bytes(size, "little")


def unpack(data: bytes | list[int], signed: bool = False) -> int:
    value = int.from_bytes(bytes(data), "little")
    return to_signed(value, len(data)) if signed else value
