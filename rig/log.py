"""The rig run's streaming log: append-only CSV tables and a JSON-lines event file.

Layout of `OUT/rig/log/` (docs/rig.md):

- `events.jsonl`  one JSON object per line: `start` (run metadata), `phase`, `fault`,
  `calibration`, `aborted`, and finally `complete`. A log without `complete` is incomplete:
  the run died or was stopped; everything before that line is still valid.
- `servo.csv`     every sync read of the servo (one monotonic clock, `time.monotonic()`).
- `frames.csv`    every camera frame: host arrival time, the image file (or empty when the
  frame was dropped) and, on a simulated rig, the plant's true follower pose.
- `frames/NNNNNN.png`  the images; each written to a temporary name and renamed, so a file
  that exists is whole.
- `poses.csv`     tracking results per frame (derived from the images; `mpcmech rig report`
  rebuilds it when it is missing or short).

CSV was chosen over Parquet/MCAP: every tool reads it, it needs no dependency, and a file cut
off mid-line by a dying process loses at most that line (the reader skips a torn last row).
Writers flush at intervals (`flush_s`) and on every event, so a crash loses at most that
interval of data that was still in memory; `start`, `calibrated`, `aborted` and `complete`
are also fsynced (outside the control loop).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import threading
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

SERVO_COLUMNS = (
    "phase",
    "time",
    "position_rad",
    "velocity_rad_s",
    "current_a",
    "load_fraction",
    "voltage_v",
    "temperature_c",
    "hardware_error",
    "moving",
    "position_trajectory_rad",
    "velocity_trajectory_rad_s",
    "logged_time",
)
FRAME_COLUMNS = (
    "frame",
    "phase",
    "time",
    "file",
    "dropped",
    "true_qw",
    "true_qx",
    "true_qy",
    "true_qz",
    "true_x",
    "true_y",
    "true_z",
    "true_driver_rad",
)
POSE_COLUMNS = (
    "frame",
    "found",
    "qw",
    "qx",
    "qy",
    "qz",
    "x",
    "y",
    "z",
    "n_tags",
    "reproj_px",
    "joint_found",
    "jqw",
    "jqx",
    "jqy",
    "jqz",
    "jx",
    "jy",
    "jz",
    "joint_reproj_px",
    "reason",
)


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float | np.floating):
        f = float(v)  # plain repr: numpy 2's repr of its scalars is "np.float64(...)"
        return "" if math.isnan(f) else repr(f)
    if isinstance(v, np.integer):
        return str(int(v))
    return str(v)


class CsvStream:
    """An append-only CSV table, flushed to the OS every `flush_s` seconds; thread-safe."""

    def __init__(self, path: Path, columns: Sequence[str], flush_s: float = 0.25) -> None:
        self.path = Path(path)
        self.columns = tuple(columns)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._f = open(self.path, "a", newline="", buffering=1 << 16)  # noqa: SIM115
        self._lock = threading.Lock()
        self._flush_s = flush_s
        self._last_flush = time.monotonic()
        self.rows = 0
        if new:
            self._f.write(",".join(self.columns) + "\n")
            self._f.flush()

    def append(self, row: Sequence[Any]) -> None:
        line = ",".join(_fmt(v) for v in row) + "\n"
        with self._lock:
            if self._f.closed:
                return
            self._f.write(line)
            self.rows += 1
            now = time.monotonic()
            if now - self._last_flush >= self._flush_s:
                self._f.flush()
                self._last_flush = now

    def flush(self, sync: bool = False) -> None:
        with self._lock:
            if self._f.closed:
                return
            self._f.flush()
            if sync:
                os.fsync(self._f.fileno())

    def close(self) -> None:
        with self._lock:
            if not self._f.closed:
                self._f.flush()
                os.fsync(self._f.fileno())
                self._f.close()


class RunLog:
    """The writer side: opened once per run (appends to an existing log of the same run)."""

    def __init__(self, directory: str | Path, *, flush_s: float = 0.25) -> None:
        self.dir = Path(directory)
        self.frames_dir = self.dir / "frames"
        self.frames_dir.mkdir(parents=True, exist_ok=True)
        self.servo = CsvStream(self.dir / "servo.csv", SERVO_COLUMNS, flush_s)
        self.frames = CsvStream(self.dir / "frames.csv", FRAME_COLUMNS, flush_s)
        self._events = open(self.dir / "events.jsonl", "a", buffering=1)  # noqa: SIM115
        self._elock = threading.Lock()
        self.phase = "setup"

    # Events written outside the control loop are fsynced; the others (phase changes, faults)
    # are only flushed to the OS: an fsync on a busy disk can take longer than the servo's
    # watchdog allows, and a flushed line survives the process dying anyway.
    SYNCED = ("start", "calibrated", "calibration", "aborted", "complete")

    def event(self, kind: str, **data: Any) -> None:
        """Write one event line, and flush every table up to here (fsync for `SYNCED`)."""
        rec = {"event": kind, "time": time.monotonic(), "wall": time.time(), **data}
        line = json.dumps(rec, default=_json_default) + "\n"
        self.servo.flush()
        self.frames.flush()
        with self._elock:
            if self._events.closed:
                return
            self._events.write(line)
            self._events.flush()
            if kind in self.SYNCED:
                os.fsync(self._events.fileno())

    def set_phase(self, phase: str, **data: Any) -> None:
        self.phase = phase
        self.event("phase", phase=phase, **data)

    def servo_state(self, st: Any, phase: str | None = None) -> None:
        self.servo.append(
            (
                phase or self.phase,
                st.time,
                st.position_rad,
                st.velocity_rad_s,
                st.current_a,
                st.load_fraction,
                st.voltage_v,
                st.temperature_c,
                st.hardware_error,
                st.moving,
                st.position_trajectory_rad,
                st.velocity_trajectory_rad_s,
                time.monotonic(),
            )
        )

    def close(self) -> None:
        self.servo.close()
        self.frames.close()
        with self._elock:
            if not self._events.closed:
                self._events.close()


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


# ---------------------------------------------------------------- reading back


def read_csv(path: str | Path, columns: Iterable[str] | None = None) -> list[dict[str, str]]:
    """Rows of a log table; a torn last line (a process killed mid-write) is skipped."""
    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text(errors="replace")
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # drop the partial last row
    rows = list(csv.DictReader(io.StringIO(text)))
    want = tuple(columns) if columns is not None else None
    if want and rows:
        rows = [r for r in rows if all(r.get(c) is not None for c in want)]
    return rows


def read_events(path: str | Path) -> list[dict[str, Any]]:
    path = Path(path)
    if not path.exists():
        return []
    out = []
    for line in path.read_text(errors="replace").splitlines():
        try:
            out.append(json.loads(line))
        except json.JSONDecodeError:
            continue  # a torn last line
    return out


def num(v: str | None) -> float:
    """A CSV cell as a float (empty → NaN)."""
    if v is None or v == "":
        return float("nan")
    try:
        return float(v)
    except ValueError:
        return float("nan")


def column(rows: Sequence[dict[str, str]], name: str) -> np.ndarray:
    return np.array([num(r.get(name)) for r in rows], float)
