"""`mpcmech geometry OUT` and `mpcmech check OUT` (DESIGN.md, "Command line")."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import click
import numpy as np

from mpcmech import jsonio
from mpcmech.errors import CheckFailed, InputError
from synth.geometry.link_routes import DEFAULT_BUDGET
from synth.mechanism_io import load_mechanism


def _out_dir(out: str) -> Path:
    p = Path(out)
    if not (p / "mechanism.json").is_file():
        raise InputError(str(p), "mechanism.json", "not found (run mpcmech synth first)")
    return p


def build_geometry(
    out: Path,
    clearance: float = 0.2,
    wall: float = 1.2,
    horn: str = "x-series",
    carve_poses: int = 360,
    samples: int = 360,
    preview: bool = True,
    quiet: bool = True,
    driver_connection: str = "auto",
    band_width: float = 7.6,
    band_chamfer: float = 0.0,
    balance: bool = False,
    drop_cut_off: bool = False,
    bent_links: bool = True,
    link_route_budget: int = DEFAULT_BUDGET,
    carve_play: float = 0.0,
    carve_play_core: float = 0.0,
    carve_play_connectors: bool = False,
) -> dict:
    """Build and write the parts of OUT/mechanism.json; returns timings and triangle counts."""
    from synth.geometry import export
    from synth.geometry.parts import GeometryParams, build_parts, pair_samples

    mech = load_mechanism(out)
    prm = GeometryParams(
        clearance_mm=clearance,
        wall_mm=wall,
        horn=horn,
        carve_poses=carve_poses,
        samples=samples,
        driver_connection=driver_connection,
        band_width_mm=band_width,
        band_chamfer_mm=band_chamfer,
        balance=balance,
        drop_cut_off=drop_cut_off,
        bent_links=bent_links,
        link_route_budget=link_route_budget,
        carve_play=carve_play,
        carve_play_core_mm=carve_play_core,
        carve_play_connectors=carve_play_connectors,
    )
    t0 = time.perf_counter()
    parts = build_parts(mech, prm)
    meshes, dropped, voids = {}, {}, {}
    for name in ("follower", "driver", "support"):
        man, n_shells = export.clean(getattr(parts, name))
        mesh, n_flat = export.drop_flat_shells(export.to_trimesh(man))
        meshes[name], voids[name] = export.fill_cavities(mesh)
        dropped[name] = n_shells + n_flat
    # the driver's surface must lie within clearance + 0.05 mm of c1 (the check's bound)
    c1 = np.concatenate([ps.c1 for ps in pair_samples(mech, samples)])
    meshes["driver"], shreds = export.drop_free_shreds(meshes["driver"], c1, clearance + 0.05)
    t1 = time.perf_counter()
    rel = export.write_parts(out, meshes, mech)
    if preview:
        export.preview(out / "parts" / "preview.png", meshes, mech)
    t2 = time.perf_counter()
    geometry = dict(parts.geometry)
    geometry["triangles"] = {k: len(m.faces) for k, m in meshes.items()}
    geometry["dropped_zero_volume_shells"] = dropped
    geometry["filled_cavities_mm3"] = voids
    geometry["driver_shreds_dropped_mm3"] = shreds
    geometry["timings_s"] = {**parts.timings, "build_s": t1 - t0, "export_s": t2 - t1}
    geometry["assembly"] = {
        "3mf": "parts/assembly.3mf" if (out / "parts" / "assembly.3mf").exists() else None,
        "glb": "parts/assembly.glb",
        "preview": "parts/preview.png" if preview else None,
    }
    tags = [{k: v for k, v in t.items() if k != "pad_mm"} for t in parts.tags]
    export.update_mechanism(
        out / "mechanism.json", {"parts": rel, "tags": tags, "geometry": geometry}
    )
    if not quiet:
        click.echo(
            f"wrote {out / 'parts'}: "
            + ", ".join(f"{k} {n} triangles" for k, n in geometry["triangles"].items())
            + f" in {t2 - t0:.1f} s",
            err=True,
        )
    return geometry


def check_parts(
    out: Path, min_wall: float = 1.2, angles: int = 360, wall_rays: int | None = None
) -> dict:
    """Run the checks, write OUT/check.json; raise CheckFailed (exit 3) naming the place."""
    from synth.geometry.checks import CheckSettings, run_checks

    mech = load_mechanism(out)
    if "parts" not in mech:
        raise InputError(str(out / "mechanism.json"), "parts", "missing (run mpcmech geometry)")
    for v in mech["parts"].values():
        if not (out / v).is_file():
            raise InputError(str(out / v), None, "part file not found")
    st = CheckSettings(min_wall_mm=min_wall, angles=angles, wall_rays=wall_rays)
    t0 = time.perf_counter()
    rep = run_checks(out, mech, st)
    report = {
        "pass": not rep.failures,
        "results": rep.results,
        "failures": [f.__dict__ for f in rep.failures],
        "timings_s": {**rep.timings, "total_s": time.perf_counter() - t0},
        "settings": dataclasses.asdict(st),
    }
    tmp = out / "check.json.tmp"
    tmp.write_text(jsonio.dumps(report, indent=1))
    tmp.replace(out / "check.json")
    if rep.failures:
        raise CheckFailed(rep.first_line())
    return report


def passed_summary(report: dict) -> str:
    """The numbers a passing check rests on, in one line: least wall per part (and the
    sharp edges' rays set aside), the worst interference, the contact gaps, the printed
    closure and the printed play."""
    res = report.get("results", {})
    walls = res.get("wall", {})
    edge_rays = sum((w.get("edges") or {}).get("rays", 0) for w in walls.values())
    parts = []
    if walls:
        parts.append(
            "walls ≥ "
            + " / ".join(f"{w['min_mm']:.2f}" for w in walls.values())
            + f" mm ({' / '.join(walls)}; {edge_rays} rays at sharp edges set aside)"
        )
    inter = res.get("interference") or {}
    vols = [v for k, v in inter.items() if k.endswith("_max_mm3") and v is not None]
    if vols:
        parts.append(f"interference ≤ {max(vols):.3f} mm³ at {inter.get('angles')} angles")
    gap = res.get("contact_gap") or {}
    if gap.get("min_mm") is not None and gap.get("max_finite_mm") is not None:
        parts.append(f"contact gaps {gap['min_mm']:.3f}–{gap['max_finite_mm']:.3f} mm")
    pc = (res.get("printed_closure") or {}).get("E_valiTime")
    if pc is not None:
        parts.append(f"printed closure {pc:.3f}")
    rot = (res.get("printed_play") or {}).get("rotation_deg") or {}
    if rot.get("max") is not None:
        parts.append(f"printed play max {rot['max']:.1f}° (information)")
    return "; ".join(parts)


@click.command("geometry")
@click.argument("out", type=click.Path(file_okay=False))
@click.option(
    "--clearance",
    default=0.2,
    show_default=True,
    type=click.FloatRange(min=0.0),
    help="Gap carved between driver and follower (mm).",
)
@click.option(
    "--wall",
    default=1.2,
    show_default=True,
    type=click.FloatRange(min=0.1),
    help="Minimum wall thickness (mm).",
)
@click.option(
    "--horn",
    default="x-series",
    show_default=True,
    type=click.Choice(["x-series", "none"]),
    help="Servo horn interface preset.",
)
@click.option("--carve-poses", default=360, show_default=True, type=click.IntRange(min=36))
@click.option(
    "--driver-connection",
    default="auto",
    show_default=True,
    type=click.Choice(["auto", "spokes", "cup"]),
    help="How the driver's bands hold to the hub: radial spokes, or a cup over the "
    "follower whose wall carries the bands on arms; auto uses the cup where the swept "
    "follower cuts every spoke.",
)
@click.option(
    "--band-width",
    default=7.6,
    show_default=True,
    type=click.FloatRange(min=4.0),
    help="Width of the driver's bands across the contact (mm). Narrower bands leave the "
    "follower's sweep less to cut, hence fewer carved wedges (docs/geometry.md, 2026-12-21); the "
    "groove of the 2.8 mm ridge plus clearance must fit with a wall either side.",
)
@click.option(
    "--band-chamfer",
    default=0.0,
    show_default=True,
    type=click.FloatRange(min=0.0),
    help="Cut the two rims of each driver band's contact face at 45° by this much (mm). "
    "A 3R band's side faces face its pivot: a ridge meeting a rim there presses the "
    "follower into its ball joint, and no turn of the follower relieves it (docs/sim.md).",
)
@click.option(
    "--balance/--no-balance",
    default=False,
    show_default=True,
    help="1R/1R1T: move and thicken the follower's tag pad so that its centre of mass "
    "lies on the joint axis; 3R: add a counterweight (a ball on an arm from the socket, "
    "opposite the centre of mass) so that it lies on the pivot (gravity then has no "
    "moment about the joint in any orientation; mechanism.json geometry.balance reports "
    "it).",
)
@click.option(
    "--drop-cut-off/--keep-cut-off",
    default=False,
    show_default=True,
    help="Drop the driver's band pieces that the follower's sweep cuts off and no link "
    "joins back (printed, they would lie loose in its groove); their contacts count "
    "lost in `mpcmech check`, and geometry.reattached marks them dropped.",
)
@click.option(
    "--bent-links/--straight-links",
    default=True,
    show_default=True,
    help="Where no straight spoke or arm joins a band piece the follower's sweep cut off, "
    "search a bent link through the space the sweep leaves free (geometry.reattached "
    "reports it as routed).",
)
@click.option(
    "--link-route-budget",
    default=DEFAULT_BUDGET,
    show_default=True,
    type=click.IntRange(min=1000),
    help="--bent-links: 1.5 mm voxels each search may test (about 1 L per 300 000); "
    "geometry.reattached[...].routed.ended is 'budget' where a search stopped there.",
)
@click.option(
    "--carve-play",
    default=0.0,
    show_default=True,
    type=click.FloatRange(min=0.0),
    help="Carve the driver where no designed contact is near with the follower swept "
    "through this multiple of its first-order play as well (0: its target poses only), "
    "so that the printed follower, moving inside its play, meets the driver only at the "
    "designed contacts; it also removes contacts that hold it, so the play can grow "
    "(docs/geometry.md, 'Carving through the play').",
)
@click.option(
    "--carve-play-core",
    default=0.0,
    show_default=True,
    type=click.FloatRange(min=0.0),
    help="With --carve-play: the play carve cuts only the driver's bands outside their "
    "middle, ± this across the contact face (mm): their rims and side faces. The cores, "
    "links, hub and cup keep the target carve, so it cannot cut a band through or off "
    "its links (0: it carves everywhere).",
)
@click.option(
    "--carve-play-connectors/--no-carve-play-connectors",
    default=False,
    show_default=True,
    help="With --carve-play: sweep the follower's connectors through the whole play even "
    "near contacts that hold it. Where a connector cuts a band through, the cut ends lie "
    "in its way as soon as it moves; this cuts them back, with the contacts on them "
    "(experimental; docs/geometry.md, 'Connector crossings').",
)
@click.option(
    "--check/--no-check",
    "do_check",
    default=False,
    help="Run `mpcmech check` afterwards (exit 3 if it fails).",
)
@click.option("--quiet", is_flag=True)
def geometry_command(
    out: str,
    clearance: float,
    wall: float,
    horn: str,
    carve_poses: int,
    driver_connection: str,
    band_width: float,
    band_chamfer: float,
    balance: bool,
    drop_cut_off: bool,
    bent_links: bool,
    link_route_budget: int,
    carve_play: float,
    carve_play_core: float,
    carve_play_connectors: bool,
    do_check: bool,
    quiet: bool,
) -> None:
    """Build printable parts for OUT/mechanism.json into OUT/parts/."""
    # options of the play carve do nothing without it: say so rather than ignore them
    if carve_play == 0 and carve_play_core > 0:
        raise InputError("--carve-play-core", None, "needs --carve-play > 0")
    if carve_play == 0 and carve_play_connectors:
        raise InputError("--carve-play-connectors", None, "needs --carve-play > 0")
    p = _out_dir(out)
    build_geometry(
        p,
        clearance,
        wall,
        horn,
        carve_poses,
        quiet=quiet,
        driver_connection=driver_connection,
        band_width=band_width,
        band_chamfer=band_chamfer,
        balance=balance,
        drop_cut_off=drop_cut_off,
        bent_links=bent_links,
        link_route_budget=link_route_budget,
        carve_play=carve_play,
        carve_play_core=carve_play_core,
        carve_play_connectors=carve_play_connectors,
    )
    if do_check:
        rep = check_parts(p, wall)
        if not quiet:
            click.echo(f"check passed: {passed_summary(rep)}", err=True)


@click.command("check")
@click.argument("out", type=click.Path(file_okay=False))
@click.option("--wall", default=1.2, show_default=True, type=click.FloatRange(min=0.0))
@click.option("--angles", default=360, show_default=True, type=click.IntRange(min=36))
@click.option(
    "--wall-rays",
    default=None,
    type=click.IntRange(min=100),
    help="Surface points whose wall is measured, per part [default: 0.5 per mm² of the "
    "part's surface, at least 4000]. A random sample: a thin place covering a fraction f "
    "of the surface is missed with probability exp(-N f).",
)
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout.")
def check_command(out: str, wall: float, angles: int, wall_rays: int | None, as_json: bool) -> None:
    """Check OUT/parts: integrity, walls, interference, contact gaps, curves → OUT/check.json."""
    p = _out_dir(out)
    try:
        rep = check_parts(p, wall, angles, wall_rays)
    except CheckFailed:
        if as_json:
            click.echo((p / "check.json").read_text())
        raise
    if as_json:
        click.echo(jsonio.dumps(rep))
    else:
        click.echo(f"check passed: {passed_summary(rep)}", err=True)
