"""`mpcmech check`: printability and kinematic checks of the parts (each a number).

The parts are read back from the files `mpcmech geometry` wrote (what a user would print),
not from memory, so a tampered or stale part is judged as it is.
"""

from __future__ import annotations

import time
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import fcl
import manifold3d as m3
import numpy as np
import trimesh

from synth.closure import projected_normals
from synth.geometry.forking import fork_context
from synth.geometry.mesh_queries import bvh_model, manifold_of
from synth.geometry.printed_play import PlaySettings, printed_play
from synth.mechanism_io import driver_poses, follower_poses, pair_samples, relative_poses
from synth.play import clearance_play
from synth.reach import reach_closure
from synth.undercut import closure_of_alive, crests_buried, stored_or_carved_closure


@dataclass
class CheckSettings:
    """Thresholds (mm, mm³, degrees) and sampling of the checks."""

    min_wall_mm: float = 1.2
    max_interference_mm3: float = 0.5
    gap_tolerance_mm: float = 0.05  # gap ≤ clearance + this; c1/c2 surface tolerances too
    min_gap_mm: float = 0.05  # below this the printed parts fuse at the contact
    normal_tolerance_deg: float = 5.0
    closure_epsilon: float = 0.02  # dynamic form closure margin ε (synthesis's)
    angles: int = 360
    # wall rays per part: this many (`--wall-rays`), or None: `wall_rays_per_mm2` of the
    # part's surface, at least `wall_rays_min`. A random sample: a thin place of area a on
    # a surface A is missed with probability exp(-N a / A), so a fixed 4000 on the 71 000
    # mm² driver of the 1R passed its band-edge wedges by chance (seed 0: none of 4000
    # rays under 1.2 mm; seeds 1, 2 and 40 000 rays: found, 2026-12-22)
    wall_rays: int | None = None
    wall_rays_per_mm2: float = 0.5
    wall_rays_min: int = 4000
    normal_radius_mm: float = 0.2  # wall rays follow the surface normal averaged this far
    # a thin ray leaving through a face this steep to it is an edge's tip, not a wall, unless
    # the part is thin all round it (`edge_tips`): at 45° the tip thinner than the wall is
    # at most one wall long
    edge_min_deg: float = 45.0
    tile_mm: float = 12.0  # interference: parts cut into boxes this size (bounding-box prefilter)
    play: PlaySettings = field(default_factory=PlaySettings)  # printed play (information)


@dataclass
class Failure:
    check: str
    part: str
    angle_deg: float | None
    location: list[float] | None
    message: str


@dataclass
class Report:
    results: dict[str, Any] = field(default_factory=dict)
    failures: list[Failure] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)

    def fail(self, check: str, part: str, angle: float | None, loc: Any, msg: str) -> None:
        loc_l = None if loc is None else [round(float(x), 3) for x in loc]
        self.failures.append(Failure(check, part, angle, loc_l, msg))

    def first_line(self) -> str:
        f = self.failures[0]
        where = f"{f.part}"
        if f.angle_deg is not None:
            where += f", driver angle {f.angle_deg:.1f}°"
        if f.location is not None:
            where += f", at {tuple(f.location)} mm"
        more = f" (+{len(self.failures) - 1} more failures)" if len(self.failures) > 1 else ""
        return f"check {f.check} failed: {f.message} ({where}){more}"


# The follower's normal at a crest sample: the least-squares plane through the surface
# points that rays along n2 meet on a ring this far around c2 (in the plane of t2 and
# t2 × n2). A single ray's face normal is not the surface's: the sample is a mesh vertex,
# and the 0.01 mm size offset between neighbouring pieces (see plan_follower) leaves
# steps up to 0.01 mm high whose facets stand ~70° off (the carve-aware 1R of the tests,
# 2026-12-18: 67.7° at 3 of 180 samples from two rays 0.04 mm either side along t2). On a
# 0.2 mm ring such a step tilts the plane by < 2° (on a 0.08 mm ring by up to 4.3°); the
# crest's own curvature is symmetric about c2, and a fold or a covering piece, which moves
# some of the ring's hits by more, still shows.
_NORMAL_RING_MM = 0.2
_NORMAL_RAYS = 8


def _crest_normal_error(mfol: m3.Manifold, c2: np.ndarray, n2: np.ndarray, t2: np.ndarray) -> float:
    """Angle (degrees) between the follower surface's normal at c2 (`_NORMAL_RING_MM`
    plane fit) and −n2; 180 where fewer than 3 rays meet the follower."""
    b2 = np.cross(t2, n2)
    b2 /= max(float(np.linalg.norm(b2)), 1e-12)
    t = t2 / max(float(np.linalg.norm(t2)), 1e-12)
    pts = []
    for phi in 2.0 * np.pi * np.arange(_NORMAL_RAYS) / _NORMAL_RAYS:
        o = c2 + _NORMAL_RING_MM * (np.cos(phi) * t + np.sin(phi) * b2)
        hits = mfol.ray_cast(tuple(o - n2), tuple(o + n2))
        if hits:
            pts.append(o - n2 + 2.0 * hits[0].distance * n2)
    if len(pts) < 3:
        return 180.0
    q = np.asarray(pts) - np.mean(pts, axis=0)
    nrm = np.linalg.svd(q)[2][-1]  # the plane's normal, sign free
    cosang = abs(float(np.dot(nrm, n2))) / max(float(np.linalg.norm(n2)), 1e-12)
    return float(np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))))


def _transform(man: m3.Manifold, mat: np.ndarray) -> m3.Manifold:
    return man.transform(np.asarray(mat, float)[:3, :4])


def driven_body(bodies: list[trimesh.Trimesh], driven_at: np.ndarray) -> int:
    """Index of the body the servo drives: the one holding `driven_at` (a point in the
    driver's flange, part frame, mm), else the one nearest to it."""
    p = np.asarray(driven_at, float).reshape(1, 3)
    dist = [float(b.nearest.on_surface(p)[1][0]) for b in bodies]
    inside = [bool(b.contains(p)[0]) for b in bodies]
    return int(np.argmin([0.0 if c else d for c, d in zip(inside, dist, strict=True)]))


def _shells(mesh: trimesh.Trimesh) -> tuple[list[trimesh.Trimesh], list[float]]:
    """The mesh's connected shells and their signed volumes (mm³)."""
    with np.errstate(all="ignore"):  # zero-volume fragments: trimesh divides by 0
        shells = mesh.split(only_watertight=False)
        return shells, [float(p.volume) for p in shells]


def _bodies(mesh: trimesh.Trimesh) -> list[trimesh.Trimesh]:
    """The mesh's bodies: its shells wound outward (an inward one is a void's wall)."""
    shells, vols = _shells(mesh)
    return [p for p, v in zip(shells, vols, strict=True) if v >= 0]


def integrity(
    name: str,
    mesh: trimesh.Trimesh,
    rep: Report,
    why_apart: str = "",
    driven_at: np.ndarray | None = None,
) -> None:
    """Watertight, consistently wound, positive volume, one connected body. A shell wound
    inward (negative volume) is the wall of a closed void in a body, not a body: voids are
    counted and reported (`cavities`), and do not fail the check. `driven_at` (part frame,
    mm): a point in the material the servo drives (the driver's flange); with more than
    one body, the one nearest to it is the driven one, and what the others hold is
    reported as not driven (the carve can cut the hub itself: figure_eight_3r)."""
    shells, vols = _shells(mesh)
    split = [p for p, v in zip(shells, vols, strict=True) if v >= 0]
    bodies = len(split)
    r = {
        "watertight": bool(mesh.is_watertight),
        "winding_consistent": bool(mesh.is_winding_consistent),
        "volume_mm3": float(mesh.volume),
        "bodies": bodies,
        "cavities_mm3": [-v for v in vols if v < 0],
        "triangles": len(mesh.faces),
    }
    rep.results.setdefault("integrity", {})[name] = r
    c = mesh.bounds.mean(axis=0)
    if not r["watertight"]:
        rep.fail("integrity", name, None, c, "mesh is not watertight")
    if not r["winding_consistent"]:
        rep.fail("integrity", name, None, c, "faces are not consistently wound")
    if r["volume_mm3"] <= 0:
        rep.fail("integrity", name, None, c, f"volume {r['volume_mm3']:.3f} mm³ is not positive")
    if bodies != 1 and split:
        with np.errstate(all="ignore"):
            small = min(split, key=lambda p: abs(p.volume))
            where = small.bounds.mean(axis=0)
        driven = ""
        if driven_at is not None:
            i = driven_body(split, driven_at)
            v_driven = float(split[i].volume)
            v_rest = float(sum(b.volume for j, b in enumerate(split) if j != i))
            r["driven_body_mm3"] = v_driven
            r["not_driven_mm3"] = v_rest
            if v_rest > v_driven:
                where = split[i].bounds.mean(axis=0)
                driven = (
                    f"; the servo's flange is on a body of {v_driven:.3g} mm³ (here): the other"
                    f" {v_rest:.3g} mm³ of the part is not driven"
                )
        rep.fail(
            "integrity",
            name,
            None,
            where,
            f"{bodies} separate bodies (smallest {abs(small.volume):.3g} mm³"
            f"{'' if driven else ' here'}){driven}{why_apart}",
        )


def _contact_gaps(mdrv: m3.Manifold, c1: np.ndarray, n1: np.ndarray) -> np.ndarray:
    """Gap (mm) at each designed contact: from the crest (c1) along −n1 to the driver's
    surface, up to 3 mm (inf: no driver there; −1: the ray starts inside the driver)."""
    gaps = np.full(len(c1), np.inf)
    back = 1.0  # start inside the follower's crest, where no driver material should be
    for i in range(len(c1)):
        a = c1[i] + back * n1[i]
        b = c1[i] - 3.0 * n1[i]
        hits = mdrv.ray_cast(tuple(a), tuple(b))
        if hits:
            h = hits[0]
            entering = float(np.dot(np.asarray(h.normal), -n1[i])) < 0
            gaps[i] = h.distance * (back + 3.0) - back if entering else -back
    return gaps


# how the printed-closure message names a waived condition
_WAIVED = {
    "crest_on_surface": "without the crest-on-surface test",
    "crest_normal": "without the crest-normal test",
    "driver_at_clearance": "without the driver-gap test",
    "on_the_driven_body": "if the cut-off driver pieces were driven",
}


def _flange_point(geo: dict[str, Any]) -> np.ndarray | None:
    """`parts.flange_point` from what geometry recorded (`geometry.hub`, `geometry.horn`),
    or None for parts built before they were recorded."""
    from synth.geometry.parts import flange_point

    hub, horn = geo.get("hub"), geo.get("horn")
    if not hub or not horn or "flange_z_mm" not in hub:
        return None
    return flange_point(float(hub["flange_z_mm"]), horn)


def _why_apart(mech: dict[str, Any]) -> str:
    """What geometry knows about driver pieces left apart (`parts.reattach_pieces`)."""
    left = [
        r
        for r in (mech.get("geometry") or {}).get("reattached", [])
        if not r["joined"] and not r.get("dropped")
    ]
    if not left:
        return ""
    n = sum(r["contact_samples"] for r in left)
    cands = sum(r["candidates"] for r in left)
    swept = sum(r.get("cut_through_by_sweep", 0) for r in left)
    built = sum(len(r["tried"]) for r in left)
    return (
        f"; {len(left)} cut-off band piece(s) carry {n} contact samples and the follower's "
        f"sweep cuts the links to them ({cands} candidates: {swept} cut through by the "
        f"sampled sweep, {built} built and still apart; geometry.reattached)"
    )


def _why_post_blocked(mech: dict[str, Any]) -> str:
    """What geometry found about the 3R ball post and the swept driver
    (`parts.post_access`), for the support/driver interference message."""
    access = (mech.get("geometry") or {}).get("support", {}).get("post_access")
    if not access or not access["vertical_post_blocked"]:
        return ""
    z0, z1 = access["vertical_post_blocked_z_mm"]
    free = access["free_leaning_posts_deg"]
    why = f"; the driver sweeps across the ball post at z {z0:.1f} to {z1:.1f} mm"
    why += (
        f" ({len(free)} leaning posts clear)"
        if free
        else " and no straight post leaning up to 60° reaches the pivot"
    )
    if access.get("pivot_enclosed"):
        why += "; the swept driver encloses the pivot: no support of any shape reaches it"
    return why


def surface_normals(
    mesh: trimesh.Trimesh, points: np.ndarray, fi: np.ndarray, radius_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """Outward normals at surface `points` on faces `fi`, averaged over the faces that come
    within `radius_mm` of the point, each weighted by the area it can have inside that ball
    (at most its area, the disc π(r² − d²) its plane cuts from the ball, d its distance from
    the point, and a strip of its width across that disc), and their coherence
    |Σ w·n| / Σ w (1 on a smooth surface, near 0 across a thin fin, where the sides cancel).

    Faces are found by their distance, not by their vertices: a large facet passing the
    point with all its corners far away is the surface there (counted only by vertices, a
    booleans' 0.04 mm² step facet between two large ones was alone in its ball, coherence
    1, and its own normal, 90° off the surface, measured a 2.8 mm band as 0.26 mm)."""
    pts = np.asarray(points, dtype=float)
    lo, hi = pts - radius_mm, pts + radius_mm
    ids, counts = mesh.triangles_tree.intersection_v(lo, hi)
    owner = np.repeat(np.arange(len(pts)), np.asarray(counts, dtype=np.int64))
    ids = np.asarray(ids, dtype=np.int64)
    closest = trimesh.triangles.closest_point(mesh.triangles[ids], pts[owner])
    d2 = ((closest - pts[owner]) ** 2).sum(axis=1)
    near = d2 <= radius_mm**2
    owner, ids, d2 = owner[near], ids[near], d2[near]
    # a face's area inside the ball is at most the disc it cuts from its plane, and for a
    # sliver at most a strip of its width across that disc
    rho = np.sqrt(np.maximum(radius_mm**2 - d2, 0.0))
    area = mesh.area_faces[ids]
    longest = mesh.edges_unique_length[mesh.faces_unique_edges[ids]].max(axis=1)
    strip = 2.0 * rho * 2.0 * area / np.maximum(longest, 1e-12)
    w = np.maximum(np.minimum(np.minimum(area, np.pi * rho**2), strip), 1e-12)
    acc = np.zeros((len(pts), 3))
    np.add.at(acc, owner, mesh.face_normals[ids] * w[:, None])
    tot = np.bincount(owner, weights=w, minlength=len(pts))
    norm = np.linalg.norm(acc, axis=1)
    out = mesh.face_normals[fi].copy()
    ok = norm > 0
    out[ok] = acc[ok] / norm[ok, None]
    coherence = np.where(tot > 0, norm / np.maximum(tot, 1e-300), 0.0)
    return out, coherence


def _first_run(
    hits: list, direction: np.ndarray, length: float, inside: bool, merge_mm: float = 0.02
) -> tuple[float, float, np.ndarray] | None:
    """(start, end) in mm of the first material run along a ray, from its hits (entering
    where the hit normal faces the ray), and the outward normal where the run ends. Runs
    separated by less than `merge_mm` of air are one wall: booleans leave crevices of
    ~0.002 mm between fused pieces (a facet pair folded into the surface), which are no
    gap in a print."""
    runs: list[list] = [[0.0, np.inf, None]] if inside else []  # [start, end, exit normal]
    for h in hits:
        t = h.distance * length
        is_open = bool(runs) and np.isinf(runs[-1][1])
        if float(np.dot(h.normal, direction)) < 0:  # entering
            if runs and not is_open and t - runs[-1][1] < merge_mm:
                runs[-1][1] = np.inf  # reopen: the gap was a crevice
            elif not is_open:
                runs.append([t, np.inf, None])
        elif is_open:
            runs[-1][1] = t
            runs[-1][2] = np.asarray(h.normal, float)
    if not runs or np.isinf(runs[0][1]):
        return None
    return runs[0][0], runs[0][1], runs[0][2]


@dataclass
class WallRays:
    """The wall rays of one part: where each starts (on the surface), the inward direction
    it runs along, and the wall it measures (mm; inf where no run was found); where the run
    ends, the outward normal there (NaN where none)."""

    points: np.ndarray  # (n, 3) mm
    directions: np.ndarray  # (n, 3) unit, into the part
    thickness: np.ndarray  # (n,) mm
    exit_normals: np.ndarray  # (n, 3)

    def exit_angle_deg(self, idx: np.ndarray | slice = slice(None)) -> np.ndarray:
        """Angle between each ray and the outward normal where it leaves (degrees; 90
        where it does not): for a ray beside an edge, the angle between the edge's faces
        (a wall's parallel faces: 0)."""
        cos = np.einsum("ij,ij->i", np.nan_to_num(self.exit_normals[idx]), self.directions[idx])
        return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def wall_rays(
    mesh: trimesh.Trimesh,
    rays: int,
    normal_radius_mm: float,
    seed: int = 0,
    man: m3.Manifold | None = None,
) -> WallRays:
    """Wall thickness at `rays` area-sampled surface points: the length of the material run
    along the inward surface normal.

    Where the surface has no acute edge within `normal_radius_mm` (coherence > 0.75:
    facets less than ~80° apart, so any edge there is obtuse), the line runs along the
    *averaged* normal and starts 0.05 mm outside the surface. Booleans on the jittered
    convex pieces leave ~0.01 mm steps and crevices whose sliver facets point up to 110°
    off the surface, and a ray along such a facet's own normal crosses the step at once (a
    "wall" of 0.001 mm was measured on a ridge that is 2.8 mm thick there); air gaps under
    0.02 mm along the line do not end a wall (`_first_run`). Elsewhere (acute edges, thin
    fins, where the sides' normals cancel) the ray starts 1e-4 mm under the facet along the
    facet's normal, so a genuine knife still measures thin."""
    man = man if man is not None else manifold_of(mesh)
    # points uniformly on the surface (not face centres: a coarse facet's centre lies far
    # from its edges, where walls are thinnest)
    centre, fi = trimesh.sample.sample_surface(mesh, rays, seed=seed)
    nrm, coherence = surface_normals(mesh, centre, fi, normal_radius_mm)
    smooth = coherence > 0.75
    facet = mesh.face_normals[fi]
    thick = np.full(len(fi), np.inf)
    dirs = -np.asarray(facet, float)
    exits = np.full((len(fi), 3), np.nan)
    out_mm, length = 0.05, 50.0
    for j in range(len(fi)):
        if smooth[j]:
            a = centre[j] + out_mm * nrm[j]
            d = -nrm[j]
            run = _first_run(man.ray_cast(tuple(a), tuple(a + length * d)), d, length, False)
            # the run must start at the surface point (~0.05 mm in), not further along
            if run is not None and run[0] < 2 * out_mm:
                thick[j], dirs[j], exits[j] = run[1] - run[0], d, run[2]
                continue
        a = centre[j] - 1e-4 * facet[j]
        d = -facet[j]
        run = _first_run(man.ray_cast(tuple(a), tuple(a + length * d)), d, length, True)
        if run is not None:
            thick[j], exits[j] = run[1] - run[0], run[2]
    return WallRays(centre, dirs, thick, exits)


def ray_wall_thickness(
    mesh: trimesh.Trimesh, rays: int, normal_radius_mm: float, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """`wall_rays` as (points (n, 3), thickness (n,) mm; inf where no run was found)."""
    w = wall_rays(mesh, rays, normal_radius_mm, seed)
    return w.points, w.thickness


def probe_across(
    man: m3.Manifold,
    point: np.ndarray,
    direction: np.ndarray,
    wall_mm: float,
    probes: int = 8,
) -> tuple[bool, bool]:
    """(thick, thin): does the wall reach `wall_mm` somewhere `wall_mm` across the
    surface from this thin place, and is it thinner than that somewhere there?

    The surface is probed `wall_mm` away in `probes` directions across it: a line along
    the same inward `direction`, from `wall_mm` outside that spot to `wall_mm` under it,
    finds the surface there (its first entry, facing within 45° of this one) and the wall
    behind it. A probe that finds no such surface (stepped off the part over an edge, or
    into a thicker body) says nothing."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    u = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(d, u)
    length = 50.0
    thick = thin = False
    for ang in 2 * np.pi * np.arange(probes) / probes:
        spot = point + wall_mm * (np.cos(ang) * u + np.sin(ang) * v)
        a = spot - wall_mm * d
        hits = man.ray_cast(tuple(a), tuple(a + length * d))
        run = _first_run(hits, d, length, False)
        if run is None or run[0] > 2 * wall_mm:
            continue
        entry = next(h for h in hits if float(np.dot(h.normal, d)) < 0)
        if float(np.dot(entry.normal, -d)) < np.cos(np.radians(45.0)):
            continue
        if run[1] - run[0] >= wall_mm:
            thick = True
        else:
            thin = True
    return thick, thin


def edge_tips(
    man: m3.Manifold, w: WallRays, thin: np.ndarray, wall_mm: float, edge_min_deg: float
) -> np.ndarray:
    """Which of the thin rays `thin` (indices into `w`) are the tips of sharp edges, not
    walls (bool per index).

    A ray that leaves the part through a face at `edge_min_deg` or more to itself started
    beside an edge whose faces meet at that angle (a wall's two faces are parallel: 0°);
    at 45° the material thinner than `wall_mm` ends within `wall_mm` of the edge (width
    t at depth t / tan 45°), a tip a print rounds off by a fraction of a nozzle width, not
    a wall that breaks. So a thin ray is an edge's tip where its exit face is at least
    that steep and the probes `wall_mm` across (`probe_across`) do not find the part thin
    all round: either the wall reaches `wall_mm` there (the carve's groove rim meeting a
    band's side at 61–80°), or no probe finds the surface at all — the thin reading was on
    a feature smaller than `wall_mm` every way (on the carve-aware 1R a booleans' step
    facet at a band's right-angle corner, whose own normal, 90° off the faces around it,
    ran the ray along the band and out through its side after 0.15 mm). A lip or fin
    (parallel faces) is a wall however narrow; a 10° knife is a wall. Meshmixer's
    thickness tool has the same bound as its "min defect size"."""
    steep = w.exit_angle_deg(thin) >= edge_min_deg
    tip = np.zeros(len(thin), bool)
    for i in np.flatnonzero(steep):
        thick, thin_round = probe_across(man, w.points[thin[i]], w.directions[thin[i]], wall_mm)
        tip[i] = thick or not thin_round
    return tip


def wall_ray_count(mesh: trimesh.Trimesh, st: CheckSettings) -> int:
    """`st.wall_rays`, or where None `st.wall_rays_per_mm2` of the part's surface area
    (at least `st.wall_rays_min`)."""
    if st.wall_rays is not None:
        return int(st.wall_rays)
    return max(st.wall_rays_min, int(np.ceil(st.wall_rays_per_mm2 * float(mesh.area))))


def wall_thickness(name: str, mesh: trimesh.Trimesh, st: CheckSettings, rep: Report) -> None:
    """Minimum wall thickness of a part by `wall_rays` at `wall_ray_count` points, with
    the five thinnest places; fails below `st.min_wall_mm` on walls. Thin rays at the tips
    of sharp edges (`edge_tips`) are listed under `edges` with the least angle between
    the faces there, not failed; `min_ray_mm` is the thinnest ray of either kind."""
    man = manifold_of(mesh)
    w = wall_rays(mesh, wall_ray_count(mesh, st), st.normal_radius_mm, man=man)
    thick = w.thickness
    thin = np.flatnonzero(thick < st.min_wall_mm)
    edge = np.zeros(len(thick), bool)
    edge[thin] = edge_tips(man, w, thin, st.min_wall_mm, st.edge_min_deg)

    def places(idx: np.ndarray) -> list[dict[str, Any]]:
        return [
            {"thickness_mm": float(thick[k]), "location": w.points[k].round(3).tolist()}
            for k in idx[np.argsort(thick[idx])][:5]
        ]

    counted = np.where(edge, np.inf, thick)
    worst = int(np.argmin(counted))
    eidx = np.flatnonzero(edge)
    rep.results.setdefault("wall", {})[name] = {
        "min_mm": float(counted[worst]),
        "rays": int(len(thick)),
        "thinnest": places(np.flatnonzero(np.isfinite(counted))),
        "min_ray_mm": float(thick.min()),
        "edges": {
            "rays": int(eidx.size),
            "min_mm": float(thick[eidx].min()) if eidx.size else None,
            "min_angle_deg": float(w.exit_angle_deg(eidx).min()) if eidx.size else None,
            "thinnest": places(eidx),
        },
    }
    if counted[worst] < st.min_wall_mm:
        n_bad = int((counted < st.min_wall_mm).sum())
        rep.fail(
            "wall",
            name,
            None,
            w.points[worst],
            f"wall {counted[worst]:.2f} mm < {st.min_wall_mm} mm ({n_bad} of {len(thick)} rays)",
        )


def solid_tiles(man: m3.Manifold, size: float) -> list[tuple[m3.Manifold, np.ndarray]]:
    """The solid cut into axis-aligned boxes of `size` mm: (piece, its hull's vertices)
    per non-empty box. Intersections over the motion then touch only overlapping boxes.

    The boxes come from recursive halving along the axis with the most boxes left (a
    plane split of an ever smaller piece), not from one intersection of the whole solid
    per box: on a 190 000-triangle driver with 12 mm boxes (fig11 at 20 mm/unit) the
    per-box intersections took 467 s."""
    bb = np.array(man.bounding_box()).reshape(2, 3)
    n = np.maximum(1, np.ceil((bb[1] - bb[0]) / size)).astype(int)
    edges = [np.linspace(bb[0][a] - 1e-3, bb[1][a] + 1e-3, n[a] + 1) for a in range(3)]
    out = []

    def cut(piece: m3.Manifold, lo: np.ndarray, hi: np.ndarray) -> None:
        if piece.is_empty() or piece.volume() <= 0:
            return
        cells = hi - lo
        if (cells == 1).all():
            out.append((piece, _hull_vertices(piece)))
            return
        ax = int(np.argmax(cells))
        mid = (lo[ax] + hi[ax]) // 2
        normal = np.zeros(3)
        normal[ax] = 1.0
        upper, lower = piece.split_by_plane(tuple(normal), float(edges[ax][mid]))
        hi_low, lo_up = hi.copy(), lo.copy()
        hi_low[ax], lo_up[ax] = mid, mid
        cut(lower, lo, hi_low)
        cut(upper, lo_up, hi)

    cut(man, np.zeros(3, int), n)
    return out


def _hull_vertices(man: m3.Manifold) -> np.ndarray:
    """Vertices of the convex hull of a solid: its posed bounding box is exact."""
    return np.asarray(man.hull().to_mesh().vert_properties, dtype=float)[:, :3]


def _posed_bounds(verts: np.ndarray, mats: np.ndarray) -> np.ndarray:
    """Axis-aligned bounds (P,2,3) of the points `verts` under each of the poses (P,4,4)."""
    x = np.einsum("pij,cj->pci", mats[:, :3, :3], verts) + mats[:, None, :3, 3]
    return np.stack([x.min(axis=1), x.max(axis=1)], axis=1)


def surface_distance(
    mesh: trimesh.Trimesh | None,
    points: np.ndarray,
    surface: fcl.CollisionObject | None = None,
) -> np.ndarray:
    """Distance (mm) from each of `points` (M,3) to the nearest point of the mesh's surface,
    by python-fcl's BVH (a zero-radius sphere per point). figure_eight_3r's 2160 c2
    samples: 0.8 s with the tree's build against 1.1 s for trimesh's closest_point, the
    same distances to 5e-6 mm. `surface`: the mesh's `mesh_queries.mesh_object`, when the
    caller queries it more than once (then `mesh` is not needed)."""
    if surface is None:
        surface = fcl.CollisionObject(bvh_model(mesh), fcl.Transform())
    point = fcl.Sphere(0.0)
    request = fcl.DistanceRequest()
    out = np.empty(len(points))
    for i, p in enumerate(np.asarray(points, float)):
        out[i] = fcl.distance(fcl.CollisionObject(point, fcl.Transform(p)), surface, request)
    # a point exactly on a face counts as touching (fcl returns −1 for a collision)
    return np.maximum(out, 0.0)


def _shell_vertices(mesh: trimesh.Trimesh) -> list[np.ndarray]:
    comps = trimesh.graph.connected_components(
        mesh.face_adjacency, nodes=np.arange(len(mesh.faces))
    )
    return [mesh.vertices[mesh.faces[c[0], 0]] for c in comps]


def _inside(man: m3.Manifold, point: np.ndarray, far_mm: float) -> bool:
    """May `point` be inside the closed solid? Parity of the surface crossings of two rays
    (oblique, so they do not run along the parts' axis-aligned faces); inside if either is
    odd. A ray through an edge or a vertex can count a crossing twice or not at all; one
    wrong parity then only costs a volume computation, never a missed overlap."""
    for d in ((0.5377, 0.3119, 0.7834), (-0.6712, 0.5523, -0.4944)):
        end = point + far_mm * np.asarray(d)
        if len(man.ray_cast(tuple(point), tuple(end))) % 2 == 1:
            return True
    return False


def may_overlap(
    a: trimesh.Trimesh,
    b: trimesh.Trimesh,
    poses: np.ndarray,
    solids: tuple[m3.Manifold, m3.Manifold] | None = None,
    bvhs: tuple[fcl.BVHModel, fcl.BVHModel] | None = None,
) -> np.ndarray:
    """(P,) bool: poses (B frame → A frame) at which solids A and B can overlap. Two closed
    solids share volume only where their surfaces cross (FCL's triangle BVH, exact
    triangle-triangle tests) or one holds a whole shell of the other: then one vertex of
    that shell lies inside (ray parity). Elsewhere the overlap is exactly empty, so the
    volume need not be computed: on figure_eight_3r the driver/follower volumes at 360
    angles took 55 s, this test 2.5 s. `solids`, `bvhs`: A and B as manifolds and as
    FCL models (`mesh_queries.bvh_model`), if at hand (each part is in two of the check's pairs)."""
    bvh_a, bvh_b = bvhs if bvhs is not None else (bvh_model(a), bvh_model(b))
    oa = fcl.CollisionObject(bvh_a, fcl.Transform())
    man_a, man_b = solids if solids is not None else (manifold_of(a), manifold_of(b))
    far = 2.0 * float(np.linalg.norm(a.extents) + np.linalg.norm(b.extents)) + 1.0
    far += 2.0 * float(np.abs(poses[:, :3, 3]).max()) if len(poses) else 0.0
    # one vertex of each shell (a part's body and any leftover shell)
    reps_a, reps_b = _shell_vertices(a), _shell_vertices(b)
    out = np.zeros(len(poses), bool)
    for j, mat in enumerate(poses):
        ob = fcl.CollisionObject(bvh_b, fcl.Transform(mat[:3, :3], mat[:3, 3]))
        if fcl.collide(oa, ob, fcl.CollisionRequest(), fcl.CollisionResult()):
            out[j] = True
            continue
        inv = np.linalg.inv(mat)
        out[j] = any(_inside(man_a, mat[:3, :3] @ q + mat[:3, 3], far) for q in reps_b) or any(
            _inside(man_b, inv[:3, :3] @ q + inv[:3, 3], far) for q in reps_a
        )
    return out


def interference(
    a_tiles: list[tuple[m3.Manifold, np.ndarray]],
    b_tiles: list[tuple[m3.Manifold, np.ndarray]],
    poses: np.ndarray,
    only: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Overlap volume of A (fixed) with B posed by each of `poses` (B frame → A frame):
    (P,) volumes and (P,3) the centre of the largest overlapping piece at each pose.
    `only` (P,) bool: compute at those poses, the others are 0 (see `may_overlap`)."""
    vol = np.zeros(len(poses))
    loc = np.full((len(poses), 3), np.nan)
    if only is not None and not only.any():
        return vol, loc
    a_bounds = (
        np.array([[v.min(axis=0), v.max(axis=0)] for _, v in a_tiles])
        if a_tiles
        else np.zeros((0, 2, 3))
    )
    posed = [_posed_bounds(b, poses) for _, b in b_tiles]
    for j, mat in enumerate(poses):
        if only is not None and not only[j]:
            continue
        best = 0.0
        for (tb, _), pb in zip(b_tiles, posed, strict=True):
            lo, hi = pb[j]
            hit = np.all((a_bounds[:, 0] < hi) & (a_bounds[:, 1] > lo), axis=1)
            if not hit.any():
                continue
            moved = tb.transform(mat[:3, :4])
            for ia in np.nonzero(hit)[0]:
                inter = a_tiles[ia][0] ^ moved
                v = inter.volume()
                if v > 0:
                    vol[j] += v
                    if v > best:
                        best = v
                        bb = np.array(inter.bounding_box()).reshape(2, 3)
                        loc[j] = bb.mean(axis=0)
    return vol, loc


def _open_runs_deg(open_: np.ndarray) -> list[list[float]]:
    """Runs of True in a periodic (N,) mask over the driver angle, as [first, last]
    degrees (a run over 360° → 0° is one run, its last angle past 360)."""
    n = len(open_)
    if not open_.any():
        return []
    if open_.all():
        return [[0.0, 360.0 * (n - 1) / n]]
    start = int(np.argmin(open_))  # a closed sample: no run wraps past it
    edges = np.diff(np.concatenate([[0], np.roll(open_, -start).astype(int), [0]]))
    firsts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    runs = [
        [
            round(360.0 * int((f + start) % n) / n, 2),
            round(360.0 * int((f + start) % n + e - 1 - f) / n, 2),
        ]
        for f, e in zip(firsts, ends, strict=True)
    ]
    return sorted(runs)


def _angle(j: int, n: int, offset: float = 0.0) -> float:
    return 360.0 * (j + offset) / n


def interference_over_motion(
    parts: dict[str, tuple[np.ndarray, np.ndarray]], mech: dict[str, Any], st: CheckSettings
) -> tuple[dict[str, Any], list[tuple], float, float]:
    """Interference volumes between driver, follower and support at `st.angles` driver
    angles, half a step off the carve angles (the worst case). `parts`: (vertices, faces)
    per part. Returns (results, failures as `Report.fail` arguments, tiling s, total s)."""
    t0 = time.perf_counter()
    meshes = {k: trimesh.Trimesh(v, f, process=False) for k, (v, f) in parts.items()}
    n = st.angles
    fails: list[tuple] = []
    t = (np.arange(n) + 0.5) / n
    rel = relative_poses(mech, t)  # follower → driver frame
    m2 = follower_poses(mech, t)  # follower → W
    md = driver_poses(mech, t)  # driver → W
    solids = {k: manifold_of(meshes[k]) for k in ("follower", "driver", "support")}
    bvhs = {k: bvh_model(meshes[k]) for k in solids}
    tiles: dict[str, list[tuple[m3.Manifold, np.ndarray]]] = {}
    res: dict[str, Any] = {"angles": n, "allowed_mm3": st.max_interference_mm3}
    tiling_s = 0.0
    for name, poses in (
        ("driver/follower", rel),
        ("support/follower", m2),
        ("support/driver", md),
    ):
        a, b = name.split("/")
        # volumes only at the angles where the surfaces cross (elsewhere exactly 0)
        crossing = may_overlap(
            meshes[a], meshes[b], poses, (solids[a], solids[b]), (bvhs[a], bvhs[b])
        )
        for part in (a, b) if crossing.any() else ():
            if part not in tiles:
                t1 = time.perf_counter()
                tiles[part] = solid_tiles(solids[part], st.tile_mm)
                tiling_s += time.perf_counter() - t1
        v, loc = interference(tiles.get(a, []), tiles.get(b, []), poses, crossing)
        key = name.replace("/", "_")
        res[f"{key}_angles_surfaces_cross"] = int(crossing.sum())
        res[f"{key}_max_mm3"] = float(v.max())
        res[f"{key}_angles_over"] = int((v > st.max_interference_mm3).sum())
        j = int(np.argmax(v))
        if v[j] > st.max_interference_mm3:
            why = _why_post_blocked(mech) if name == "support/driver" else ""
            fails.append(
                (
                    "interference",
                    name,
                    _angle(j, n, 0.5),
                    loc[j],
                    f"{v[j]:.2f} mm³ overlap > {st.max_interference_mm3} mm³ "
                    f"({int((v > st.max_interference_mm3).sum())} of {n} angles){why}",
                )
            )
    res["tiles"] = {k: len(v) for k, v in tiles.items()}
    return res, fails, tiling_s, time.perf_counter() - t0


def run_checks(out: Path, mech: dict[str, Any], st: CheckSettings) -> Report:
    """All checks on OUT/parts; returns the report (failures listed, nothing raised)."""
    meshes = {k: trimesh.load_mesh(out / v, process=True) for k, v in mech["parts"].items()}
    # The interference sweep (a third of the check's time on figure_eight_3r) needs only
    # the meshes: it runs in a forked process while the other checks run here.
    # The printed play (mesh collisions only) likewise.
    ctx = fork_context()
    if ctx is None:
        return _run_checks(mech, st, meshes, None)
    with ProcessPoolExecutor(2, mp_context=ctx) as pool:
        arrays = _mesh_arrays(meshes)
        job = pool.submit(interference_over_motion, arrays, mech, st)
        play_job = pool.submit(printed_play_of_parts, arrays, mech, st.play)
        return _run_checks(mech, st, meshes, job, play_job)


def printed_play_of_parts(
    parts: dict[str, tuple[np.ndarray, np.ndarray]], mech: dict[str, Any], st: PlaySettings
) -> tuple[dict[str, Any], float]:
    """`printed_play` of the follower in the driver from (vertices, faces) per part;
    returns (result, seconds)."""
    t0 = time.perf_counter()
    fol, drv = (trimesh.Trimesh(*parts[k], process=False) for k in ("follower", "driver"))
    return printed_play(fol, drv, mech, st), time.perf_counter() - t0


def _mesh_arrays(meshes: dict[str, trimesh.Trimesh]) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """(vertices, faces) per part, what `interference_over_motion` takes."""
    return {k: (np.asarray(m.vertices), np.asarray(m.faces)) for k, m in meshes.items()}


def _run_checks(
    mech: dict[str, Any],
    st: CheckSettings,
    meshes: dict[str, trimesh.Trimesh],
    interference_job: Future | None,
    play_job: Future | None = None,
) -> Report:
    """`run_checks` on loaded meshes; the interference sweep from `interference_job` and
    the printed play from `play_job`, or computed here if there are none."""
    rep = Report()
    geo = mech.get("geometry", {})
    clearance = float(geo.get("clearance_mm", 0.2))
    t0 = time.perf_counter()
    for k, m in meshes.items():
        if k == "driver":
            integrity(k, m, rep, _why_apart(mech), _flange_point(geo))
        else:
            integrity(k, m, rep)
    rep.timings["integrity_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    for k, m in meshes.items():
        wall_thickness(k, m, st, rep)
    rep.timings["wall_s"] = time.perf_counter() - t0

    fol, drv = meshes["follower"], meshes["driver"]
    n = st.angles
    pairs = pair_samples(mech, n)
    k_pairs = len(pairs)
    tol = st.gap_tolerance_mm
    # the follower surface through every c2 sample, its outward normal −n2
    t0 = time.perf_counter()
    c2 = np.concatenate([p.c2 for p in pairs])
    n2 = np.concatenate([p.n2 for p in pairs])
    t2 = np.concatenate([p.t2 for p in pairs])
    dclose = surface_distance(fol, c2)
    # along the normal: a ray from 1 mm outside the crest (c2 − n2) inwards; the first
    # surface it enters is the follower's surface there (distance from c2, and its normal)
    mfol = manifold_of(fol)
    d2 = np.full(len(c2), np.inf)
    ang = np.full(len(c2), 180.0)
    for i in range(len(c2)):
        hits = mfol.ray_cast(tuple(c2[i] - n2[i]), tuple(c2[i] + n2[i]))
        if hits:
            d2[i] = abs(hits[0].distance * 2.0 - 1.0)
        ang[i] = _crest_normal_error(mfol, c2[i], n2[i], t2[i])
    # no surface within 1 mm along the normal (inf): the c2 sample is buried under
    # another part of the follower or lies off it; the distance along n2 is not known
    no_ray = ~np.isfinite(d2)
    d2 = np.maximum(d2, dclose)
    c1 = np.concatenate([p.c1 for p in pairs])
    n1 = np.concatenate([p.n1 for p in pairs])
    # The contacts the design relies on: those no follower ridge sweeps through at
    # another time (synth.undercut; mechanism.json samples.engaged at the synthesis N).
    # Elsewhere the carve leaves the driver deeper by design, and closure comes from the
    # engaged ones (metrics.carved).
    carved = dict(stored_or_carved_closure(mech, n))  # a copy: mech stays as loaded
    stored = (mech.get("metrics") or {}).get("carved") or {}
    if "reach" in stored and "reached" not in carved.get("reach", {}):
        # a reach-aware synthesis (synth.reach) relies only on contacts whose band
        # material the follower's sweep leaves a way to the hub: measured again at n
        g = np.linalg.inv(relative_poses(mech, np.arange(n) / n))
        eps = float(mech["metrics"].get("epsilon", 0.02))
        carved["reach"] = reach_closure(
            mech["class"], pairs, g, carved, eps, stored["reach"]["band_width_mm"]
        )
    kept = np.asarray(carved["driver_kept"], dtype=bool)
    if "reach" in carved:
        kept &= np.asarray(carved["reach"]["reached"], dtype=bool)
    engaged = kept.reshape(-1)
    design = carved.get("reach") or carved
    rep.results["engaged_closure"] = {
        "E_valiTime": design["E_valiTime"],
        "E_maxDist": design["E_maxDist"],
        "engaged_fraction_per_pair": np.mean(design["alive"], axis=1).tolist(),
        "reach_aware": "reach" in carved,
    }
    # how far the follower can move inside the clearance with the engaged contacts: the
    # error a printed mechanism can show under any load (informational; docs/geometry.md)
    clearance = float(mech.get("geometry", {}).get("clearance_mm", 0.2))
    play = clearance_play(mech, clearance, np.asarray(design["alive"], dtype=bool))
    rep.results["play"] = {k: v for k, v in play.items() if k != "rotation_deg_per_sample"}
    if design["E_valiTime"] < 1.0:
        rep.fail(
            "closure",
            "driver",
            None,
            None,
            "the contacts the carve leaves"
            + (" and the sweep does not close in" if design is not carved else "")
            + f" keep the follower in form closure over only {design['E_valiTime']:.3f} of "
            f"the period (E_maxDist {design['E_maxDist']:.3f})",
        )
    d1 = surface_distance(drv, c1)
    # crests a ridge of the follower buries by design (synth.undercut.crest_cover_depth):
    # the part cannot have c2 on its surface there, whatever the geometry stage does
    buried = crests_buried(pairs).reshape(-1)
    off = (d2 > tol) | (ang > st.normal_tolerance_deg)
    rep.results["curves"] = {
        # None (JSON null) when some sample has no surface within 1 mm along its normal
        "c2_max_distance_mm": None if no_ray.any() else float(d2.max()),
        "c2_samples_no_surface_within_1mm_along_normal": int(no_ray.sum()),
        "c2_fraction_within_mm": float(np.mean(d2 <= tol)),
        "c2_max_normal_error_deg": float(ang.max()),
        "c2_fraction_normal_within": float(np.mean(ang <= st.normal_tolerance_deg)),
        "c1_max_distance_mm": float(d1[engaged].max()) if engaged.any() else None,
        "c1_fraction_within": float(np.mean(d1[engaged] <= clearance + tol))
        if engaged.any()
        else None,
        "c1_engaged_fraction": float(engaged.mean()),
        "c2_buried_by_a_ridge": int(buried.sum()),
        "c2_off_where_buried": int((off & buried).sum()),
        "c2_off": int(off.sum()),
        "samples": int(len(c2)),
    }

    def buried_note(bad: np.ndarray) -> str:
        nb = int((bad & buried).sum())
        return (
            f"; {nb} of them where the loop runs back beside itself and a ridge buries the "
            f"crest (metrics.carved crest_buried_fraction)"
            if nb
            else ""
        )

    def where(i: int) -> tuple[int, int]:
        return i // n, i % n

    i = int(np.argmax(d2))
    if d2[i] > tol:
        k, j = where(i)
        rep.fail(
            "c2",
            "follower",
            _angle(j, n),
            c2[i],
            (
                f"follower surface {d2[i]:.3f} mm from the c2 sample of pair {k} "
                if not no_ray[i]
                else f"no follower surface within 1 mm along the normal of the c2 sample of"
                f" pair {k} (nearest surface {dclose[i]:.3f} mm) "
            )
            + f"({int((d2 > tol).sum())} of {len(d2)} samples > {tol} mm"
            + buried_note(d2 > tol)
            + ")",
        )
    i = int(np.argmax(ang))
    if ang[i] > st.normal_tolerance_deg:
        k, j = where(i)
        rep.fail(
            "c2_normal",
            "follower",
            _angle(j, n),
            c2[i],
            f"follower normal {ang[i]:.1f}° from −n2 on pair {k} "
            f"({int((ang > st.normal_tolerance_deg).sum())} of {len(ang)} samples"
            + buried_note(ang > st.normal_tolerance_deg)
            + ")",
        )
    d1e = np.where(engaged, d1, -np.inf)
    i = int(np.argmax(d1e))
    if d1e[i] > clearance + tol:
        k, j = where(i)
        rep.fail(
            "c1",
            "driver",
            _angle(j, n),
            c1[i],
            f"carved driver surface {d1[i]:.3f} mm from the engaged c1 sample of pair {k} > "
            f"{clearance + tol:.2f} mm ({int((d1e > clearance + tol).sum())} of "
            f"{int(engaged.sum())} engaged samples)",
        )
    rep.timings["curves_s"] = time.perf_counter() - t0

    # gap at each designed contact: from the crest (c1 at t_j) along −n1 to the driver
    t0 = time.perf_counter()
    gaps = _contact_gaps(manifold_of(drv), c1, n1)
    gmax = clearance + tol
    # every contact must leave the parts apart; the engaged ones must also touch
    ok = (gaps >= st.min_gap_mm) & ((gaps <= gmax) | ~engaged)
    ge = gaps[engaged]
    finite = ge[np.isfinite(ge)]
    rep.results["contact_gap"] = {
        "min_mm": float(gaps.min()),
        "max_finite_mm": float(finite.max()) if finite.size else None,
        "fraction_ok": float(ok.mean()),
        "engaged_fraction": float(engaged.mean()),
        "per_pair_engaged_fraction": [
            float(engaged[k * n : (k + 1) * n].mean()) for k in range(k_pairs)
        ],
        "fraction_engaged_touching": float(np.mean((ge >= st.min_gap_mm) & (ge <= gmax)))
        if ge.size
        else None,
        "fraction_no_driver_within_3mm": float(np.mean(~np.isfinite(ge))) if ge.size else None,
        "per_pair_fraction_ok": [float(ok[k * n : (k + 1) * n].mean()) for k in range(k_pairs)],
        "allowed_mm": [st.min_gap_mm, gmax],
    }
    i = int(np.argmin(gaps))
    if gaps[i] < st.min_gap_mm:
        k, j = where(i)
        rep.fail(
            "gap",
            "driver",
            _angle(j, n),
            c1[i],
            f"contact gap {gaps[i]:.3f} mm < {st.min_gap_mm} mm on pair {k} "
            f"({int((gaps < st.min_gap_mm).sum())} of {len(gaps)} contacts; parts would "
            "fuse or bind)",
        )
    far = np.where(engaged, np.where(np.isfinite(gaps), gaps, 1e9), -np.inf)
    i = int(np.argmax(far))
    if far[i] > gmax:
        k, j = where(i)
        g = f"{gaps[i]:.3f} mm" if np.isfinite(gaps[i]) else "no driver within 3 mm"
        rep.fail(
            "gap",
            "driver",
            _angle(j, n),
            c1[i],
            f"contact gap {g} > {gmax:.2f} mm on pair {k} ({int((far > gmax).sum())} of "
            f"{int(engaged.sum())} engaged contacts: the driver does not touch there)",
        )
    # form closure with the contacts the printed parts have: the follower's crest at c2
    # with its normal, and the *driven* driver's surface at the clearance behind c1 (a
    # band piece the carve cut off the body the servo turns pushes nothing)
    gaps_driven = gaps
    flange = _flange_point(geo)
    bodies = _bodies(drv) if flange is not None else []
    if len(bodies) > 1:
        mdriven = manifold_of(bodies[driven_body(bodies, flange)])
        gaps_driven = _contact_gaps(mdriven, c1, n1)
    on_surface, normal = d2 <= tol, ang <= st.normal_tolerance_deg
    gap_driven = (gaps_driven >= st.min_gap_mm) & (gaps_driven <= gmax)
    printed = on_surface & normal & gap_driven
    gn = np.stack([projected_normals(mech["class"], p.p, p.n) for p in pairs], axis=1)

    def closure(mask: np.ndarray) -> np.ndarray:
        return closure_of_alive(gn, mask.reshape(k_pairs, n).T)  # (N,)

    dist = closure(printed)
    e_vali = float(np.mean(dist < -st.closure_epsilon))
    # which condition costs the closure: the closure with each one waived (the others
    # kept), so a user sees which defect of the parts to mend first; `on_the_driven_body`
    # waived: the whole driver's gaps count, as if its cut-off pieces were driven
    waived: dict[str, float] = {}
    if e_vali < 1.0:
        gap_any = (gaps >= st.min_gap_mm) & (gaps <= gmax)
        variants = {
            "crest_on_surface": normal & gap_driven,
            "crest_normal": on_surface & gap_driven,
            "driver_at_clearance": on_surface & normal,
            "on_the_driven_body": on_surface & normal & gap_any,
        }
        for name, mask in variants.items():
            waived[name] = float(np.mean(closure(mask) < -st.closure_epsilon))
    rep.results["printed_closure"] = {
        "E_valiTime": e_vali,
        "E_maxDist": float(dist.max()),
        "per_pair_fraction": [float(printed[k * n : (k + 1) * n].mean()) for k in range(k_pairs)],
        # where the printed parts leave the follower free: runs of driver angles, degrees
        "open_at_deg": _open_runs_deg(dist >= -st.closure_epsilon),
        "samples": n,
        "epsilon": st.closure_epsilon,
        "driver_bodies": max(1, len(bodies)),
        # E_valiTime with one condition waived (only when closure fails)
        "E_valiTime_if_waived": waived,
    }
    if e_vali < 1.0:
        j = int(np.argmax(dist))
        better = sorted(((v, k) for k, v in waived.items() if v > e_vali + 1e-9), reverse=True)
        why = "; " + ", ".join(f"{v:.3f} {_WAIVED[k]}" for v, k in better) if better else ""
        rep.fail(
            "printed_closure",
            "driver",
            _angle(j, n),
            None,
            f"the contacts the printed parts have (crest on the follower, the driven "
            f"driver's surface at the clearance) keep the follower in form closure over "
            f"only {e_vali:.3f} of the period (E_maxDist {float(dist.max()):.3f}, worst here)"
            + why,
        )
    rep.timings["gap_s"] = time.perf_counter() - t0

    # interference over the motion: started in a forked process at the beginning
    if interference_job is not None:
        res, fails, tiling_s, inter_s = interference_job.result()
    else:
        res, fails, tiling_s, inter_s = interference_over_motion(_mesh_arrays(meshes), mech, st)
    for f in fails:
        rep.fail(*f)
    rep.results["interference"] = res
    rep.timings["tiles_s"] = tiling_s
    rep.timings["interference_s"] = inter_s

    # how far the printed follower moves in the printed driver (information, no bound):
    # the parts' own answer to what `play` estimates from the engaged contacts
    if play_job is not None:
        rep.results["printed_play"], rep.timings["printed_play_s"] = play_job.result()
    else:
        t0 = time.perf_counter()
        rep.results["printed_play"] = printed_play(fol, drv, mech, st.play)
        rep.timings["printed_play_s"] = time.perf_counter() - t0
    return rep
