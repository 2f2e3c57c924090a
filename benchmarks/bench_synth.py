"""Synthesis benchmark: the three shared examples at the default (full) budget.

Prints the paper's Table-1 row for each example (class, K, d_x, E_valiTime, E_maxDist,
minutes) plus max |n·T̂1|. Not a test: the numbers go into README with date and machine.

    python benchmarks/bench_synth.py [--workers 2] [--out /tmp/mpcmech-bench] [--carve-aware]

With --carve-aware (synth.search.carve_aware_settings) the rows add the closure of the
contacts the carve leaves (metrics.carved), which that profile must reach.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from datetime import date
from pathlib import Path

from synth.motion import load_motion
from synth.output import mechanism_dict, write_mechanism
from synth.search import SearchSettings, carve_aware_settings, synthesize

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CASES = ["fig11_nonuniform_1r", "rocker_slide_1r1t", "figure_eight_3r"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--out", type=Path, default=Path("/tmp/mpcmech-bench"))
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--carve-aware", action="store_true", help="the carve-aware profile")
    ap.add_argument("cases", nargs="*", default=CASES)
    args = ap.parse_args()
    print(
        f"# {date.today()} · {platform.node()} · {os.cpu_count()} cores"
        f" · Python {platform.python_version()}"
    )
    print(
        "| example | class | K | d_x (mm) | E_valiTime | E_maxDist | max abs(n·T̂1) "
        "| carved E_valiTime / E_maxDist | wall (s) | status |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for name in args.cases:
        motion = load_motion(EXAMPLES / f"{name}.yaml")
        settings = SearchSettings(workers=args.workers, seed=args.seed)
        if args.carve_aware:
            settings = carve_aware_settings(settings)
        t0 = time.perf_counter()
        result = synthesize(motion, settings)
        data = mechanism_dict(motion, result, settings)
        wall = time.perf_counter() - t0
        write_mechanism(args.out / name, data)
        m = data["metrics"]
        md = "—" if m["E_maxDist"] is None else f"{m['E_maxDist']:.3f}"
        c = m.get("carved")
        carved = f"{c['E_valiTime']:.3f} / {c['E_maxDist']:.3f}" if c else "—"
        print(
            f"| {name} | {motion.cls} | {m['K']} | {m['d_x']:.1f} | {m['E_valiTime']:.3f} | {md} "
            f"| {m['max_abs_n_dot_t1']:.4f} | {carved} | {wall:.1f} | {data['status']} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
