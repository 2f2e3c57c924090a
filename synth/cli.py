"""`mpcmech synth MOTION -o OUT`: the synthesis stage on the command line."""

from __future__ import annotations

import json
import math
import os
import sys
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

import click

from mpcmech.errors import CheckFailed, InputError
from synth.motion import Motion, load_motion
from synth.output import mechanism_dict, write_mechanism, write_plots
from synth.restarts import choose, restart_record
from synth.search import SearchSettings, carve_aware_settings, synthesize


def _dx_values(spec: str | None, unit_mm: float) -> tuple[float, ...] | None:
    """Parse --dx-mm 'start:stop:step' or 'a,b,c' (millimetres) into paper units."""
    if spec is None:
        return None
    try:
        if ":" in spec:
            a, b, c = (float(v) for v in spec.split(":"))
            vals = []
            x = a
            while x <= b + 1e-9:
                vals.append(x)
                x += c
        else:
            vals = [float(v) for v in spec.split(",")]
    except ValueError:
        raise InputError(
            "--dx-mm", None, f"{spec!r} is not 'start:stop:step' or a list of mm"
        ) from None
    if not vals or any(v <= 0 for v in vals):
        raise InputError("--dx-mm", None, "values must be positive millimetres")
    return tuple(v / unit_mm for v in vals)


def _restarted(
    motion: Motion, settings: SearchSettings, restarts: int, progress: Callable[[str], None]
) -> dict:
    """mechanism.json content of the seed `restarts.choose` keeps, with every seed's
    record in metrics.restarts."""
    results, records = [], []
    for i in range(restarts):
        s = replace(settings, seed=settings.seed + i)
        progress(f"restart {i + 1}/{restarts}: seed {s.seed}")
        results.append(mechanism_dict(motion, synthesize(motion, s, progress), s))
        records.append(rec := restart_record(results[-1]))
        score = rec["play_score"]
        progress(
            f"seed {s.seed}: {rec['status']}, K = {rec['K']}, closure {rec['closure']:.3f},"
            f" play score {'unbounded' if score is None else f'{score:.2f}'}"
        )
    keep = choose(results)
    data = results[keep]
    data["metrics"]["restarts"] = {
        "chosen_seed": data["metrics"]["seed"],
        "rule": "status ok first, then the least play_score: max over the period of "
        "rotation play / target (1° 1R/1R1T, 2° 3R) and translation play / 0.5 mm at the "
        "0.2 mm clearance (metrics.play_at_0.2mm)",
        "seeds": records,
        "seconds_total": sum(float(r["seconds"]) for r in records),
    }
    return data


@click.command("synth")
@click.argument("motion_file", type=click.Path(path_type=Path))
@click.option(
    "-o", "--out", "out", type=click.Path(path_type=Path), required=True, help="output folder"
)
@click.option("--seed", default=0, show_default=True, help="random seed (results are reproducible)")
@click.option(
    "--restarts",
    default=1,
    show_default=True,
    type=int,
    help="run the search for seeds SEED … SEED+N-1 and keep, of those that meet the "
    "targets, the one with the least play at the 0.2 mm clearance (relative to 1°, "
    "0.5 mm; 3R 2°); metrics.restarts records every seed (docs/synthesis.md, 'Restarts')",
)
@click.option("--samples", default=360, show_default=True, help="samples N over the period")
@click.option(
    "--k-min",
    type=int,
    default=None,
    help="smallest K tried (default N_dof + 1); with --carve-aware the result at each K "
    "is the full search's",
)
@click.option("--k-max", type=int, default=None, help="largest K tried (default N_dof + 4)")
@click.option(
    "--unit-mm",
    default=5.0,
    show_default=True,
    help="mm per paper length unit (scales the mechanism)",
)
@click.option(
    "--dx-mm", default=None, help="driver distances tried, mm: 'start:stop:step' or 'a,b,c'"
)
@click.option(
    "--workers", default=0, show_default=True, help="processes for candidate solves (0: all cores)"
)
@click.option("--pool-size", default=None, type=int, help="accepted candidates wanted per band")
@click.option("--max-attempts", default=None, type=int, help="solves per band at most")
@click.option(
    "--carve-aware",
    is_flag=True,
    help="accept only mechanisms whose carved driver keeps form closure (short loops, "
    "bigger pools; experimental, see docs/synthesis.md)",
)
@click.option(
    "--arm-target-mm",
    default=0.0,
    show_default=True,
    help="1R/1R1T: torque arm each contact is pulled towards by an energy term (not a "
    "bound), mm; long arms over parts of the period let the play polish find a live "
    "contact with a long arm at every sample (0: off; docs/synthesis.md, 'Play at the clearance')",
)
@click.option(
    "--arm-weight",
    default=10.0,
    show_default=True,
    help="--arm-target-mm: weight of its energy term (the paper's terms sum to about 1-3)",
)
@click.option(
    "--arm-min-mm",
    default=0.0,
    show_default=True,
    type=float,
    help="1R/1R1T: least torque arm of every contact about the follower axis, mm; the play "
    "a clearance c leaves is about c / arm (0: the paper's angle bound only)",
)
@click.option(
    "--radius-min-mm",
    default=0.0,
    show_default=True,
    type=float,
    help="least distance of every contact from the follower's joint (1R/1R1T: its axis; "
    "3R: its pivot), mm: keeps the curves off the printed pin, rod or ball",
)
@click.option(
    "--c1-radius-max-mm",
    default=0.0,
    show_default=True,
    type=float,
    help="largest distance of every contact from the driver axis (the radius of c1), mm "
    "(0: none); below d_x it keeps the driver's sweep off the follower's joint, so the "
    "support reaches it (3R: the ball post)",
)
@click.option(
    "--gamma0-deg",
    default=None,
    type=float,
    help="γ0 of the closure constraint (Eq. 29–30), degrees (default 10, the paper's). "
    "1R/1R1T: every contact normal's tangential part is at least sin γ0, so it pushes at "
    "≥ γ0 from the hinge's plane; above the friction angle atan μ (16.7° at μ = 0.3) it "
    "cannot wedge (docs/synthesis.md, 'Friction lock'). 3R: n within γ0 of perpendicular to p",
)
@click.option(
    "--loop-length",
    default=None,
    help="c2 length range in paper units as 'min,max' (default 4π,6π; --carve-aware: "
    "π/2,π); e.g. '3.14,12.57'",
)
@click.option(
    "--band-height",
    default=None,
    type=float,
    help="height of each pair's z band in paper units (default 2.4 for 1R/1R1T, 0.45 for "
    "3R); 1R/1R1T normals push through the contact's vertical motion, so taller bands "
    "leave room for longer torque arms",
)
@click.option(
    "--max-crest-buried",
    default=None,
    type=float,
    help="--carve-aware: drop a candidate loop whose own ridge buries more than this "
    "fraction of its crest samples (0: none; the geometry check wants every c2 on the "
    "printed follower); default 1 (keep all, the buried contacts count lost)",
)
@click.option(
    "--reach-aware",
    is_flag=True,
    help="--carve-aware: count a contact only if the follower's sweep leaves a way from its "
    "band material to the hub (a pocket the sweep closes takes the band piece there off "
    "the printed driver; docs/synthesis.md, 'Reach')",
)
@click.option(
    "--polish-play",
    is_flag=True,
    help="--carve-aware: once a combination keeps carved closure, re-choose its pairs for "
    "the least play at the 0.2 mm clearance (relative to 1°, 3R 2°, and, 1R1T, 0.5 mm), "
    "never leaving closure (docs/synthesis.md, 'Play at the clearance')",
)
@click.option(
    "--play-samples",
    default=None,
    type=int,
    help="--polish-play: how many of the N samples, evenly spaced, the polish scores "
    "(default 90; N scores every one)",
)
@click.option("--quiet", is_flag=True, help="no progress output")
@click.option(
    "--progress", "force_progress", is_flag=True, help="progress even when not a terminal"
)
@click.option("--json", "as_json", is_flag=True, help="print the metrics as one JSON object")
def synth_command(
    motion_file: Path,
    out: Path,
    seed: int,
    restarts: int,
    samples: int,
    k_min: int | None,
    k_max: int | None,
    unit_mm: float,
    dx_mm: str | None,
    workers: int,
    pool_size: int | None,
    max_attempts: int | None,
    carve_aware: bool,
    arm_target_mm: float,
    arm_weight: float,
    arm_min_mm: float,
    radius_min_mm: float,
    c1_radius_max_mm: float,
    gamma0_deg: float | None,
    loop_length: str | None,
    band_height: float | None,
    max_crest_buried: float | None,
    polish_play: bool,
    play_samples: int | None,
    reach_aware: bool,
    quiet: bool,
    force_progress: bool,
    as_json: bool,
) -> None:
    """Synthesize K conjugate curve pairs in dynamic form closure for MOTION_FILE."""
    if samples < 36:
        raise InputError("--samples", None, "needs at least 36 samples")
    if unit_mm <= 0:
        raise InputError("--unit-mm", None, "must be positive")
    if restarts < 1:
        raise InputError("--restarts", None, "must be at least 1")
    motion = load_motion(motion_file)
    settings = SearchSettings(
        seed=seed,
        samples=samples,
        k_min=k_min,
        k_max=k_max,
        unit_mm=unit_mm,
        workers=workers or (os.cpu_count() or 1),
    )
    if carve_aware:
        settings = carve_aware_settings(settings)
    dx = _dx_values(dx_mm, unit_mm)
    if dx:
        settings = replace(settings, dx_values=dx)
    if pool_size:
        settings = replace(settings, pool_size=pool_size)
    if max_attempts:
        settings = replace(settings, max_attempts=max_attempts)
    if arm_min_mm < 0:
        raise InputError("--arm-min-mm", None, "must not be negative")
    if arm_min_mm:
        settings = replace(settings, candidate=replace(settings.candidate, arm_min_mm=arm_min_mm))
    if arm_target_mm < 0:
        raise InputError("--arm-target-mm", None, "must not be negative")
    if arm_weight <= 0:
        raise InputError("--arm-weight", None, "must be positive")
    if arm_target_mm:
        if motion.cls not in ("1R", "1R1T"):
            raise InputError("--arm-target-mm", None, f"1R and 1R1T only, not {motion.cls}")
        settings = replace(
            settings,
            candidate=replace(
                settings.candidate, arm_target_mm=arm_target_mm, arm_weight=arm_weight
            ),
        )
    if radius_min_mm < 0:
        raise InputError("--radius-min-mm", None, "must not be negative")
    if radius_min_mm:
        settings = replace(
            settings, candidate=replace(settings.candidate, radius_min_mm=radius_min_mm)
        )
    if c1_radius_max_mm < 0:
        raise InputError("--c1-radius-max-mm", None, "must not be negative")
    if c1_radius_max_mm:
        settings = replace(
            settings, candidate=replace(settings.candidate, c1_radius_max_mm=c1_radius_max_mm)
        )
    if gamma0_deg is not None:
        if not 0 < gamma0_deg < 85:
            raise InputError("--gamma0-deg", None, "must be between 0 and 85 degrees")
        settings = replace(
            settings, candidate=replace(settings.candidate, gamma0=math.radians(gamma0_deg))
        )
    if loop_length is not None:
        try:
            lo, hi = (float(v) for v in loop_length.split(","))
        except ValueError:
            raise InputError("--loop-length", None, "expected 'min,max' (paper units)") from None
        if not 0 < lo < hi:
            raise InputError("--loop-length", None, "needs 0 < min < max")
        settings = replace(
            settings, candidate=replace(settings.candidate, length_min=lo, length_max=hi)
        )
    if band_height is not None:
        if band_height <= 0:
            raise InputError("--band-height", None, "must be positive (paper units)")
        settings = replace(settings, band_height=band_height)
    if max_crest_buried is not None:
        if not 0.0 <= max_crest_buried <= 1.0:
            raise InputError("--max-crest-buried", None, "must be a fraction in [0, 1]")
        if not carve_aware:
            raise InputError("--max-crest-buried", None, "needs --carve-aware")
        settings = replace(settings, max_crest_buried=max_crest_buried)
    if polish_play:
        if not carve_aware:
            raise InputError("--polish-play", None, "needs --carve-aware")
        settings = replace(settings, polish_play=True)
    if reach_aware:
        if not carve_aware:
            raise InputError("--reach-aware", None, "needs --carve-aware")
        settings = replace(settings, reach_aware=True)
    if play_samples is not None:
        if not polish_play:
            raise InputError("--play-samples", None, "needs --polish-play")
        if not 8 <= play_samples <= samples:
            raise InputError("--play-samples", None, f"must be in [8, {samples}] (--samples)")
        settings = replace(settings, play_samples=play_samples)
    for name, k in (("--k-min", k_min), ("--k-max", k_max)):
        if k is not None and k < motion.dof + 1:
            raise InputError(
                name, None, f"must be at least N+1 = {motion.dof + 1} for class {motion.cls}"
            )
    if k_min is not None and k_max is not None and k_min > k_max:
        raise InputError("--k-min", None, f"{k_min} is larger than --k-max {k_max}")

    show = not quiet and (sys.stderr.isatty() or force_progress)
    t0 = time.monotonic()

    def progress(msg: str) -> None:
        if show:
            click.echo(f"[{time.monotonic() - t0:6.1f}s] {msg}", err=True)

    if restarts == 1:
        data = mechanism_dict(motion, synthesize(motion, settings, progress), settings)
    else:
        data = _restarted(motion, settings, restarts, progress)
    path = write_mechanism(out, data)
    write_plots(out, data)
    m = data["metrics"]
    if as_json:
        click.echo(
            json.dumps(
                {
                    "status": data["status"],
                    "reason": data["reason"],
                    **{k: v for k, v in m.items() if k != "search_log"},
                    "mechanism": str(path),
                }
            )
        )
    elif not quiet:
        from rich.console import Console
        from rich.table import Table

        table = Table(title=f"mpcmech synth — {motion.name}")
        for col in (
            "class",
            "K",
            "d_x (mm)",
            "E_valiTime",
            "E_maxDist",
            "max|n·T̂1|",
            "minutes",
            "status",
        ):
            table.add_column(col, justify="right")
        md = m["E_maxDist"]
        table.add_row(
            motion.cls,
            str(m["K"]),
            f"{m['d_x']:.1f}",
            f"{m['E_valiTime']:.3f}",
            "—" if md is None else f"{md:.3f}",
            f"{m['max_abs_n_dot_t1']:.4f}",
            f"{m['seconds'] / 60:.2f}",
            data["status"],
        )
        Console().print(table)
        carved = m.get("carved")
        if carved and carved["lost_fraction_any"] > 0.0:
            deepest = max(
                max(p["max_undercut_own_mm"], p["max_undercut_other_mm"]) for p in carved["pairs"]
            )
            buried = max(p.get("crest_buried_fraction", 0.0) for p in carved["pairs"])
            what = (
                "the follower's ridges sweep through designed driver contacts "
                f"(up to {deepest:.2f} mm)"
                if deepest > 0.0
                else "designed contacts are lost"
            )
            if buried > 0.0:
                what += f" and bury their own crests (up to {buried:.0%} of a pair's period)"
            click.echo(
                f"warning: {what}; with the contacts the printed parts keep, "
                f"E_valiTime = {carved['E_valiTime']:.3f}, "
                f"E_maxDist = {carved['E_maxDist']:.3f} (metrics.carved)",
                err=True,
            )
        reach = (carved or {}).get("reach")
        if reach and any(p["closed_in_fraction"] > 0.0 for p in reach["pairs"]):
            worst = max(p["closed_in_fraction"] for p in reach["pairs"])
            click.echo(
                "warning: the follower's sweep closes in the band material of some contacts "
                f"(up to {worst:.0%} of a pair's period; no link can reach them); without "
                f"them E_valiTime = {reach['E_valiTime']:.3f}, E_maxDist = "
                f"{reach['E_maxDist']:.3f} (metrics.carved.reach)",
                err=True,
            )
        lock = m.get("friction_lock")
        if lock and max(lock["inside_friction_cone_fraction"]) > 0.0:
            worst = max(lock["inside_friction_cone_fraction"])
            phi = lock["friction_angle_deg"]
            click.echo(
                f"warning: a contact pushes inside the friction cone ({phi:.1f}° "
                f"at μ {lock['friction']:g}) for up to {worst:.0%} of the period, least push "
                f"angle {min(lock['push_angle_deg']['min']):.1f}°: it can wedge under load "
                "(metrics.friction_lock; --gamma0-deg raises the bound)",
                err=True,
            )
        click.echo(f"wrote {path}")
    if data["status"] != "ok":
        raise CheckFailed(
            f"no mechanism met the targets: {data['reason']} (best one written to {path})"
        )
