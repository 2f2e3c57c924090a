"""Several seeds, one mechanism: which of the searches' results to keep.

The search is seeded (`SearchSettings.seed`): the candidate pools, hence the mechanism,
differ from seed to seed, and so does the play the 0.2 mm clearance leaves, which sets
how far the printed follower strays from its target. On the 1R1T example with one recipe
(docs/synthesis.md, "Restarts") seeds 0–3 gave designed play of 1.80–5.08° and printed
play of 1.20–2.73°. `mpcmech synth --restarts N` runs the search for seeds seed … seed+N−1
and keeps, of those that meet the targets, the one whose play at the clearance is least
relative to issue #4's targets (1° for 1R/1R1T, 0.5 mm for the 1R1T's slide, 2° for 3R);
if none meets them, the one nearest to (the search's own order: form closure first).
"""

from __future__ import annotations

import math
from typing import Any

from synth.play import ORIENTATION_LIMIT_DEG, TRANSLATION_LIMIT_MM


def play_score(data: dict[str, Any]) -> float:
    """max(rotation play / target, translation play / target) over the period at the
    0.2 mm clearance (`metrics.play_at_0.2mm`, the contacts the carve leaves); inf where
    the contacts leave the follower unbounded or no play was measured."""
    play = data["metrics"].get("play_at_0.2mm")
    if not play:
        return math.inf
    rot = play["rotation_deg"]["max"]
    if rot is None:
        return math.inf
    score = rot / ORIENTATION_LIMIT_DEG[str(data["class"])]
    if "translation_mm" in play:
        tra = play["translation_mm"]["max"]
        if tra is None:
            return math.inf
        score = max(score, tra / TRANSLATION_LIMIT_MM)
    return float(score)


def closure_reached(data: dict[str, Any]) -> float:
    """The least of the designed, carved and reach closure fractions (E_valiTime): every
    one must be 1 for the search to call a mechanism ok."""
    m = data["metrics"]
    vals = [float(m["E_valiTime"])]
    carved = m.get("carved")
    if carved:
        vals.append(float(carved["E_valiTime"]))
        if carved.get("reach"):
            vals.append(float(carved["reach"]["E_valiTime"]))
    return min(vals)


def restart_record(data: dict[str, Any]) -> dict[str, Any]:
    """What `metrics.restarts` keeps of one seed's result."""
    m = data["metrics"]
    play = m.get("play_at_0.2mm") or {}
    return {
        "seed": m["seed"],
        "status": data["status"],
        "K": m["K"],
        "d_x": m["d_x"],
        "closure": closure_reached(data),
        # None (JSON null) where the play is unbounded
        "play_score": score if math.isfinite(score := play_score(data)) else None,
        "rotation_play_deg_max": (play.get("rotation_deg") or {}).get("max"),
        "translation_play_mm_max": (play.get("translation_mm") or {}).get("max"),
        "seconds": m["seconds"],
    }


def choose(results: list[dict[str, Any]]) -> int:
    """Index of the result to keep: among those with status ok the least play score,
    then (where the carve leaves every one of them unbounded somewhere: status ok
    without --carve-aware asks only for designed closure) the most closure, then the
    earlier seed; if none is ok, the most closure, then the least E_maxDist."""
    if not results:
        raise ValueError("no results to choose from")
    ok = [i for i, d in enumerate(results) if d["status"] == "ok"]
    if ok:
        return min(ok, key=lambda i: (play_score(results[i]), -closure_reached(results[i]), i))

    def nearest(i: int) -> tuple[float, float, int]:
        md = results[i]["metrics"]["E_maxDist"]
        return (-closure_reached(results[i]), math.inf if md is None else md, i)

    return min(range(len(results)), key=nearest)
