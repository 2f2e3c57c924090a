"""Sync-read throughput against the virtual servo bus, through the real dynamixel_sdk.

    python benchmarks/servo_throughput.py [--seconds 3]

Prints the rate of one GroupSyncRead of Present Current/Velocity/Position (126..135) for
one servo, and of the driver's full state read (`XSeriesServo.read_state()`), with the
virtual bus served from a thread of this process and from a separate `mpcmech servo-sim`
process. A measurement, not a test: nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable

from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead

from rig import dxl_table as T
from rig.servo import ServoBus
from rig.simulated.servo_bus import VirtualBus


def _rate(fn: Callable[[], object], seconds: float) -> tuple[float, float]:
    n = 0
    cpu0, t0 = time.process_time(), time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    wall = time.perf_counter() - t0
    return n / wall, (time.process_time() - cpu0) / wall


def _measure(port: str, label: str, seconds: float) -> None:
    with ServoBus(port) as bus:
        servo = bus.servo(1)
        group = GroupSyncRead(bus.port, bus.packet_handler, T.ADDR_PRESENT_CURRENT, 10)
        group.addParam(1)

        def raw() -> None:
            if group.txRxPacket() != COMM_SUCCESS:
                raise RuntimeError("sync read failed")

        hz, cpu = _rate(raw, seconds)
        print(
            f"{label:28s} sync read current+velocity+position (10 B): {hz:7.0f} Hz"
            f"  (process CPU {100 * cpu:.0f} %)"
        )
        hz, cpu = _rate(servo.read_state, seconds)
        print(
            f"{label:28s} read_state(), full state block   (23 B): {hz:7.0f} Hz"
            f"  (process CPU {100 * cpu:.0f} %)"
        )
        print(f"{label:28s} retries {bus.stats.retries}, failures {bus.stats.failures}")
        bus.servos.clear()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    args = ap.parse_args()
    print(
        f"python {sys.version.split()[0]}, {os.cpu_count()} CPUs, return delay 500 us "
        "(factory default)"
    )
    with VirtualBus(ids=[1]) as vb:
        _measure(vb.port, "in-process thread:", args.seconds)
    with tempfile.TemporaryDirectory() as tmp:
        link = os.path.join(tmp, "dxl")
        proc = subprocess.Popen(
            [
                sys.executable,
                "-c",
                "from mpcmech.cli import main; main()",
                "servo-sim",
                "--link",
                link,
            ],
            stderr=subprocess.DEVNULL,
        )
        try:
            for _ in range(400):
                if os.path.islink(link):
                    break
                time.sleep(0.025)
            _measure(link, "servo-sim process:", args.seconds)
        finally:
            proc.terminate()
            proc.wait(timeout=10)


if __name__ == "__main__":
    main()
