"""Benchmark: `mpcmech geometry` + `mpcmech check` at full resolution (360 carve poses,
360 check angles) on a synthesized mechanism folder; prints time per stage and triangle
counts.  Usage: python benchmarks/geometry.py OUT [OUT ...]  (each OUT has mechanism.json;
it is copied, not modified)."""

from __future__ import annotations

import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

from mpcmech.errors import CheckFailed
from synth.geometry_cli import build_geometry, check_parts


def run(src: Path) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / src.name
        shutil.copytree(src, out, ignore=shutil.ignore_patterns("parts", "check.json"))
        t0 = time.perf_counter()
        geo = build_geometry(out)
        t1 = time.perf_counter()
        try:
            rep = check_parts(out)
            status = "pass"
        except CheckFailed as exc:
            rep = json.loads((out / "check.json").read_text())
            status = f"FAIL: {exc}"
        t2 = time.perf_counter()
    return {
        "mechanism": str(src),
        "geometry_s": round(t1 - t0, 1),
        "check_s": round(t2 - t1, 1),
        "total_s": round(t2 - t0, 1),
        "triangles": geo["triangles"],
        "geometry_stages_s": {k: round(v, 2) for k, v in geo["timings_s"].items()},
        "check_stages_s": {k: round(v, 2) for k, v in rep["timings_s"].items()},
        "status": status,
        "results": rep["results"],
    }


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        print(json.dumps(run(Path(arg)), indent=1))
