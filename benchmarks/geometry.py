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
        "summary": summary(rep["results"]),
        "failures": [f"{f['check']} ({f['part']}): {f['message']}" for f in rep["failures"]],
        "results": rep["results"],
    }


def summary(r: dict) -> dict:
    """One number per check (the full report is under `results`)."""
    g, c, i = r["contact_gap"], r["curves"], r["interference"]
    return {
        "watertight": {k: v["watertight"] for k, v in r["integrity"].items()},
        "bodies": {k: v["bodies"] for k, v in r["integrity"].items()},
        "min_wall_mm": {k: round(v["min_mm"], 3) for k, v in r["wall"].items()},
        "interference_max_mm3": {k: round(v, 3) for k, v in i.items() if k.endswith("_max_mm3")},
        "c2_fraction_within_0.05mm": round(c["c2_fraction_within_mm"], 3),
        "c2_fraction_normal_within_5deg": round(c["c2_fraction_normal_within"], 3),
        "c1_fraction_within": round(c["c1_fraction_within"], 3),
        "contact_gap_min_mm": round(g["min_mm"], 3),
        "contact_gap_fraction_ok": round(g["fraction_ok"], 3),
        "contact_gap_per_pair_ok": [round(x, 3) for x in g["per_pair_fraction_ok"]],
    }


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        print(json.dumps(run(Path(arg)), indent=1))
