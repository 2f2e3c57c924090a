"""`mpcmech sim OUT`: MuJoCo physics check of a mechanism, report in OUT/sim/."""

from __future__ import annotations

import math
import os
import sys
import time
from pathlib import Path
from typing import Any

import click

from mpcmech import jsonio
from mpcmech.errors import CheckFailed, InputError
from synth.friction import DEFAULT_FRICTION

DEFAULT_GRAVITIES: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, -9.81),  # upright
    (9.81, 0.0, 0.0),  # on its side, along the line of centres
    (0.0, 0.0, 9.81),  # upside down
)
# A 1R follower's hinge is on +z: gravity along ±z loads only the hinge, so upright and
# upside down are the same run (measured 2026-12-21 on a carve-aware 1R: the same errors
# to every digit). Its third direction is on its other side, across the line of centres.
DEFAULT_GRAVITIES_1R: tuple[tuple[float, float, float], ...] = (
    (0.0, 0.0, -9.81),  # upright
    (9.81, 0.0, 0.0),  # on its side, along the line of centres
    (0.0, 9.81, 0.0),  # on its other side, across the line of centres
)


def default_gravities(cls: str) -> list[tuple[float, float, float]]:
    """Three gravity directions in W (m/s²) that load the follower differently."""
    return list(DEFAULT_GRAVITIES_1R if cls == "1R" else DEFAULT_GRAVITIES)


GEOMETRY_TOL_MM = 0.05  # collision geometry vs the parts, near the contacts
# more of the printed driver than this off the servo's body: the one-body model is not
# the print (a shred of a few mm³ the carve leaves does not change the motion)
UNDRIVEN_LIMIT = 0.01
# printed-follower model: more of the printed driver near the follower than this with no
# piece in the model (the fit leaves out carve slivers thinner than its tolerance)
MISSING_LIMIT = 0.01
# auto: capsule runs whose orientation error goes this far beyond the printed parts' own
# play (check.json printed_play, a lower bound) are run again with the printed follower.
# Measured on the carve-aware K = 9 1R1T (2026-12-23): the capsule runs went 0.32° (-z)
# and 0.43° (+x) beyond it, the printed-follower runs of the same parts 0.044° and 0.
BEYOND_PLAY_LIMIT_DEG = 0.1


def _gravity(spec: str) -> tuple[float, float, float]:
    try:
        g = tuple(float(x) for x in spec.split(","))
    except ValueError:
        g = ()
    if len(g) != 3 or not all(math.isfinite(x) for x in g):
        raise InputError("--gravity", None, f"expected x,y,z in m/s², got {spec!r}")
    return g  # type: ignore[return-value]


def _friction_lock(mech: dict[str, Any], mu: float) -> dict[str, Any]:
    """synth.friction.lock_summary of the designed contacts at 360 samples, at μ."""
    import numpy as np

    from synth.friction import lock_summary
    from synth.mechanism_io import pair_samples

    ps = pair_samples(mech, 360)
    return lock_summary(mech["class"], np.stack([s.p for s in ps]), np.stack([s.n for s in ps]), mu)


@click.command("sim")
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--periods", type=click.IntRange(min=1), default=5, show_default=True)
@click.option("--rpm", type=click.FloatRange(min=0.1, max=46.0), default=10.0, show_default=True)
@click.option(
    "--gravity",
    "gravity",
    multiple=True,
    metavar="X,Y,Z",
    help="gravity in W, m/s² (repeatable; default: three directions -z, +x, +z; "
    "1R: -z, +x, +y, since ±z only load its hinge)",
)
@click.option(
    "--friction",
    type=click.FloatRange(min=0.0),
    default=DEFAULT_FRICTION,
    show_default=True,
    help="Coulomb friction μ between driver and follower",
)
@click.option(
    "--density",
    type=click.FloatRange(min=1.0, max=20000.0),
    default=1240.0,
    show_default=True,
    help="the printed parts' density, kg/m³ (solid PLA; lower for a sparse infill); the "
    "moving parts' mass and inertia come from parts/*.stl at it",
)
@click.option(
    "--clearance",
    type=click.FloatRange(min=0.0),
    default=None,
    help="groove clearance, mm (default: mechanism.json geometry, else 0.2)",
)
@click.option(
    "--designed",
    is_flag=True,
    help="use the designed contact surfaces, not the driver carved by the ridge",
)
@click.option(
    "--follower-model",
    type=click.Choice(["auto", "capsules", "printed"]),
    default="auto",
    show_default=True,
    help="the follower's contact geometry: capsules on the ridges' crests (fast), or the "
    "whole printed follower where the driver comes near (convex pieces of "
    "parts/follower.stl; faithful where the follower strays from its target, 3-8x slower); "
    "auto: capsules, and the runs again with the printed follower if the printed parts at "
    "the capsule model's poses overlap",
)
@click.option(
    "--printed-follower",
    is_flag=True,
    help="the same as --follower-model printed",
)
@click.option(
    "--min-feature",
    type=click.FloatRange(min=0.0, max=1.0),
    default=0.0,
    show_default=True,
    help="mm: the printed driver's faces with less material than this behind them get no "
    "contact piece (the carve's blades and needles, which a print does not keep as "
    "modelled; docs/sim.md); 0: every face the follower comes near",
)
@click.option(
    "--workers",
    type=click.IntRange(min=1, max=64),
    default=2,
    show_default=True,
    help="gravity directions run at once (forked processes sharing the built model; each"
    " run's real-time factor is still that of one core)",
)
@click.option("--viewer", is_flag=True, help="open MuJoCo's passive viewer (needs a display)")
@click.option("--quiet", is_flag=True, help="no progress output")
@click.option("--json", "as_json", is_flag=True, help="print summary.json as one line")
def sim_command(
    out: Path,
    periods: int,
    rpm: float,
    gravity: tuple[str, ...],
    friction: float,
    density: float,
    clearance: float | None,
    designed: bool,
    follower_model: str,
    printed_follower: bool,
    min_feature: float,
    workers: int,
    viewer: bool,
    quiet: bool,
    as_json: bool,
) -> None:
    """Simulate OUT/mechanism.json in MuJoCo and compare with the target motion."""
    from dataclasses import replace

    from sim.collision import clearance_backlash, ridge_params, summary_dict
    from sim.model import PhysicsParams, build_model, model_summary
    from sim.print_overlap import OVERLAP_LIMIT_MM3, print_overlap, printed_parts
    from sim.report import (
        against_printed_play,
        check_results,
        summary,
        undriven_driver,
        write_plots,
        write_summary,
    )
    from sim.run import RunSettings, parallel_runs, run_checks
    from synth.mechanism_io import load_mechanism

    mech = load_mechanism(out)
    gravities = [_gravity(g) for g in gravity] or default_gravities(mech["class"])
    show = not quiet and sys.stderr.isatty()

    def say(msg: str) -> None:
        if show:
            click.echo(msg, err=True)

    if printed_follower:
        follower_model = "printed"
    params = ridge_params(mech, clearance)
    physics = replace(PhysicsParams(), friction=friction, density_kg_m3=density)
    settings = RunSettings(periods=periods, rpm=rpm)
    sim_dir = out / "sim"
    sim_dir.mkdir(parents=True, exist_ok=True)

    def simulate(
        follower_pieces: bool, stop_if_left: bool = False
    ) -> tuple[Any, list[dict[str, Any]], Any]:
        """Build the model, run every gravity, pose the printed parts at the runs' poses.
        With `stop_if_left`, the printed parts are posed after each run, and the runs stop
        at the first that leaves the print (auto: its model is about to be replaced)."""
        say(
            "building the collision geometry and MJCF"
            + (" (the printed follower) …" if follower_pieces else " …")
        )
        built = build_model(
            mech,
            out,
            params=params,
            physics=physics,
            carve=not designed,
            follower_pieces=follower_pieces,
            driver_min_feature_mm=min_feature,
        )
        source = (
            "pieces of the printed driver (parts/driver.stl)"
            if built.geometry.driver_patches is not None
            else "tiles on the designed contact curves"
        )
        say(f"model: {built.model.ngeom} geoms ({source}), built in {built.build_seconds:.1f} s")
        say(
            "moving parts: "
            + ", ".join(
                f"{k} {1e3 * b.mass_kg:.1f} g ({b.source})" for k, b in built.inertials.items()
            )
        )
        runs: list[dict[str, Any]] = []
        per_run: list[dict[str, Any] | None] = []
        # the soft contacts may explain an overlap up to the clearance deep (print_overlap)
        overlap_args = {
            "parts": printed,
            "built": built,
            "soft_depth_limit_mm": params.clearance_mm,
        }
        marks = [0.0] * len(gravities)
        together = parallel_runs(len(gravities), workers) > 1

        def progress(i: int, frac: float) -> None:
            # runs in parallel print a line at each tenth; one run redraws its line
            step = 0.1 if together else 0.05
            if show and frac - marks[i] >= step:
                marks[i] = frac
                g = gravities[i]
                if together:
                    click.echo(f"  g={g}: {100 * frac:5.1f} %", err=True)
                else:
                    click.echo(f"\r  g={g}: {100 * frac:5.1f} %", err=True, nl=False)

        results = run_checks(built, gravities, settings, progress, workers=workers)
        for r in results:
            g = tuple(r["gravity"])
            if show and not together:
                click.echo("", err=True)
            say(
                f"  g={g}: {'pass' if r['pass'] else 'FAIL'}, max orientation error"
                f" {r['max_orientation_error_deg']:.3f}°, translation"
                f" {r['max_translation_error_mm']:.3f} mm, RTF {r['real_time_factor']:.2f}"
            )
            runs.append(r)
            if stop_if_left:
                one = print_overlap(mech, out, [r], **overlap_args)
                per_run.append(one)
                why = not_the_print(one, against_printed_play(checked, [r]))
                if len(runs) < len(gravities) and why:
                    say(f"  this run {why}: no more capsule runs")
                    results.close()
                    break
        if per_run and all(o is not None for o in per_run):
            overlap = {**per_run[0], "runs": [x for o in per_run for x in o["runs"]]}
        else:
            overlap = print_overlap(mech, out, runs, **overlap_args)
        for r in (overlap or {}).get("runs", []):
            say(
                f"  g={tuple(r['gravity'])}: the printed parts at the simulated poses overlap by"
                f" at most {r['max_mm3']:.3f} mm³ (limit {OVERLAP_LIMIT_MM3} mm³;"
                f" {r['samples_crossing']} of {r['samples']} samples cross,"
                f" {r['volumes_computed']} measured); the model's contacts penetrate up to"
                f" {r['max_contact_penetration_mm'] or 0:.3f} mm"
                + (
                    f", and explain the overlap at {r['over_limit_by_soft_contacts']} samples"
                    f" over the limit (up to {r['soft_contact_max_depth_mm']:.3f} mm deep)"
                    if r["over_limit_by_soft_contacts"]
                    else ""
                )
            )
        return built, runs, overlap

    auto = follower_model == "auto" and not designed
    printed = printed_parts(mech, out)  # loaded once for every run's overlap
    checked = check_results(out / "check.json")
    built, runs, overlap = simulate(follower_model == "printed", stop_if_left=auto)
    capsule_runs = None
    # (--designed models the design's surfaces, not the print: nothing to switch to)
    vs_play = against_printed_play(checked, runs)
    reason = not_the_print(overlap, vs_play)
    if auto and reason:
        # What the capsule runs show is not the print's: either the capsules let the
        # follower into material the print has, or they let it turn farther than the
        # print's own play (the capsules are the crests alone; the printed follower's
        # flanks and plates stop it sooner). The printed follower's pieces are what the
        # print has; run again with them and report those runs (the capsule runs are kept
        # in the summary).
        capsule_runs = {
            "reason": reason,
            "print_overlap": overlap,
            "printed_play": vs_play,
            "runs": [
                {k: r[k] for k in ("gravity", "pass", "max_orientation_error_deg", "failures")}
                for r in runs
            ],
        }
        say(f"the capsule runs {reason}: again with the printed follower")
        built, runs, overlap = simulate(True)
    used_printed = built.geometry.follower_patches is not None
    (sim_dir / "mechanism.xml").write_text(built.xml)
    if viewer:
        _view(built, gravities[0], settings, say)
    geo_info = summary_dict(built.geometry)
    geo_fail = []
    undriven = None if designed else undriven_driver(checked)
    if undriven and undriven["not_driven_fraction"] > UNDRIVEN_LIMIT:
        geo_fail.append(
            f"print: the printed driver is in {undriven['bodies']} bodies and the servo's"
            f" flange is on one of {undriven['driven_mm3']:.0f} mm³;"
            f" {undriven['not_driven_mm3']:.0f} mm³"
            f" ({100 * undriven['not_driven_fraction']:.0f} %) is not connected to it"
            " (check.json integrity), but the model turns the whole part: the run is not"
            " the print's"
        )
    err = built.geometry.errors
    phantom = err.get("phantom_at_targets")
    if phantom and phantom["max_depth_mm"] > GEOMETRY_TOL_MM:
        geo_fail.append(
            "collision geometry: at the target poses, where the printed parts keep their"
            f" clearance, the model's parts overlap by {phantom['max_depth_mm']:.3f} mm at"
            f" driver angle {phantom['at_driver_angle_deg']:.1f}° ({phantom['angles_penetrating']}"
            f" of {phantom['angles']} angles; limit {GEOMETRY_TOL_MM} mm)"
        )
    missing = err.get("missing_at_targets")
    if missing and missing["fraction_uncovered"] > MISSING_LIMIT:
        geo_fail.append(
            "collision geometry: at the target poses the printed follower comes within"
            f" {missing['reach_mm']} mm of printed driver surface the model has no piece for"
            f" ({missing['uncovered']} of {missing['near']} samples, first at"
            f" {missing['first_uncovered_mm']} mm, driver angle"
            f" {missing['first_uncovered_at_driver_angle_deg']:.0f}°; limit"
            f" {100 * MISSING_LIMIT:.0f} %)"
        )
    tiles = err.get("tiles_centerline", {})
    if tiles.get("p95_abs_mm", 0.0) > GEOMETRY_TOL_MM or tiles.get("max_phantom_mm", 0) > (
        GEOMETRY_TOL_MM
    ):
        geo_fail.append(
            "collision geometry: driver tiles deviate from the carved groove near the contact"
            f" curves by p95 {tiles['p95_abs_mm']:.3f} mm, phantom up to"
            f" {tiles['max_phantom_mm']:.3f} mm (limit {GEOMETRY_TOL_MM} mm)"
        )
    carve = err.get("carve")
    if carve and carve["tiles_lowered_over_0.05mm"]:
        geo_fail.append(
            f"design: {carve['tiles_lowered_over_0.05mm']} of {carve['tiles']} contact tiles are"
            f" undercut by the follower ridge at other poses (up to {carve['max_lowered_mm']:.2f}"
            f" mm, worst at driver angle {carve['worst_driver_angle_deg']:.1f}°, pair"
            f" {carve['worst_pair']}): the printed driver has no material at those designed"
            " contact points"
        )
    synth_carved = mech["metrics"].get("carved")
    if synth_carved and synth_carved["E_valiTime"] < 1.0:
        # Informative, not a criterion here: the physics decides pass or fail.
        say(
            "note: with only the contacts the carve leaves (synthesis metrics.carved), form"
            f" closure holds for {100 * synth_carved['E_valiTime']:.1f} % of the period"
        )
    for r in (overlap or {}).get("runs", []):
        if r["first_over_limit_at_driver_angle_deg"] is not None:
            geo_fail.append(
                "collision model: from driver angle"
                f" {r['first_over_limit_at_driver_angle_deg']:.1f}° the printed follower at its"
                f" simulated pose overlaps the printed driver ({r['first_over_limit_mm3']:.2f}"
                f" mm³ there, {r['first_over_limit_beyond_contacts_mm3']:.2f} mm³ of it where"
                " the model's contacts are not as deep, near"
                f" {tuple(r['first_over_limit_location_mm'])} mm; up to"
                f" {r['max_mm3']:.2f} mm³ at {r['max_at_driver_angle_deg']:.1f}°;"
                f" g={tuple(r['gravity'])}, limit {OVERLAP_LIMIT_MM3} mm³): the model lets the"
                " follower into material the print has, so the run is not the print's beyond"
                " that angle"
                + ("" if used_printed else " (--follower-model printed models the whole follower)")
            )
    # the capsule runs' comparison stands unless the printed follower ran again
    vs_print = vs_play if capsule_runs is None else against_printed_play(checked, runs)
    for r in (vs_print or {}).get("runs", []):
        say(
            f"  g={tuple(r['gravity'])}: error within the printed parts' own play"
            f" (check.json printed_play) at {100 * r['fraction_within_printed_play']:.1f} % of"
            f" the samples, at most {r['max_beyond_printed_play_deg']:.2f}° beyond it"
        )
    data = summary(
        runs,
        model_summary(built),
        geo_info,
        {
            "geometry_failures": geo_fail,
            "mechanism": str((out / "mechanism.json").resolve()),
            "contact_model": (
                "designed"
                if designed
                else "printed part"
                if built.geometry.driver_patches is not None
                else "carved"
            ),
            "synthesis_carved_closure": (
                {k: synth_carved[k] for k in ("E_valiTime", "E_maxDist", "lost_fraction_any")}
                if synth_carved
                else None
            ),
            "clearance_backlash": clearance_backlash(mech, params.clearance_mm),
            # can a designed contact wedge at this run's friction (synth.friction)?
            "friction_lock": _friction_lock(mech, physics.friction),
            "printed_play": vs_print,
            "print_overlap": overlap,
            "printed_driver_bodies": undriven,
            "follower_model": {
                "asked": follower_model,
                "used": "printed follower" if used_printed else "capsules",
                # auto: the capsule runs it replaced, and why
                "capsule_runs_replaced": capsule_runs,
            },
            "date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        },
    )
    write_plots(sim_dir, mech["class"], runs, built.servo.stall_torque_nm)
    write_summary(sim_dir, data)
    if as_json:
        click.echo(jsonio.dumps(data))
    elif not quiet:
        click.echo(
            f"sim: {'pass' if data['pass'] else 'FAIL'}; max orientation error"
            f" {data['max_orientation_error_deg']:.3f}°, RTF {data['real_time_factor']:.2f};"
            f" report in {sim_dir}"
        )
    if not data["pass"]:
        raise CheckFailed("sim: " + data["failures"][0])


def left_the_print(overlap: dict[str, Any] | None) -> bool:
    """Whether a `sim.print_overlap` result has a run whose printed parts, posed where the
    model put them, overlap over the limit at some driver angle."""
    return any(
        r.get("first_over_limit_at_driver_angle_deg") is not None
        for r in (overlap or {}).get("runs", [])
    )


def not_the_print(overlap: dict[str, Any] | None, vs_play: dict[str, Any] | None) -> str | None:
    """Why runs of the capsule model are not the print's, or None: the printed parts posed
    where the model put the follower overlap over the limit (`left_the_print`), or the
    orientation error goes more than `BEYOND_PLAY_LIMIT_DEG` beyond the printed parts' own
    play at the same driver angle (`sim.report.against_printed_play`)."""
    if left_the_print(overlap):
        return "left the printed parts"
    worst = max(
        (r["max_beyond_printed_play_deg"] for r in (vs_play or {}).get("runs", [])), default=0.0
    )
    if worst > BEYOND_PLAY_LIMIT_DEG:
        return (
            f"went {worst:.2f}° beyond the printed parts' own play (limit"
            f" {BEYOND_PLAY_LIMIT_DEG}°, check.json printed_play)"
        )
    return None


def _view(built, gravity, settings, say) -> None:
    """Passive viewer: replays the constant-speed drive in real time until closed."""
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        say("--viewer: no display, skipped")
        return
    import mujoco.viewer

    from sim.run import Plant

    plant = Plant(built, gravity)
    omega = settings.rpm * 2 * math.pi / 60
    with mujoco.viewer.launch_passive(plant.model, plant.data) as v:
        while v.is_running():
            t0 = time.perf_counter()
            plant.set_goal(omega * plant.time_s)
            plant.step(int(0.01 / plant.timestep_s))
            v.sync()
            time.sleep(max(0.0, 0.01 - (time.perf_counter() - t0)))
