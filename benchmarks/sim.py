"""Benchmark of the physics check: model build time and real-time factor at 10 rpm.

    python benchmarks/sim.py [--printed-follower] OUT [OUT ...]

For each mechanism directory: collision geometry + carving + error measurement + MJCF
compile times, then one driver period at 10 rpm in gravity −z on one core, driven on
through a jam (stop_on_jam=False) so the step cost is measured over the whole period.
The follower is the crest capsules, or with `--printed-follower` the printed follower's
pieces (the model `mpcmech sim` switches to when the capsule runs leave the print).
"""

from __future__ import annotations

import json
import os
import platform
import sys
import time
from pathlib import Path

# this script is named sim.py: keep its own folder off the path so `sim` is the package
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from sim.model import build_model  # noqa: E402
from sim.run import RunSettings, run_check  # noqa: E402
from synth.mechanism_io import load_mechanism  # noqa: E402


def bench(out: Path, printed_follower: bool = False) -> dict:
    mech = load_mechanism(out)
    t0 = time.perf_counter()
    built = build_model(mech, out, follower_pieces=printed_follower)
    build_s = time.perf_counter() - t0
    res = run_check(built, (0.0, 0.0, -9.81), RunSettings(periods=1, rpm=10.0, stop_on_jam=False))
    return {
        "mechanism": str(out),
        "class": mech["class"],
        "follower_model": "printed follower" if printed_follower else "capsules",
        "K": len(mech["pairs"]),
        "ngeom": int(built.model.ngeom),
        "build_s": build_s,
        "build_timings_s": built.timings,
        "sim_time_s": res["sim_time_s"],
        "wall_time_s": res["wall_time_s"],
        "real_time_factor": res["real_time_factor"],
        "steps": res["steps"],
        "us_per_step": 1e6 * res["wall_time_s"] / max(1, res["steps"]),
    }


def main(argv: list[str]) -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    when = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    print(f"# {when}, {platform.machine()}, {os.cpu_count()} cores")
    printed = "--printed-follower" in argv
    for arg in (a for a in argv if a != "--printed-follower"):
        r = bench(Path(arg), printed)
        print(json.dumps(r))
        print(
            f"{r['class']:5s} {r['follower_model']} K={r['K']} geoms={r['ngeom']:5d}"
            f" build {r['build_s']:6.1f} s"
            f"  RTF {r['real_time_factor']:5.2f}  ({r['us_per_step']:.0f} µs/step)"
        )


if __name__ == "__main__":
    main(sys.argv[1:])
