"""Where the geometry stage runs work in a forked process, and where not.

Fork copies the caller's arrays without pickling them and re-imports nothing, which is
what makes a second process worth it for a few seconds of work (the carve's windows, the
check's interference sweep). It is used on Linux only: on macOS a forked child of a
process that has used the system frameworks can crash, and Windows has no fork; there
the work runs in the calling process.
"""

from __future__ import annotations

import multiprocessing
import sys
from multiprocessing.context import BaseContext


def fork_context() -> BaseContext | None:
    """The fork start method where it is safe here (Linux), else None (run inline)."""
    if sys.platform.startswith("linux") and "fork" in multiprocessing.get_all_start_methods():
        return multiprocessing.get_context("fork")
    return None
