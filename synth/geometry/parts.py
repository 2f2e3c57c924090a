"""The printable parts (paper §5.3): follower, carved driver, support, tag pads.

All solids are manifold3d `Manifold`s built as unions of convex hulls (watertight by
construction). Frames: follower in the follower frame, driver in the driver frame,
support in W (DESIGN.md). Millimetres throughout.
"""

from __future__ import annotations

import functools
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import manifold3d as m3
import numpy as np
from scipy.spatial import ConvexHull, cKDTree

from synth.geometry import link_routes, play_envelope, sweeps
from synth.geometry.forking import fork_context
from synth.geometry.mesh_queries import near_surface
from synth.geometry.routing import ConnectorRouter, RouteReport, polyline_hits
from synth.mechanism_io import (
    PairSamples,
    driver_poses,
    follower_poses,
    pair_samples,
    relative_poses,
)
from synth.undercut import pose_substeps, refine_poses, ring_web

HORN_PRESETS: dict[str, dict[str, float]] = {
    # Dynamixel X-series horn (HN11/HN12-I101 family): 8 × M2.5 on a Ø16 mm circle around a
    # Ø8 mm boss. Verify against the horn drawing of your servo before printing.
    "x-series": {
        "bolt_circle_d": 16.0,
        "bolt_d": 2.7,
        "n_bolts": 8,
        "bore_d": 8.4,
        "bore_depth": 2.0,
        "flange_d": 28.0,
        "flange_t": 4.0,
    },
    "none": {
        "bolt_circle_d": 0.0,
        "bolt_d": 0.0,
        "n_bolts": 0,
        "bore_d": 0.0,
        "bore_depth": 0.0,
        "flange_d": 16.0,
        "flange_t": 3.0,
    },
}


@dataclass
class GeometryParams:
    """Every dimension the parts are built with (mm); recorded in mechanism.json."""

    clearance_mm: float = 0.2
    # the tag pad carves the driver with this gap instead: it is not a contact, and with
    # only the clearance its corners rub in grooves they carve into the hub (printed play
    # stopped there on the default 1R1T, `printed_play` stops). Not its post: on the
    # joint axis, 1 mm around it cut designed contacts off the round-loop 1R's driver.
    feature_clearance_mm: float = 1.0
    wall_mm: float = 1.2
    ridge_along_mm: float = 2.4  # half-ellipse semi-axis on −n (major axis)
    ridge_across_mm: float = 1.4  # half-ellipse semi-axis across the ridge
    plate_thickness_mm: float = 2.4
    # The plate is a ring web, not a filled slab: a filled plate's faces sweep through
    # driver contacts of other times on wide loops (fig11 at 20 mm/unit: a further 15-27 %
    # of each pair's contacts lost; a 2 mm ring 0-12 %). Ribs join the ring to a hub at the
    # plate's core (connectors, post), at angles the engaged contacts do not pass.
    # plate_web_mm = 0: a filled plate.
    plate_web_mm: float = 2.0  # ring width inside the ridge-base line
    plate_hub_mm: float = 3.5  # hub radius (the post is 3 mm)
    plate_rib_mm: float = 2.4  # rib width
    plate_ribs: int = 3  # ribs per plate, at most
    # Where a band leaves its plate's plane with n2 tilted out of it, the web that joins the
    # ridge to the plate can pass the crest and cover c2 (fig11 at 20 mm/unit: 21-33 % of
    # each band's crest samples; `web_past_crest_mask`). True: a sample's web is built only
    # where it stays behind the crest's tangent (`web_behind_crest`).
    web_behind_crest: bool = True
    band_depth_mm: float = 4.0  # driver rectangle, behind the contact (−n1)
    # driver rectangle past the contact (+n1). 0: the band's face passes through c1 and the
    # carve leaves only the clearance groove of the crest. A 1.2 mm lip (a groove around
    # the ridge) was carved, across most of its width, down to c1 by the ridge passing at
    # other poses, leaving knife-edged rims (carve-aware 1R: 53 -> 16 thin rays of 4000)
    band_over_mm: float = 0.0
    # the band's contact-face corners cut at 45° by this much (0: a rectangle); on a 3R the
    # rim faces the pivot (sweeps.driver_section_points)
    band_chamfer_mm: float = 0.0
    band_width_mm: float = 7.6  # driver rectangle across (b1)
    hub_radius_mm: float = 6.0
    spokes_per_band: int = 3
    driver_connection: str = "auto"  # "spokes" (radial, to the hub), "cup", or "auto"
    cup_wall_mm: float = 2.4  # the cup's cylindrical wall
    cup_web_mm: float = 4.0  # the cup's top web (arms from the hub to the wall)
    cup_web_width_mm: float = 8.0
    spoke_width_mm: float = 3.0
    connector_radius_mm: float = 1.8
    joint_pin_d_mm: float = 4.0  # 1R pin / 1R1T rod / 3R post diameter
    joint_ball_d_mm: float = 8.0  # 3R ball
    joint_boss_d_mm: float = 10.0
    # 1R/1R1T: the bore is blind, with this much boss above it, so the last connector can
    # come down the joint axis into the boss (a segment on the axis sweeps nothing while
    # the follower turns and slides; one slanted into the boss wall swept a cone that
    # shaved a 0.18 mm wedge off a driver band on the carve-aware 1R)
    joint_roof_mm: float = 1.5
    # connectors take a planned route where the fixed one (plate_anchor) crosses the
    # driver's path (synth.geometry.routing); a 3R only when its driver is on spokes
    # (build_parts), with a cup it keeps the fixed routes
    route_connectors: bool = True
    horn: str = "x-series"
    horn_params: dict[str, float] = field(default_factory=dict)
    tag_follower_mm: float = 16.0
    tag_support_mm: float = 24.0
    # 1R/1R1T: move (and thicken) the follower's tag pad so that the follower's centre of
    # mass lies on its joint axis, where gravity in any direction has no moment about the
    # joint (`balance_follower`). Off by default: the pad then sits off the post, and a
    # load on the end-effector mount unbalances it again.
    balance: bool = False
    # drop the band pieces the follower's sweep cut off the driver and no link could join
    # back (`reattach_pieces`, `_without_pieces`): printed, each would lie loose in the
    # groove the follower sweeps and wedge there; their contacts are lost either way
    # (`mpcmech check` counts them). Off: they stay in the part and the integrity check
    # reports them.
    drop_cut_off: bool = False
    # where no straight link joins a cut-off band piece, try a bent one (`link_routes`)
    bent_links: bool = True
    # voxels a bent link's search may classify per cut-off piece
    # (`geometry.reattached[…].routed.ended` says "budget" where it stopped there)
    link_route_budget: int = link_routes.DEFAULT_BUDGET
    carve_poses: int = 360
    carve_stride: int = 6  # ridge samples per convex carve piece
    carve_fine_mm: float = 0.01  # over-carve bound of a window carrying its designed contact
    carve_coarse_mm: float = 0.15  # ... elsewhere
    carve_near_mm: float = 0.03  # ... where it passes an engaged contact of another time
    # a window's hull is taken over key poses only: the others lie within this of the
    # path through the key poses (mm; near a designed contact / elsewhere), see carve_cutter
    carve_key_fine_mm: float = 0.003
    carve_key_near_mm: float = 0.01
    # 0.02 until 2026-12-22 (eighth session): 0.04 makes figure_eight_3r's carve 9 s
    # faster (its hull triangles fewer; driver 102 872 → 94 446 triangles) with the same
    # check results there; away from every contact the driver may then stand 0.16 mm, not
    # 0.18 mm, off the follower, which the interference check measures
    carve_key_coarse_mm: float = 0.04
    # the follower's parts that carry no designed contact at a pose are carved swept
    # through this multiple of its first-order play as well (`play_envelope`; 0: the
    # target poses only), the play capped at carve_play_max_deg. Off by default: on the
    # K = 10 1R1T the contacts it removes held the follower (printed play 0.967° →
    # 1.304°) and the carve took 2.4× as long (docs/geometry.md, "Carving through the play")
    carve_play: float = 0.0
    carve_play_max_deg: float = 2.0
    # with carve_play > 0 and this > 0 (mm): the play carve cuts only the driver's bands
    # outside their middle ±this across the contact face (`band_rims`): their rims and
    # side faces, where the 3R's jams were ridges; the cores, links, hub and cup keep
    # the target carve, so it cannot cut a band through or off its links. On
    # figure_eight_3r at 20 mm/unit the play carve everywhere cut a 4 620 mm³ band piece
    # off (185 engaged contact samples with it, twenty-third session).
    carve_play_core_mm: float = 0.0
    # with carve_play > 0: sweep the follower's connectors through the whole play
    # envelope even near holding contacts. A connector that has to cross a band cuts it
    # through, and the cut ends, shaped by the connector's own sweep, are where the printed
    # connector meets the band inside its play (fig11 1R at 20 mm/unit: a friction lock
    # at 284.8°, push angle 11.6°, on the corner a connector cut into band 0, twenty-
    # seventh session); sweeping it through the play cuts those ends back, with the
    # designed contacts on them
    carve_play_connectors: bool = False
    samples: int = 360

    def __post_init__(self) -> None:
        if not self.horn_params:
            self.horn_params = dict(HORN_PRESETS[self.horn])


# ------------------------------------------------------------------ small helpers

PAD_THICK_MM = 3.0  # the follower's tag pad
BALANCE_PAD_MAX_MM = 10.0  # balance_follower: the thickest pad it makes
BALANCE_TOL_MM = 0.05  # ... and how near the axis it puts the centre of mass


def volume_centroid(man: m3.Manifold) -> tuple[float, np.ndarray]:
    """Volume (mm³) and centroid (mm) of a closed solid: the signed tetrahedra from the
    origin to each triangle (divergence theorem)."""
    mesh = man.to_mesh()
    v = np.asarray(mesh.vert_properties, dtype=float)[:, :3]
    a, b, c = (v[np.asarray(mesh.tri_verts)[:, i]] for i in range(3))
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    total = float(vol.sum())
    return total, (vol[:, None] * (a + b + c)).sum(axis=0) / (4.0 * total)


def hull(points: np.ndarray) -> m3.Manifold:
    return m3.Manifold.hull_points(np.asarray(points, dtype=float).reshape(-1, 3))


def union(parts: list[m3.Manifold]) -> m3.Manifold:
    parts = [p for p in parts if not p.is_empty()]
    return m3.Manifold.batch_boolean(parts, m3.OpType.Add) if parts else m3.Manifold()


def compose(bodies: list[m3.Manifold]) -> m3.Manifold:
    """One solid of disjoint `bodies` (e.g. some of a `decompose()`), without a boolean:
    their meshes side by side. A union would test every triangle pair of bodies whose boxes
    overlap; on figure_eight_3r at 20 mm/unit (K = 11) that union of a driver's kept
    bodies went past 16 GB (2026-12-24)."""
    bodies = [b for b in bodies if not b.is_empty()]
    if len(bodies) <= 1:
        return bodies[0] if bodies else m3.Manifold()
    meshes = [b.to_mesh() for b in bodies]
    verts = [np.asarray(m.vert_properties)[:, :3] for m in meshes]
    offsets = np.cumsum([0] + [len(v) for v in verts[:-1]])
    faces = np.concatenate(
        [np.asarray(m.tri_verts) + o for m, o in zip(meshes, offsets, strict=True)]
    )
    mesh = m3.Mesh(
        vert_properties=np.ascontiguousarray(np.concatenate(verts), dtype=np.float32),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint32),
    )
    return m3.Manifold(mesh)


def _sphere_pts(c: np.ndarray, r: float, n: int = 12) -> np.ndarray:
    """Points of a small polyhedral sphere (for thick polylines as hulls of balls)."""
    g = np.linspace(0, np.pi, n // 2 + 1)[1:-1]
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    gg, aa = np.meshgrid(g, a)
    pts = np.stack([np.sin(gg) * np.cos(aa), np.sin(gg) * np.sin(aa), np.cos(gg)], -1)
    pts = np.concatenate([pts.reshape(-1, 3), [[0, 0, 1.0], [0, 0, -1.0]]])
    return np.asarray(c) + r * pts


def post_radii(
    line: np.ndarray, pairs: list, prm: GeometryParams, r_max: float = 3.0
) -> list[float]:
    """Radius of each segment of the tag pad's post along `line` (mm): 3 mm, less where a
    contact curve c2 passes near that segment, so that the post neither buries the crest
    nor, carved out of the driver with the clearance, takes the driver's wall behind that
    contact (the post keeps clearance + wall off every c2); never below a connector's
    radius. A carve-aware 1R at 10 mm/unit has a c2 2.7 mm from the joint axis, where the
    3 mm post rises: the crest was 0.37 mm under the post and the driver did not touch
    there. Per segment, so the part of the post away from the contacts keeps its 3 mm."""
    c2 = np.concatenate([ps.c2 for ps in pairs])
    radii = []
    for a, b in zip(line[:-1], line[1:], strict=True):
        ab = b - a
        u = np.clip((c2 - a) @ ab / max(float(ab @ ab), 1e-12), 0.0, 1.0)
        d = float(np.linalg.norm(c2 - (a + u[:, None] * ab), axis=1).min())
        room = d - prm.clearance_mm - prm.wall_mm
        radii.append(float(np.clip(room, prm.connector_radius_mm, r_max)))
    return radii


@functools.cache
def sphere_inradius(n: int) -> float:
    """Inradius of the unit `_sphere_pts(·, 1, n)` polytope: its facets' least distance
    from the centre (n = 12: 0.934)."""
    eq = ConvexHull(_sphere_pts(np.zeros(3), 1.0, n)).equations
    return float(-eq[:, 3].max())


def grown_radius(r: float, grow_mm: float, n: int = 12) -> float:
    """The vertex radius of a `_sphere_pts(·, ·, n)` ball that contains the ball of radius
    r grown by grow_mm: scaled about its centre, every facet moves out by at least grow_mm
    (it moves by its own distance × the scale − 1, and none is nearer than the inradius),
    so the scaled polytope holds the Minkowski sum of the r one with a ball of grow_mm.
    The hull of two such balls then holds the grown hull of the two r ones (the hull of a
    union grown is the hull of the grown parts). Exact where `dilate` is up to 13 % over,
    and with the piece's own points, not 26 times as many."""
    return r + grow_mm / sphere_inradius(n) if grow_mm > 0 else r


def thick_polyline(
    points: np.ndarray, r: float | list[float], grow_mm: float = 0.0
) -> list[np.ndarray]:
    """Convex pieces (point sets) of a polyline thickened to radius r (one radius, or one
    per segment); grow_mm > 0: those pieces grown by grow_mm (`grown_radius`), e.g. by
    the clearance for the carve."""
    rs = [r] * (len(points) - 1) if np.isscalar(r) else list(r)
    rs = [grown_radius(ri, grow_mm) for ri in rs]
    return [
        np.concatenate([_sphere_pts(a, ri), _sphere_pts(b, ri)])
        for a, b, ri in zip(points[:-1], points[1:], rs, strict=True)
    ]


def subdivided(points: np.ndarray, max_len: float) -> np.ndarray:
    """The polyline `points` (M, 3) with points inserted so that no segment is longer
    than `max_len` (the same path)."""
    out = [points[:1]]
    for a, b in zip(points[:-1], points[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / max_len)))
        out.append(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.concatenate(out)


CARVE_CONNECTOR_MM = 6.0  # plan_follower: the longest connector piece of the carve


def _dilation_dirs() -> np.ndarray:
    g = np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1])).reshape(3, -1).T
    g = g[np.abs(g).sum(axis=1) > 0].astype(float)
    return g / np.linalg.norm(g, axis=1, keepdims=True)


_DIL = _dilation_dirs()  # 26 unit directions; their hull's inradius is 0.886
_DIL_SCALE = 1.0 / 0.8864


def dilate(points: np.ndarray, r: float) -> np.ndarray:
    """Point set whose hull contains the hull of `points` grown by r (26 directions,
    scaled so that the polytope contains the ball; at most 13 % more than r)."""
    if r <= 0:
        return points
    return (points[:, None, :] + r * _DIL_SCALE * _DIL[None]).reshape(-1, 3)


def transform_pts(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    return pts @ m[:3, :3].T + m[:3, 3]


def to_manifold(verts: np.ndarray, faces: np.ndarray) -> m3.Manifold:
    mesh = m3.Mesh(
        vert_properties=np.ascontiguousarray(verts, dtype=np.float32),
        tri_verts=np.ascontiguousarray(faces, dtype=np.uint32),
    )
    mesh.merge()
    return m3.Manifold(mesh)


def cylinder_z(r: float, z0: float, z1: float, center=(0.0, 0.0), seg: int = 48) -> m3.Manifold:
    return m3.Manifold.cylinder(z1 - z0, r, r, seg).translate((center[0], center[1], z0))


def box(lo, hi) -> m3.Manifold:
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    return m3.Manifold.cube(tuple(hi - lo)).translate(tuple(lo))


# ------------------------------------------------------------------ convex pieces

_JITTER = 0.01  # mm, see plan_follower


@dataclass
class Pieces:
    """Convex pieces of one body (point sets; each piece is the hull of its points)."""

    points: list[np.ndarray] = field(default_factory=list)
    feature: list[str] = field(default_factory=list)

    def add(self, pts: np.ndarray | list[np.ndarray], feature: str) -> None:
        if isinstance(pts, np.ndarray) and pts.ndim == 2:
            pts = [pts]
        for p in pts:
            self.points.append(np.asarray(p, dtype=float).reshape(-1, 3))
            self.feature.append(feature)

    def extend(self, other: Pieces) -> None:
        self.points += other.points
        self.feature += other.feature

    def without(self, feature: str) -> Pieces:
        """The pieces of every other feature."""
        keep = [f != feature for f in self.feature]
        return Pieces(
            [p for p, k in zip(self.points, keep, strict=True) if k],
            [f for f, k in zip(self.feature, keep, strict=True) if k],
        )

    def of(self, feature: str) -> np.ndarray:
        """Which pieces (M,) are of `feature`."""
        return np.array([f == feature for f in self.feature], dtype=bool)

    def solid(self) -> m3.Manifold:
        return union([hull(p) for p in self.points])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounding-sphere centres (M,3) and radii (M,) of the pieces."""
        cen = np.array([0.5 * (p.min(axis=0) + p.max(axis=0)) for p in self.points])
        rad = np.array(
            [np.linalg.norm(p - c, axis=1).max() for p, c in zip(self.points, cen, strict=True)]
        )
        return cen, rad


def _circle_pts(r: float, z: float, n: int = 48, center=(0.0, 0.0)) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    return np.stack([center[0] + r * np.cos(a), center[1] + r * np.sin(a), np.full(n, z)], -1)


# ------------------------------------------------------------------ follower


@dataclass
class FollowerPlan:
    """The follower: ridge/web/connector/joint/pad convex pieces and the plates (follower
    frame). `carve` holds the same body grown by the clearance, as convex pieces, for the
    swept subtraction from the driver."""

    pieces: Pieces
    plates: list[m3.Manifold]
    carve: Pieces
    plate_normal: list[np.ndarray]
    plate_core: list[np.ndarray]
    plate_anchor: list[np.ndarray]  # where each plate's connectors leave it (plate_anchor)
    info: dict[str, Any]
    carve_spans: list[tuple[int, int, int, int, int]]  # (carve piece, pair, i0, i1, N)
    web_fraction: list[float] = field(default_factory=list)  # per band (web_behind_crest)
    connectors: list[dict[str, Any]] = field(default_factory=list)  # routing.RouteReport


def crest_keepout(prm: GeometryParams) -> tuple[float, float]:
    """`sweeps.plate_outline`'s crest keep-out for `prm`'s plate and ridge."""
    return (0.5 * prm.plate_thickness_mm, prm.ridge_across_mm)


def ridge_base_across(prm: GeometryParams) -> float:
    """Where the printed ridge's base corners sit across the ridge (mm): 0.05 mm inside the
    plate's faces (not on them: coincident faces, see plan_follower). At the across
    semi-axis they were 0.2 mm proud of the faces (ridge 2.8 mm across, plate 2.4 mm),
    and on a tight loop the sections' corners fanned out into slivers 0.01-0.07 mm thick
    (carve-aware 1R: thin walls at along 2.40, across ±1.40 mm, the corners exactly; 12
    of 40 000 rays → 3)."""
    return min(prm.ridge_across_mm, 0.5 * prm.plate_thickness_mm - 0.05)


def plate_web(prm: GeometryParams, ribs_deg: tuple[float, ...] = ()) -> sweeps.PlateWeb:
    """The plate opening of `prm` with ribs at `ribs_deg`."""
    return sweeps.PlateWeb(prm.plate_web_mm, prm.plate_hub_mm, prm.plate_rib_mm, ribs_deg)


def plate_solid(
    ps: PairSamples,
    prm: GeometryParams,
    grow: float = 0.0,
    simplify: float = 0.0,
    ribs_deg: tuple[float, ...] = (),
    ring: bool = True,
) -> tuple[m3.Manifold, list[np.ndarray], sweeps.PlateOutline]:
    """Band k's plate (`sweeps.plate_outline`: ring web, hub and ribs at `ribs_deg`, grown
    by `grow`), extruded to `plate_thickness_mm` (+2·grow) centred on the band's plane.
    Also returns the plate's convex pieces (triangle prisms of its triangulation), for the
    carve, and the outline."""
    web = plate_web(prm, ribs_deg) if ring else sweeps.PlateWeb()
    out = sweeps.plate_outline(ps, prm.ridge_along_mm, grow, simplify, web, crest_keepout(prm))
    e1, e2, pn, core = out.e1, out.e2, out.normal, out.core
    h = 0.5 * prm.plate_thickness_mm + grow
    rot = np.column_stack([e1, e2, pn, core - h * pn])  # local (x, y, z) → follower frame
    solid = m3.Manifold.extrude(out.section, 2 * h).transform(rot)
    polys = out.polygons
    verts2 = np.concatenate(polys)
    tris = m3.triangulate(polys)
    v3 = core + verts2[:, :1] * e1 + verts2[:, 1:] * e2
    prisms = [np.concatenate([v3[t] + h * pn, v3[t] - h * pn]) for t in np.asarray(tris)]
    return solid, prisms, out


def plate_anchor(core: np.ndarray, pn: np.ndarray, cls: str) -> np.ndarray:
    """Where a plate's connectors leave it for the joint. 1R/1R1T: the point where the
    joint axis (z) pierces the plate's plane, so that the connector runs inside the plate's
    plane to the axis and then along it (a segment on the axis sweeps nothing while the
    follower turns and slides; the earlier route, level from the core to 0.3 of its radius,
    swept a disc at the core's height and cut a driver band into 14 pieces on fig11 at
    20 mm/unit). Where the plane is too steep for that (|n_z| < 0.5): 0.3 of the core's
    distance from the axis, at the core's height. 3R: 0.3 of the way from the pivot to
    the core, on the core's ray, so that core → anchor → pivot keeps the core's angle from
    the ball post below the pivot (at the core's height, a lower plate's anchor sat 17° off
    −z, inside the post's opening cone, which cut its connector off: figure_eight_3r at
    20 mm/unit came out in 5 bodies, 2026-12-24)."""
    if cls == "3R":
        return 0.3 * np.asarray(core, dtype=float)
    if abs(pn[2]) >= 0.5:
        z = core[2] + (pn[0] * core[0] + pn[1] * core[1]) / pn[2]
        return np.array([0.0, 0.0, z])
    return np.array([0.3 * core[0], 0.3 * core[1], core[2]])


def around_post_cone(
    line: np.ndarray, half_deg: float, radius_mm: float, inner_mm: float = 0.0, steps: int = 8
) -> np.ndarray:
    """The polyline `line` (3R, follower frame, pivot at the origin) with each segment
    split in `steps` and every point turned away from −z, about the pivot, until it lies
    at least `half_deg` plus the angle `radius_mm` subtends at its distance off −z: the
    ball post comes up along −z (tilting up to the opening's half angle less 5° in this
    frame), so a connector there would be cut by the opening (`follower_joint_cut`) or
    hit the post. Points already outside stay where they are; so do the endpoints and
    points within `inner_mm` of the pivot (inside the socket's shell)."""
    out = [line[0]]
    last = len(line) - 2
    for j, (a, b) in enumerate(zip(line[:-1], line[1:], strict=True)):
        for u in np.arange(1, steps + 1) / steps:
            q = a + u * (b - a)
            rho = float(np.linalg.norm(q))
            if (j < last or u < 1) and rho > inner_mm:
                lim = np.deg2rad(half_deg) + np.arctan2(radius_mm, rho)
                polar = np.arccos(np.clip(-q[2] / rho, -1.0, 1.0))
                if polar < lim:
                    h = float(np.hypot(q[0], q[1]))
                    az = q[:2] / h if h > 1e-9 else np.array([1.0, 0.0])
                    q = rho * np.array([np.sin(lim) * az[0], np.sin(lim) * az[1], -np.cos(lim)])
            out.append(q)
    return np.array(out)


def _ridge_on_plate(
    ps: PairSamples, along_mm: float, pn: np.ndarray, core: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(n2, proj) per sample: the ridge's inward normal and its centre c2 + along·n2
    projected on the plate's plane (where the web's slab points are centred)."""
    n2 = sweeps.ridge_frames(ps)[0]
    centre = ps.c2 + along_mm * n2
    return n2, centre - np.outer((centre - core) @ pn, pn)


def web_past_crest(ps: PairSamples, prm: GeometryParams, pn: np.ndarray, core: np.ndarray) -> float:
    """Fraction of band `ps`'s samples where the web passes the crest
    (`web_past_crest_mask`)."""
    return float(np.mean(web_past_crest_mask(ps, prm, pn, core)))


def web_past_crest_mask(
    ps: PairSamples, prm: GeometryParams, pn: np.ndarray, core: np.ndarray, tol_mm: float = 0.05
) -> np.ndarray:
    """(N,) bool: the samples of band `ps` where the web that joins the ridge to its plate
    covers the band's own crest c2 by more than `tol_mm`: there the carve of that web takes
    the designed driver contact away.

    In the section plane at each sample (u along n2 from the crest, w across), the ridge
    piece is the hull of the half-ellipse section and the web's two slab points (the ridge
    centre projected on the plate's plane, ± half the plate's thickness along its normal);
    the crest is covered where it lies inside that hull by more than `tol_mm`. A band far
    from planar (its ridge several mm off its plate's plane, with n2 tilted out of it)
    shows this; synthesis does not count the webs (`synth.undercut`)."""
    a, b, hh = prm.ridge_along_mm, prm.ridge_across_mm, 0.5 * prm.plate_thickness_mm
    n2, proj = _ridge_on_plate(ps, a, pn, core)
    b2 = sweeps.ridge_frames(ps)[1]
    th = np.radians(np.linspace(-90.0, 90.0, 37))
    sec = np.stack([a - a * np.cos(th), b * np.sin(th)], -1)  # (u, w), crest at (0, 0)
    n = len(ps.c2)
    out = np.zeros(n, bool)
    slabs = np.concatenate([proj + hh * pn, proj - hh * pn])
    for i in range(n):
        # the slab points of the pieces that hold sample i (hulls of 4 sections, stride 2)
        nb = np.arange(i - 3, i + 4) % n
        rel = slabs[np.concatenate([nb, nb + n])] - ps.c2[i]
        uw = np.stack([rel @ n2[i], rel @ b2[i]], -1)
        if (uw[:, 0] >= 0.0).all():
            continue  # all behind the crest's tangent line: the crest stays a vertex
        eq = ConvexHull(np.vstack([sec, uw])).equations  # n·x + c <= 0 inside
        out[i] = float(np.min(-eq[:, 2])) > tol_mm  # the crest's depth inside the hull
    return out


UNPRINTABLE_MM3 = 0.1  # less than one 0.4 × 0.2 × 1 mm FDM bead: a slicer prints nothing
ISLAND_MAX_MM3 = 50.0  # a floating piece up to this big (and < 1 % of the follower)
ISLAND_MAX_SHARE = 0.01


def drop_plate_islands(follower: m3.Manifold) -> tuple[m3.Manifold, list[float]]:
    """The follower without the small pieces that float free of its body: fragments of a
    plate ring that the crest keep-out (`sweeps.plate_outline`) cut off from every web and
    rib (fig11 at 20 mm/unit: one of 17.6 mm³). They would print as loose bits; the carve
    still counts them (the driver is cut a little more than needed there). A larger
    detached piece (a band) is kept, so the integrity check reports it. Returns the
    dropped pieces' volumes (mm³)."""
    comps = follower.decompose()
    if len(comps) <= 1:
        return follower, []
    vols = np.array([c.volume() for c in comps])
    main = int(np.argmax(vols))
    small = (vols <= ISLAND_MAX_MM3) & (vols <= ISLAND_MAX_SHARE * vols.sum())
    small[main] = False
    if not small.any():
        return follower, []
    keep = [c for c, sm in zip(comps, small, strict=True) if not sm]
    return compose(keep), [float(v) for v in vols[small]]


def web_behind_crest(
    ps: PairSamples,
    prm: GeometryParams,
    pn: np.ndarray,
    core: np.ndarray,
    reach: int = 6,
    margin_mm: float = 0.05,
) -> np.ndarray:
    """(N,) bool: the samples whose web (slab points: the ridge centre projected on the
    plate's plane, ± half the plate's thickness) lies at least `margin_mm` behind the
    crest's tangent plane (u ≥ margin along n2) in the frames of every sample within
    `reach` (the convex pieces, follower and carve, that hold it). A ridge piece then
    leaves every crest it carries on the surface; grown by the clearance c, the slab moves
    at most c towards the crest, which the grown crest also does, so the carve does not
    cover it either."""
    hh = 0.5 * prm.plate_thickness_mm
    n2, proj = _ridge_on_plate(ps, prm.ridge_along_mm, pn, core)
    n = len(ps.c2)
    ok = np.ones(n, bool)
    for sgn in (1.0, -1.0):
        slab = proj + sgn * hh * pn
        for d in range(-reach, reach + 1):
            i = (np.arange(n) + d) % n
            u = np.sum((slab - ps.c2[i]) * n2[i], axis=1)
            ok &= u >= margin_mm
    return ok


def _alive_for_play(mech: dict[str, Any], n: int) -> np.ndarray:
    """(K, n) bool: the contacts that hold the follower, for its play: those the carve
    leaves whose crest is not buried and, for a reach-aware synthesis, whose band material
    is joined to the hub (`synth.search.carved_alive`); all when the file has no
    `metrics.carved`."""
    carved = (mech.get("metrics") or {}).get("carved")
    k = len(mech["pairs"])
    if not carved:
        return np.ones((k, n), bool)
    alive = np.asarray((carved.get("reach") or carved)["alive"], bool)
    return alive[:, np.round(np.arange(n) * alive.shape[1] / n).astype(int) % alive.shape[1]]


def _engaged(mech: dict[str, Any], k: int, n: int) -> np.ndarray:
    """(n,) bool: which of pair k's contacts the printed driver keeps
    (`metrics.carved.driver_kept` at the synthesis sampling; `alive` in files written
    before 2026-12-22, when the two were the same; all when absent)."""
    carved = (mech.get("metrics") or {}).get("carved", {})
    alive = carved.get("driver_kept", carved.get("alive"))
    if alive is None:
        return np.ones(n, bool)
    a = np.asarray(alive[k], bool)
    return a[np.round(np.arange(n) * len(a) / n).astype(int) % len(a)]


# _traces: largest step of an engaged contact's probe between two trace points (mm); the
# router tests its 1 mm grid against the traces, a connector is ≥ 1.5 mm thick
TRACE_STEP_MM = 0.5


def _traces(
    mech: dict[str, Any], pairs: list[PairSamples], prm: GeometryParams, poses: int
) -> tuple[np.ndarray, np.ndarray]:
    """Follower-frame paths of the driver over the period: (engaged contacts' probes
    c1_j − c·n1_j, where the carved surface lies (`synth.undercut.probe`), at poses close
    enough that no probe steps more than `TRACE_STEP_MM`; points of the band bodies, a
    5 × 7 section grid at every 3rd sample, at every 2nd pose)."""
    t = np.arange(poses) / poses
    g = np.linalg.inv(relative_poses(mech, t))  # driver frame → follower frame
    zs, bs = [np.zeros((0, 3))], [np.zeros((0, 3))]
    for k, ps in enumerate(pairs):
        n = len(ps.c1)
        j = np.flatnonzero(_engaged(mech, k, n))
        if j.size:
            q = ps.c1[j] - prm.clearance_mm * ps.n1[j]
            # a probe on a large driver steps mm per pose: a connector or rib placed
            # between two of its trace points would still carve it at a pose between
            s = pose_substeps(g, q, TRACE_STEP_MM)
            gf = refine_poses(g, s)
            z = np.einsum("tab,jb->tja", gf[:, :3, :3], q) + gf[:, None, :3, 3]
            # every pose, the contact's own time too: there the probe lies the clearance in
            # front of its crest, and a rib under a crest that sits on the plate's face
            # carves it then (t9b's 1R1T: 16 engaged contacts of pairs 3 and 4 carved by
            # ribs within 2 samples of their own time, which the traces used to leave out)
            zs.append(z.reshape(-1, 3))
        body = _band_section_fill(ps, prm)[::3].reshape(-1, 3)
        gb = g[::2]
        zb = np.einsum("tab,jb->tja", gb[:, :3, :3], body) + gb[:, None, :3, 3]
        bs.append(zb.reshape(-1, 3))
    return np.concatenate(zs), np.concatenate(bs)


# In front of each crest, from 0.05 mm to this far along −n2: a connector there buries c2.
CREST_FRONT_MM = 2.0


def connector_router(
    mech: dict[str, Any],
    pairs: list[PairSamples],
    prm: GeometryParams,
    poses: int = 360,
    traces: tuple[np.ndarray, np.ndarray] | None = None,
    reserved: np.ndarray | None = None,
    post_cone: tuple[float, float] | None = None,
    body_penalties: tuple[float, ...] | None = None,
) -> ConnectorRouter:
    """The router of the follower's connectors (`routing.ConnectorRouter`): the driver's
    paths over the period (`_traces`) and the space in front of every crest, on a 1 mm grid
    over the follower's reach (the curves ± 12 mm, 30 mm below them for the joint; 3R: and
    the socket). `reserved`: the driver links' traces (`reserved_link_traces`);
    `body_penalties`: `ConnectorRouter`'s, None for its default.
    `post_cone` (3R): (half angle in degrees, margin in mm) of the ball post's opening
    (`around_post_cone`), which the routes keep out of."""
    contact, body = traces if traces is not None else _traces(mech, pairs, prm, poses)
    s = np.linspace(0.05, CREST_FRONT_MM, 8)
    crest = np.concatenate(
        [(ps.c2[:, None, :] - s[None, :, None] * ps.n2[:, None, :]).reshape(-1, 3) for ps in pairs]
    )
    c2 = np.concatenate([ps.c2 for ps in pairs])
    lo = c2.min(axis=0) - 12.0
    hi = c2.max(axis=0) + 12.0
    lo[2] -= 18.0
    if mech["class"] == "3R":
        # the routes end at the pivot
        rs = socket_shell_radius_mm(prm) + 4.0
        lo, hi = np.minimum(lo, -rs), np.maximum(hi, rs)
    # the joint, which `follower_joint_cut` hollows again (a route across it would be cut
    # there): 3R the socket shell (a planned route ran 3.4 mm from figure_eight_3r's pivot,
    # inside the cavity, before it was kept out), 1R/1R1T the
    # boss under the lowest plate, up to the bore's top
    g = np.arange(-1.0, 1.0001, 0.5 / 8.0)
    cube = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    if mech["class"] == "3R":
        keep = socket_shell_radius_mm(prm) * cube[np.linalg.norm(cube, axis=1) <= 1.0]
        if post_cone is not None:
            keep = np.concatenate([keep, _cone_points(lo, hi, *post_cone, prm)])
    else:
        rb = prm.joint_boss_d_mm / 2
        zlo = float(c2[:, 2].min()) - prm.ridge_along_mm - prm.plate_thickness_mm - 1.0
        z = np.arange(lo[2], zlo - prm.joint_roof_mm, 0.5)
        sq = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
        disc = rb * sq[np.linalg.norm(sq, axis=1) <= 1.0]
        keep = np.concatenate([np.column_stack([disc, np.full(len(disc), zz)]) for zz in z])
    return ConnectorRouter(
        contact,
        body,
        crest,
        prm.connector_radius_mm + prm.clearance_mm,
        lo,
        hi,
        keepout=keep,
        reserved=reserved,
        **({} if body_penalties is None else {"body_penalties": body_penalties}),
    )


# 3R: routes planned with band-body traces costing as much as the contacts (routing's
# _PENALTY) and with them costing 5 (they are the uncarved bands, which pass through the
# plates themselves), the better kept per connector. figure_eight_3r at 20 mm/unit,
# K = 11, contact and reserved hits of the 11 routes: 1240 with the first alone, 1540 with
# the second alone, 1027 the better of the two (2026-12-24)
ROUTE_BODY_PENALTIES_3R = (200.0, 5.0)


def _cone_points(
    lo: np.ndarray, hi: np.ndarray, half_deg: float, margin_mm: float, prm: GeometryParams
) -> np.ndarray:
    """Points (1 mm grid in the box lo–hi) of the ball post's opening below the pivot,
    outside the socket's shell: where `around_post_cone` turns a connector out of (its
    half angle plus the angle `margin_mm` subtends, less the connector's grown radius,
    which the router adds)."""
    axes = [np.arange(lo[a], hi[a] + 0.5, 1.0) for a in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    rho = np.linalg.norm(g, axis=1)
    polar = np.arccos(np.clip(-g[:, 2] / np.maximum(rho, 1e-9), -1.0, 1.0))
    grown = prm.connector_radius_mm + prm.clearance_mm
    lim = np.deg2rad(half_deg) + np.arctan2(max(margin_mm - grown, 0.0), rho)
    return g[(rho > socket_shell_radius_mm(prm)) & (polar < lim)]


def reserved_link_traces(
    mech: dict[str, Any],
    pairs: list[PairSamples],
    prm: GeometryParams,
    links: list[tuple[str, int, int, float]],
    poses: int = 360,
    grid_mm: float = 0.5,
    step_mm: float = 1.0,
) -> np.ndarray:
    """Follower-frame points of the driver's spokes `links` (`choose_links`, kind
    "spoke") over the period, at poses close enough that no point steps more than
    `step_mm` (the router's voxel), rounded to `grid_mm` and deduplicated (a 3R at
    20 mm/unit: 10⁸ points else)."""
    fills = [
        _spoke_fill(sp[:2], sp[2:4], sp[4:8], step=1.0)
        for sp in (spoke_points(pairs[k], i, z, prm) for kind, k, i, z in links if kind == "spoke")
    ]
    if not fills:
        return np.zeros((0, 3))
    fill = np.concatenate(fills)
    g = np.linalg.inv(relative_poses(mech, np.arange(poses) / poses))
    g = refine_poses(g, pose_substeps(g, fill, step_mm))
    off = 1 << 20  # cells packed in one int64, 21 bits per axis (±500 m at 0.5 mm)
    cells = []
    for a in range(0, len(g), 16):
        z = np.einsum("tab,jb->tja", g[a : a + 16, :3, :3], fill) + g[a : a + 16, None, :3, 3]
        c = np.rint(z.reshape(-1, 3) / grid_mm).astype(np.int64) + off
        cells.append(np.unique((c[:, 0] << 42) | (c[:, 1] << 21) | c[:, 2]))
    key = np.unique(np.concatenate(cells))
    mask = (1 << 21) - 1
    ijk = np.stack([key >> 42, (key >> 21) & mask, key & mask], axis=1) - off
    return ijk * grid_mm


def choose_ribs(
    mech: dict[str, Any],
    pairs: list[PairSamples],
    prm: GeometryParams,
    poses: int = 360,
    traces: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[list[tuple[float, ...]], list[dict[str, Any]]]:
    """Rib angles per band: where no engaged driver contact, and if possible no driver band,
    passes through the rib.

    Each engaged contact's probe (where the carved surface lies behind it), taken into the
    follower frame at `poses` driver angles (its own time too), traces
    a path, and so do points of the driver's band bodies (`_traces`). A rib candidate
    (every 5°, from the hub to the ring) is hit where a trace point lies within the
    clearance of it (the carve grows it by that), outside the ring and hub (which the
    synthesis already counts, `synth.undercut`). Ribs: up to `plate_ribs` candidates no
    contact hits (of those, the ones no band body hits, where there are any): the shortest
    first, then each the farthest in angle from those chosen (at least 60° apart). Where
    every candidate is hit: the least hit one, so that the hub stays joined to the ring.
    Returns the angles and a report per band (with the hits of the connector from the core
    to its anchor, `plate_anchor`, which the ribs do not cover)."""
    from matplotlib.path import Path as MplPath

    if prm.plate_web_mm <= 0 or not ring_web(str(mech["class"])):
        return [() for _ in pairs], []
    contact, body = traces if traces is not None else _traces(mech, pairs, prm, poses)
    margin = prm.clearance_mm
    cand = np.arange(0.0, 360.0, 5.0)
    out: list[tuple[float, ...]] = []
    report: list[dict[str, Any]] = []

    def in_plane(pts: np.ndarray, o: sweeps.PlateOutline) -> np.ndarray:
        rel = pts - o.core
        near = np.abs(rel @ o.normal) < 0.5 * prm.plate_thickness_mm + margin
        return np.stack([rel[near] @ o.e1, rel[near] @ o.e2], -1)

    def inside(xy: np.ndarray, o: sweeps.PlateOutline) -> np.ndarray:
        odd = np.zeros(len(xy), bool)
        for poly in o.polygons:
            odd ^= MplPath(poly).contains_points(xy)
        return odd

    for ps in pairs:
        grown = sweeps.plate_outline(
            ps, prm.ridge_along_mm, margin, web=plate_web(prm), crest_keepout_mm=crest_keepout(prm)
        )
        core, pn = grown.core, grown.normal
        anchor = plate_anchor(core, pn, str(mech["class"]))
        rc = prm.connector_radius_mm + margin
        anchor_hits = {
            "anchor_contact_hits": polyline_hits(contact, np.array([core, anchor]), rc),
            "anchor_band_hits": polyline_hits(body, np.array([core, anchor]), rc),
        }
        if not grown.opened:  # a filled plate (a narrow loop): nothing to join
            out.append(())
            report.append({"ribs_deg": [], "filled": True, **anchor_hits})
            continue
        # the outline the ribs are clipped to: the filled plate *before* its crest
        # keep-out (`sweeps.plate_outline` cuts the keep-out from the ring, not from the
        # hub and ribs; with it here, a rib under a crest on the plate's face carved 10
        # engaged contacts of t9b's 1R1T that no trace was counted against)
        filled = sweeps.plate_outline(ps, prm.ridge_along_mm, margin)
        # trace points beside the ring and hub but inside that outline, in the plate's
        # coordinates
        xy_c, xy_b = in_plane(contact, grown), in_plane(body, grown)
        xy_c, xy_b = xy_c[inside(xy_c, filled)], xy_b[inside(xy_b, filled)]
        xy_c, xy_b = xy_c[~inside(xy_c, grown)], xy_b[~inside(xy_b, grown)]
        w = 0.5 * prm.plate_rib_mm + margin

        def on_rib(xy: np.ndarray, deg: float, w: float = w) -> int:
            u = np.array([np.cos(np.radians(deg)), np.sin(np.radians(deg))])
            along, perp = xy @ u, xy @ np.array([-u[1], u[0]])
            return int(np.sum((along > 0) & (np.abs(perp) < w)))

        hits_c = [on_rib(xy_c, a) for a in cand]
        hits_b = [on_rib(xy_b, a) for a in cand]
        length = [
            sweeps.plate_outline(
                ps, prm.ridge_along_mm, 0.0, web=plate_web(prm, (a,))
            ).section.area()
            for a in cand
        ]
        hc, hb, ln = np.array(hits_c), np.array(hits_b), np.array(length)
        free = np.flatnonzero(hc == 0)
        if (hb[free] == 0).any():
            free = free[hb[free] == 0]
        chosen: list[int] = []
        if free.size:
            chosen.append(int(free[np.argmin(ln[free])]))
            while len(chosen) < prm.plate_ribs:
                sep = np.min(
                    [np.abs((cand[free] - cand[c] + 180.0) % 360.0 - 180.0) for c in chosen],
                    axis=0,
                )
                best = int(np.argmax(sep))
                if sep[best] < 60.0:
                    break
                chosen.append(int(free[best]))
        else:
            chosen.append(int(np.lexsort((hb, hc))[0]))
        chosen.sort()
        out.append(tuple(float(cand[c]) for c in chosen))
        report.append(
            {
                "ribs_deg": list(out[-1]),
                "filled": False,
                "free_candidates": int(np.sum(hc == 0)),
                "contact_hits": [hits_c[c] for c in chosen],
                "band_hits": [hits_b[c] for c in chosen],
                **anchor_hits,
            }
        )
    return out, report


def plan_follower(
    pairs: list[PairSamples],
    cls: str,
    prm: GeometryParams,
    motion_translation: tuple[float, float],
    ribs: list[tuple[float, ...]] | None = None,
    router: ConnectorRouter | None = None,
    post_tilt_deg: float = 25.0,
) -> FollowerPlan:
    """Convex pieces of the follower (before booleans) and of its clearance-grown copy.
    `ribs`: per band, the plate's rib angles (`choose_ribs`). `router`: replaces a
    connector's fixed route where a planned one keeps off more of the driver's path
    (`routing.ConnectorRouter`); None: the fixed routes. `post_tilt_deg` (3R): the ball
    post's largest tilt in the follower frame; the connectors keep out of the opening
    cone `follower_joint_cut` makes for it (`around_post_cone`)."""
    c = prm.clearance_mm
    a, b = prm.ridge_along_mm, prm.ridge_across_mm
    pieces, carve = Pieces(), Pieces()
    plates, pns, cores = [], [], []
    outlines: list[sweeps.PlateOutline] = []
    web_fraction: list[float] = []  # per band, the samples whose web is built
    spans: list[tuple[int, int, int, int, int]] = []
    s = max(1, prm.carve_stride)
    bw = ridge_base_across(prm)
    for k, ps in enumerate(pairs):
        n = len(ps.c2)
        sec = sweeps.ridge_section_points(ps, slice(None), a, b, base_across_mm=bw)
        rb_k = ribs[k] if ribs is not None else ()
        ring = ring_web(cls)
        plate, _, outline = plate_solid(ps, prm, ribs_deg=rb_k, ring=ring)
        pn, core = outline.normal, outline.core
        plates.append(plate)
        # web: the ridge's base joined to the plate slab, wherever the band leaves its
        # best-fit plane (inside the half ellipse where the band is planar)
        proj = _ridge_on_plate(ps, a, pn, core)[1]
        hh = 0.5 * prm.plate_thickness_mm * pn
        # ridge pieces: hulls of 4 consecutive sections (stride 2, so that neighbours
        # overlap in volume, not just touch) with their web to the plate slab
        # Every other piece is grown by 0.01 mm (its slab 0.01 mm thinner), so that no two
        # pieces share a face exactly: exactly coincident faces leave coincident vertices
        # and zero-area triangles, which an STL cannot keep manifold.
        sec_odd = sweeps.ridge_section_points(ps, slice(None), a, b, _JITTER, base_across_mm=bw)
        slab_odd = np.stack([proj + hh - _JITTER * pn, proj - hh + _JITTER * pn], axis=1)
        slab_even = np.stack([proj + hh - 2 * _JITTER * pn, proj - hh + 2 * _JITTER * pn], axis=1)
        web = (
            web_behind_crest(ps, prm, pn, core, reach=max(3, s))
            if prm.web_behind_crest
            else np.ones(n, bool)
        )
        web_fraction.append(float(web.mean()))
        for i in range(0, n, 2):
            idx = np.arange(i, i + 4) % n
            sc, sl = (sec, slab_even) if (i // 2) % 2 == 0 else (sec_odd, slab_odd)
            if n % 4 and i == n - 2:  # odd count of pieces: the last differs from both
                sc = sweeps.ridge_section_points(
                    ps, slice(None), a, b, 2 * _JITTER, base_across_mm=bw
                )
            pieces.add(
                np.concatenate([sc[idx].reshape(-1, 3), sl[idx[web[idx]]].reshape(-1, 3)]),
                f"ridge{k}",
            )
        # carve pieces: `s` grown ridge sections and their grown web in one convex piece
        secg = sweeps.ridge_section_points(
            ps, slice(None), a, b, c, theta_deg=sweeps.CARVE_THETA_DEG
        )
        slabg = np.stack([proj + (hh + c * pn), proj - (hh + c * pn)], axis=1)
        for i in range(0, n, s):
            # the span's end and middle sections (the chord sag between them is < 0.01 mm
            # where the curve's radius exceeds ~3 mm; fewer points, cheaper booleans)
            idx = np.array([i, i + s // 2, i + s]) % n
            spans.append((len(carve.points), k, i, i + s, n))
            # the web of every sample of the span that has one (the follower's pieces hold
            # them; three samples' slabs would not cover a web built between them alone)
            span_i = np.arange(i, i + s + 1) % n
            slab_i = slabg[span_i[web[span_i]]].reshape(-1, 3)
            carve.add(np.concatenate([secg[idx].reshape(-1, 3), slab_i]), f"ridge{k}")
        _, prisms, _ = plate_solid(ps, prm, grow=c + 0.05, simplify=0.05, ribs_deg=rb_k, ring=ring)
        carve.add(prisms, f"plate{k}")
        pns.append(pn)
        cores.append(core)
        outlines.append(outline)
    order = np.argsort([cc[2] for cc in cores])
    anchors = [plate_anchor(cc, nn, cls) for cc, nn in zip(cores, pns, strict=True)]
    r = prm.connector_radius_mm
    routes: list[RouteReport] = []

    rs = socket_shell_radius_mm(prm)  # 3R

    def connect(line: np.ndarray, starts: np.ndarray | None = None) -> np.ndarray:
        if cls == "3R":
            # clear of the opening's wall (its radius at the pivot, r0, and the connector's)
            half = opening_half_angle_deg(post_tilt_deg)
            line = around_post_cone(line, half, post_cone_margin_mm(prm, half), inner_mm=rs)
        if router is None:
            return line
        rep = router.route(line, starts)
        routes.append(rep)
        return rep.points

    lines: list[np.ndarray] = []
    if cls == "3R" and router is not None:
        # routed 3R: every plate straight to the pivot (a star: the pivot is the one point
        # that sweeps nothing), from whichever point of the plate the router leaves best
        for k in range(len(pairs)):
            starts = plate_points(outlines[k])
            lines.append(connect(np.array([cores[k], anchors[k], [0.0, 0.0, 0.0]]), starts))
    else:
        # consecutive plates (sorted by height) joined by a three-segment polyline: from
        # each core to its anchor (plate_anchor), between the anchors — or the router's
        for ia, ib in zip(order[:-1], order[1:], strict=True):
            lines.append(connect(np.array([cores[ia], anchors[ia], anchors[ib], cores[ib]])))
    zlo = min(float(ps.c2[:, 2].min()) for ps in pairs) - a - prm.plate_thickness_mm
    bottom = cores[order[0]]
    joint: list[np.ndarray] = []
    joint_grown: list[np.ndarray] = []
    info: dict[str, Any] = {"type": {"1R": "pin", "1R1T": "rod", "3R": "ball"}[cls]}
    rb = prm.joint_boss_d_mm / 2
    if cls in ("1R", "1R1T"):
        t_lo, t_hi = motion_translation
        boss_len = max(10.0, (t_hi - t_lo) + 8.0)
        z1 = zlo - 1.0
        z0 = z1 - boss_len
        joint.append(np.concatenate([_circle_pts(rb, z0, 40), _circle_pts(rb, z1, 40)]))
        # grown by c: the 40-gon's sides move out by c at the vertex radius rb + c/cos(π/40)
        rg = rb + c / np.cos(np.pi / 40)
        joint_grown.append(
            np.concatenate([_circle_pts(rg, z0 - c, 40), _circle_pts(rg, z1 + c, 40)])
        )
        bore_top = z1 - prm.joint_roof_mm
        foot = anchors[order[0]]
        if foot[0] == 0.0 and foot[1] == 0.0 and foot[2] > z1:
            # down the axis into the boss's roof above the blind bore
            end = np.array([0.0, 0.0, z1 - 0.5 * prm.joint_roof_mm])
        else:
            # the anchor is off the axis (a steep plate): end in the boss wall, off the bore
            u = bottom[:2] / max(float(np.linalg.norm(bottom[:2])), 1e-9)
            rw = 0.5 * (rb + 0.5 * prm.joint_pin_d_mm + prm.clearance_mm)
            end = np.array([rw * u[0], rw * u[1], z1 - 1.0])
        lines.append(connect(np.array([bottom, foot, end])))
        info.update(
            {
                "axis": [0, 0, 1],
                "boss_z_mm": [z0, z1],
                "bore_top_z_mm": bore_top,
                "boss_d_mm": prm.joint_boss_d_mm,
                "bore_d_mm": prm.joint_pin_d_mm + 2 * prm.clearance_mm,
                "pin_d_mm": prm.joint_pin_d_mm,
                "slides": cls == "1R1T",
                "translation_range_mm": [t_lo, t_hi],
            }
        )
    else:
        joint.append(_sphere_pts(np.zeros(3), rs, 24))
        joint_grown.append(_sphere_pts(np.zeros(3), grown_radius(rs, c, 24), 24))
        if router is None:
            lines.append(connect(np.array([bottom, anchors[order[0]], [0.0, 0.0, 0.0]])))
        info.update(
            {
                "center": [0, 0, 0],
                "ball_d_mm": prm.joint_ball_d_mm,
                "socket_d_mm": prm.joint_ball_d_mm + 2 * prm.clearance_mm,
                "shell_d_mm": 2 * rs,
                "post_d_mm": prm.joint_pin_d_mm,
            }
        )
    conn = [p for line in lines for p in thick_polyline(line, r)]
    pieces.add(conn, "connector")
    pieces.add(joint, "joint")
    # the carve's connector and joint pieces grown by their own shapes (`grown_radius`),
    # not `dilate`: 2.6× fewer carve triangles there on figure_eight_3r
    # carving through the play: in pieces ≤ CARVE_CONNECTOR_MM long, each swept through
    # the follower's play as far as it stays off the designed contacts (`carve_cutter`);
    # a whole segment (up to 120 mm on fig11 1R at 20 mm/unit) comes near one at nearly
    # every pose
    split = CARVE_CONNECTOR_MM if prm.carve_play > 0 else np.inf
    carve.add(
        [p for line in lines for p in thick_polyline(subdivided(line, split), r, grow_mm=c)],
        "connector",
    )
    carve.add(joint_grown, "joint")
    return FollowerPlan(
        pieces,
        plates,
        carve,
        pns,
        cores,
        anchors,
        info,
        spans,
        web_fraction=web_fraction,
        connectors=[rep.as_dict() for rep in routes],
    )


def plate_points(outline: sweeps.PlateOutline, spacing_mm: float = 1.0) -> np.ndarray:
    """Points of a plate's mid-plane on a `spacing_mm` grid (inside an odd number of the
    outline's contours), the core first: where a routed connector may leave the plate."""
    from matplotlib.path import Path as MplPath

    polys = [np.asarray(p, float) for p in outline.polygons if len(p) >= 3]
    if not polys:
        return outline.core[None]
    allp = np.concatenate(polys)
    xs = np.arange(allp[:, 0].min(), allp[:, 0].max() + spacing_mm, spacing_mm)
    ys = np.arange(allp[:, 1].min(), allp[:, 1].max() + spacing_mm, spacing_mm)
    q = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    odd = np.zeros(len(q), bool)
    for p in polys:
        odd ^= MplPath(p).contains_points(q)
    q = q[odd]
    pts = outline.core + q[:, :1] * outline.e1 + q[:, 1:] * outline.e2
    return np.concatenate([outline.core[None], pts])


def socket_shell_radius_mm(prm: GeometryParams) -> float:
    """3R: the outer radius of the follower's shell round the ball's socket."""
    return prm.joint_ball_d_mm / 2 + prm.clearance_mm + prm.wall_mm + 1.0


def opening_radius_at_pivot_mm(prm: GeometryParams, half_deg: float) -> float:
    """3R: the opening's radius at the ball centre, which already clears the post
    (radius + clearance, over the cone's cos, + 0.5 mm)."""
    return (0.5 * prm.joint_pin_d_mm + prm.clearance_mm) / np.cos(np.deg2rad(half_deg)) + 0.5


def post_cone_margin_mm(prm: GeometryParams, half_deg: float) -> float:
    """3R: how far a connector's axis keeps off −z beyond the opening's half angle
    (`around_post_cone`): the opening's radius at the pivot, the connector's radius grown
    by the clearance, and 0.5 mm."""
    r0 = opening_radius_at_pivot_mm(prm, half_deg)
    return r0 + prm.connector_radius_mm + prm.clearance_mm + 0.5


def opening_half_angle_deg(tilt_deg: float) -> float:
    """3R: the half angle of the follower's opening for the ball post (degrees): the
    post's largest tilt in the follower frame + 5°, at most 80°."""
    return min(tilt_deg + 5.0, 80.0)


def follower_joint_cut(
    plan: FollowerPlan,
    cls: str,
    prm: GeometryParams,
    tilt_deg: float = 25.0,
    length_mm: float = 60.0,
) -> m3.Manifold:
    """What is removed from the follower for its joint: the bore, or the socket + opening.
    3R: the opening below the socket is a cone around −z whose half angle is the post's
    largest tilt in the follower frame (`tilt_deg`) + 5°, and whose radius at the ball
    centre already clears the post (radius + clearance + 0.5 mm). `length_mm`: how far
    down it reaches; as far as the follower does, or a plate below it stays in the post's
    way (figure_eight_3r at 20 mm/unit: 38 mm³ at 13 of 360 angles with 60 mm)."""
    if cls in ("1R", "1R1T"):
        z0 = plan.info["boss_z_mm"][0]
        return cylinder_z(plan.info["bore_d_mm"] / 2, z0 - 1, plan.info["bore_top_z_mm"])
    rsock = plan.info["socket_d_mm"] / 2
    half_deg = opening_half_angle_deg(tilt_deg)
    half = np.deg2rad(half_deg)
    r0 = opening_radius_at_pivot_mm(prm, half_deg)
    length = length_mm
    cone = m3.Manifold.cylinder(length, r0, r0 + length * np.tan(half), 64).mirror((0, 0, 1))
    plan.info["opening_half_angle_deg"] = float(np.degrees(half))
    return union([m3.Manifold.sphere(rsock, 48), cone])


# ------------------------------------------------------------------ tag pads


def tag_pad_pose(center: np.ndarray, normal: np.ndarray, spin_deg: float = 0.0) -> np.ndarray:
    """Tag frame → body frame for a pad centred at `center` facing `normal` (docs/vision.md:
    +z out of the face, +x right, +y up as printed). The tag-frame convention is the
    vision module's; one construction keeps the printed pads and the tracker in step."""
    from rig.simulated.camera import _face_pose

    return _face_pose(normal, center, spin_deg)


def pad_solid(pose: np.ndarray, side: float, thick: float) -> m3.Manifold:
    """Square pad, face at the tag plane z=0 of `pose`, material behind it (−z)."""
    b = box((-side / 2, -side / 2, -thick), (side / 2, side / 2, 0.0))
    return b.transform(pose[:3, :4])


# ------------------------------------------------------------------ assembly


@dataclass
class Parts:
    follower: m3.Manifold
    driver: m3.Manifold
    support: m3.Manifold
    tags: list[dict[str, Any]]
    geometry: dict[str, Any]
    timings: dict[str, float]


def pad_points(pose: np.ndarray, side: float, thick: float) -> np.ndarray:
    """Corners of `pad_solid(pose, side, thick)` in the body frame (one convex piece)."""
    g = np.array(np.meshgrid([-side / 2, side / 2], [-side / 2, side / 2], [-thick, 0.0]))
    return transform_pts(pose, g.reshape(3, -1).T)


def _spoke_fill(a: np.ndarray, b: np.ndarray, inner: np.ndarray, step: float = 0.5) -> np.ndarray:
    """Points filling a link (hull of the axis or wall quad a ∪ b and the band end's four
    corners `inner`, `_band_end`'s order) at ≤ `step` mm along it and ≤ 1 mm across: the
    carve's prefilter looks for follower pieces within 1 mm of a fill point, so sparse fill
    let pieces over a long spoke go uncarved (measured: 5.5 mm³ of interference on a 45 mm
    spoke with 64 random points)."""
    start = np.concatenate([a, b])  # (4, 3)
    length = float(np.linalg.norm(inner.mean(axis=0) - start.mean(axis=0)))
    s = np.linspace(0.0, 1.0, max(2, int(np.ceil(length / step)) + 1))[:, None, None]
    corners = (1.0 - s) * start[None] + s * inner[None]  # (S, 4, 3): corner i ↦ band corner i
    mids = 0.5 * (corners + np.roll(corners, 1, axis=1))
    centre = corners.mean(axis=1, keepdims=True)
    return np.concatenate([corners, mids, centre], axis=1).reshape(-1, 3)


def hub_z_range(pairs: list[PairSamples], prm: GeometryParams) -> tuple[float, float]:
    """The hub's z extent (driver frame): from a band width below the lowest c1 to half a
    band width above the highest."""
    zmin = min(float(ps.c1[:, 2].min()) for ps in pairs) - prm.band_width_mm
    zmax = max(float(ps.c1[:, 2].max()) for ps in pairs) + prm.band_width_mm / 2
    return zmin, zmax


def _band_end(
    ps: PairSamples, i: int, sec: np.ndarray, corners: np.ndarray, v: np.ndarray
) -> np.ndarray:
    """Where a spoke or arm takes hold of band sample i (6 points): the two section corners
    it comes from, each moved 1 mm towards the section's centre, and the centre, each
    ±|v| along c1's tangent (the sign that goes with +v, so the link is a prism, not
    twisted). Order: corner0 +, corner1 +, corner0 −, corner1 −, centre +, centre −.

    (Taking the corners themselves joined the piece to the band along one edge only: a
    knife-edge joint, 0.02 mm walls on the band's face. Without the offsets along the
    tangent the link tapered to the section's plane, zero thickness where it met the
    band: on a carve-aware 1R the arms measured 0.03–0.6 mm where they enter the bands,
    and a morphological opening by 0.65 mm cut both bands off.)"""
    centre = sec.mean(axis=0)
    d = centre - corners
    inner = corners + d / np.linalg.norm(d, axis=1, keepdims=True)
    t = ps.t1[i] * float(np.linalg.norm(v))
    if float(np.dot(t, v)) < 0:
        t = -t
    return np.concatenate([inner + t, inner - t, [centre + t, centre - t]])


def _radial_frame(c: np.ndarray, half_width: float) -> tuple[np.ndarray, np.ndarray]:
    """The horizontal unit vector from the driver axis towards c, and the tangential
    vector of length `half_width` beside it (a link's half width)."""
    u = np.array([c[0], c[1], 0.0]) / max(float(np.linalg.norm(c[:2])), 1e-9)
    return u, np.cross([0, 0, 1.0], u) * half_width


def spoke_points(ps: PairSamples, i: int, z_axis: float, prm: GeometryParams) -> np.ndarray:
    """One spoke (10 points, one convex piece): a `spoke_width_mm` square on the driver
    axis at height `z_axis` (its two ends on either side of the radial plane through c1[i],
    first the +v pair, then the −v pair) joined to the band section's two deep corners
    (`_band_end`, 6 points)."""
    sec = sweeps.driver_section_points(
        ps, i, prm.band_depth_mm, prm.band_over_mm, prm.band_width_mm
    )
    w = prm.spoke_width_mm / 2
    axis = np.array([[0, 0, z_axis - w], [0, 0, z_axis + w]])
    _, v = _radial_frame(ps.c1[i], w)
    return np.concatenate([axis + v, axis - v, _band_end(ps, i, sec, sec[:2], v)])


@dataclass
class Cup:
    """The driver as a cup over the follower (driver frame, mm): a cylindrical wall of
    radii r_in..r_out around the driver axis, from z_bottom to z_top + web, closed at the
    top by web arms to the hub; bands hang from the wall on short arms. Used where the
    follower's swept body separates the bands from the axis (see `choose_links`)."""

    r_in: float
    r_out: float
    z_bottom: float
    z_top: float
    web: float


def plan_cup(
    mech: dict[str, Any], pairs: list[PairSamples], carve: Pieces, prm: GeometryParams
) -> Cup:
    """A cup clear of the swept follower: its wall 1 mm outside the farthest reach of the
    follower's clearance-grown pieces from the driver axis, its web 1 mm above their
    highest point (over 360 poses), its wall down to a band width under the lowest c1
    (as low as the hub)."""
    rel = relative_poses(mech, np.arange(360) / 360)
    pts = np.concatenate(carve.points)
    # a pose maps the points affinely, and the distance from the axis and the height are
    # convex functions, so their largest values over the pieces are at vertices of the
    # hull of all points, at every pose (exact; figure_eight_3r: 2.71 s → 0.03 s)
    pts = pts[ConvexHull(pts).vertices]
    r_max, z_max = 0.0, -np.inf
    for c in range(0, len(rel), 30):
        q = np.matmul(pts[None], rel[c : c + 30, :3, :3].transpose(0, 2, 1))
        q += rel[c : c + 30, None, :3, 3]
        r_max = max(r_max, float(np.linalg.norm(q[..., :2], axis=-1).max()))
        z_max = max(z_max, float(q[..., 2].max()))
    r_in = r_max + 1.0
    z_bottom = hub_z_range(pairs, prm)[0]
    return Cup(r_in, r_in + prm.cup_wall_mm, z_bottom, z_max + 1.0, prm.cup_web_mm)


def bands_clear_of_post(pairs: list[PairSamples], prm: GeometryParams, d_x: float) -> bool:
    """3R: do the driver's curves c1 all stay inside the circle about the driver axis that
    a post of `joint_pin_d_mm` (plus the clearance) standing at the pivot, d_x from the
    axis, keeps clear of, with half a band's width to spare? Then the hub, spokes and
    bands sweep a solid of revolution that leaves the post its way to the ball
    (`mpcmech synth --c1-radius-max-mm`; the band's depth runs from c1 into the driver,
    so its width is what reaches out)."""
    reach = max(float(np.linalg.norm(ps.c1[:, :2], axis=1).max()) for ps in pairs)
    return reach + prm.band_width_mm / 2 < d_x - prm.joint_pin_d_mm / 2 - prm.clearance_mm


def arm_points(ps: PairSamples, i: int, cup: Cup, prm: GeometryParams) -> np.ndarray:
    """One arm from the cup's wall to band k at sample i (10 points, one convex piece, in
    `spoke_points`' order): a `spoke_width_mm`-wide end in the middle of the wall joined
    to the band at its section's two corners farthest from the axis (`_band_end`). The
    wall end is level with the band end (the corners 1 mm inside), so the arm's faces
    enter the band's face across it; at the corners' own heights the arm's top and
    bottom crossed the band's faces at a shallow angle, a wedge 0.5 mm thin."""
    sec = sweeps.driver_section_points(
        ps, i, prm.band_depth_mm, prm.band_over_mm, prm.band_width_mm
    )
    outer = sec[np.argsort(np.linalg.norm(sec[:, :2], axis=1))[-2:]]
    u, v = _radial_frame(ps.c1[i], prm.spoke_width_mm / 2)
    end = _band_end(ps, i, sec, outer, v)
    rm = 0.5 * (cup.r_in + cup.r_out)
    wall = np.array([rm * u + [0, 0, 0.5 * (end[j, 2] + end[j + 2, 2])] for j in (0, 1)])
    return np.concatenate([wall + v, wall - v, end])


def cup_wall(cup: Cup) -> m3.Manifold:
    """The cup's cylindrical wall (a manifold ring; not convex, so not a piece)."""
    z1 = cup.z_top + cup.web
    return cylinder_z(cup.r_out, cup.z_bottom, z1, seg=192) - cylinder_z(
        cup.r_in, cup.z_bottom - 1, z1 + 1, seg=192
    )


def cup_web(cup: Cup, prm: GeometryParams, n_web: int = 3) -> list[np.ndarray]:
    """The cup's web arms from the hub to the wall (convex point sets)."""
    z1 = cup.z_top + cup.web
    w = prm.cup_web_width_mm / 2
    x1 = float(np.sqrt(cup.r_out**2 - w**2)) - 0.05
    web = []
    for a in np.deg2rad(90.0 + np.arange(n_web) * 360.0 / n_web):
        rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        g = np.array(np.meshgrid([0.0, x1], [-w, w], [cup.z_top, z1])).reshape(3, -1).T
        g[:, :2] = g[:, :2] @ rot.T
        web.append(g)
    return web


def default_spokes(pairs: list[PairSamples], prm: GeometryParams) -> list[tuple[int, int, float]]:
    """`spokes_per_band` radial spokes per band, evenly spaced around the driver axis at
    the band's own height (k, sample, z on the axis)."""
    out = []
    for k, ps in enumerate(pairs):
        ang = np.arctan2(ps.c1[:, 1], ps.c1[:, 0])
        for j in range(prm.spokes_per_band):
            target = -np.pi + (j + 0.5) * 2 * np.pi / prm.spokes_per_band
            i = int(np.argmin(np.abs(np.angle(np.exp(1j * (ang - target))))))
            out.append((k, i, float(ps.c1[i, 2])))
    return out


SWEPT_POSES = 90  # the least driver angles at which the link choice tests the swept follower
# The most a point of the follower may move (driver frame) between two tested angles.
# A thinner feature can pass a point between two angles unseen: the thinnest grown
# features are 2.8 mm (plate 2.4 mm, ridge 2 × 1.4 mm, + 2 × 0.2 mm clearance). At 90 angles
# the 15 mm/unit fig11 1R moved up to 8.4 mm per step, and the links rated unhit were
# all cut through by the printed carve (11 of 11 pieces left apart, 2026-12-23).
SWEPT_STEP_MM = 2.4


def swept_poses(
    mech: dict[str, Any], carve: Pieces, step_mm: float = SWEPT_STEP_MM, least: int = SWEPT_POSES
) -> int:
    """How many driver angles (a multiple of `least`) keep every point of the follower's
    carve pieces within `step_mm` of where it was at the previous angle (driver frame).
    Measured at 360 angles, the step shrinking in proportion to the angle between tests.
    A rigid motion moves a convex piece's points farthest at one of its vertices; only
    the pieces that could hold the largest step are moved vertex by vertex: from one pose
    (R, t) to the next, a point c + u of a piece's bounding sphere (|u| ≤ r) moves at most
    |ΔR c + Δt| + ‖ΔR‖ r, with ‖ΔR‖ = 2 sin(θ/2) for the angle θ of the relative
    rotation, and a piece whose bound is under the step of some piece's first vertex is
    passed over."""
    cen, rad = carve.bounds()
    rel = relative_poses(mech, np.arange(361) / 360)
    d_r = rel[1:, :3, :3] - rel[:-1, :3, :3]
    d_t = rel[1:, :3, 3] - rel[:-1, :3, 3]

    def steps(x: np.ndarray) -> np.ndarray:
        """(len(x),) the largest step of each point."""
        return np.linalg.norm(np.einsum("pij,nj->pni", d_r, x) + d_t[:, None], axis=2).max(0)

    rot = np.einsum("pji,pjk->pik", rel[:-1, :3, :3], rel[1:, :3, :3])  # Rₐᵀ Rₐ₊₁
    cos = np.clip((np.trace(rot, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    norm = 2.0 * np.sin(0.5 * np.arccos(cos))  # ‖Rₐ₊₁ − Rₐ‖₂ = ‖Rₐᵀ Rₐ₊₁ − I‖₂
    bound = steps(cen) + float(norm.max()) * rad
    step = float(steps(np.array([p[0] for p in carve.points])).max())  # a lower bound
    for j in np.flatnonzero(bound > step):
        step = max(step, float(steps(carve.points[j]).max()))
    need = int(np.ceil(360 * step / step_mm))
    return least * max(1, -(-need // least))


class SweptBody:
    """Is a driver-frame point ever inside the follower (grown by the clearance) during
    the motion? Each point is taken into the follower frame at each of `poses` driver
    angles and tested against the follower's grown convex pieces.

    The test is exact (the half-space test of the hulls) but made cheap by a voxel
    classification of the follower frame, built once: a voxel whose circumscribed ball
    lies inside a piece is *in*, one whose ball misses every piece is *out*, and only the
    points in the remaining *boundary* voxels get the half-space test (against the pieces
    whose bounding spheres hold them). For a convex piece, max over its faces of the
    signed plane distance m(x) bounds the distance to it: m ≥ r means the ball of radius
    r at x misses it, m ≤ −r that the ball is inside. figure_eight_3r, 90 poses:
    `choose_links` 12.8 → 6.1 s with the same links chosen."""

    def __init__(
        self, mech: dict[str, Any], carve: Pieces, poses: int, voxel_mm: float = 0.4
    ) -> None:
        self.rel = relative_poses(mech, np.arange(poses) / poses)
        self.cen, self.rad = carve.bounds()
        eq = [ConvexHull(p).equations for p in carve.points]
        self.normals = [np.ascontiguousarray(e[:, :3].T) for e in eq]  # (3, F) per piece
        self.offsets = [np.ascontiguousarray(e[:, 3]) for e in eq]
        self._classify(carve, voxel_mm)

    def _classify(self, carve: Pieces, h: float) -> None:
        """The voxel states (0 out, 1 boundary, 2 in) over the pieces' bounding box."""
        r = 0.5 * np.sqrt(3.0) * h  # a voxel's circumscribed radius
        lo = np.min([p.min(axis=0) for p in carve.points], axis=0) - 2 * h
        hi = np.max([p.max(axis=0) for p in carve.points], axis=0) + 2 * h
        shape = np.ceil((hi - lo) / h).astype(int) + 1
        state = np.zeros(shape, np.uint8)
        for pts, nrm, off in zip(carve.points, self.normals, self.offsets, strict=True):
            i0 = np.maximum(np.floor((pts.min(axis=0) - r - lo) / h).astype(int), 0)
            i1 = np.minimum(np.ceil((pts.max(axis=0) + r - lo) / h).astype(int) + 1, shape)
            axes = [lo[a] + h * np.arange(i0[a], i1[a]) for a in range(3)]
            g = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)
            g3 = g.reshape(-1, 3)
            step = max(1, 2_000_000 // nrm.shape[1])  # rows per product: ≤ 16 MB temporaries
            m = np.concatenate(
                [(g3[a : a + step] @ nrm + off).max(axis=1) for a in range(0, len(g3), step)]
            ).reshape(g.shape[:3])
            box = state[i0[0] : i1[0], i0[1] : i1[1], i0[2] : i1[2]]
            np.maximum(box, np.where(m <= -r, 2, np.where(m < r, 1, 0)).astype(np.uint8), out=box)
        self.lo, self.h, self.state = lo, h, state

    def _state(self, q: np.ndarray) -> np.ndarray:
        """Voxel state of follower-frame points q (M,3); 0 outside the grid."""
        idx = np.rint((q - self.lo) / self.h).astype(np.int64)
        ok = ((idx >= 0) & (idx < self.state.shape)).all(axis=1)
        out = np.zeros(len(q), np.uint8)
        i = idx[ok]
        out[ok] = self.state[i[:, 0], i[:, 1], i[:, 2]]
        return out

    def _hits(self, q: np.ndarray, near: list[list[int]], pieces: range) -> list[np.ndarray]:
        out = []
        for c in pieces:
            idx = near[c]
            if idx:
                idx = np.asarray(idx)
                inner = (q[idx] @ self.normals[c] <= -self.offsets[c]).all(axis=1)
                out.append(idx[inner])
        return out

    def _exact(self, q: np.ndarray) -> np.ndarray:
        """The half-space test of follower-frame points q (M,3) against every piece whose
        bounding sphere holds them."""
        inside = np.zeros(len(q), bool)
        if not len(q):
            return inside
        # an unbalanced tree builds 2× faster here and answers these queries as fast
        qtree = cKDTree(q, balanced_tree=False, compact_nodes=False)
        near = qtree.query_ball_point(self.cen, self.rad, workers=2)
        # the half-space tests are matrix products (no GIL): the pieces split over 2 threads
        n = len(self.cen)
        halves = (range(0, n, 2), range(1, n, 2))
        with ThreadPoolExecutor(2) as pool:
            hits = [
                h for part in pool.map(lambda ps: self._hits(q, near, ps), halves) for h in part
            ]
        if hits:
            inside[np.concatenate(hits)] = True
        return inside

    def inside(self, pts: np.ndarray, which: slice | np.ndarray | None = None) -> np.ndarray:
        """(poses, len(pts)) bool: the point lies inside the follower at that pose (at the
        poses `which` selects only, if given)."""
        rel = self.rel if which is None else self.rel[which]
        r, t = rel[:, :3, :3], rel[:, :3, 3]
        q = np.matmul(pts[None, :, :] - t[:, None, :], r).reshape(-1, 3)  # qᵢ = Σⱼ rⱼᵢ xⱼ
        state = self._state(q)
        inside = state == 2
        edge = np.flatnonzero(state == 1)
        inside[edge] = self._exact(q[edge])
        return inside.reshape(len(rel), len(pts))


def link_sweep(
    swept: SweptBody, links: list[np.ndarray], poses: np.ndarray | None = None
) -> tuple[list[int], list[bool]]:
    """Per link (10 points, `spoke_points` / `arm_points`): how many (fill point, pose)
    pairs the swept follower holds, and whether it cuts the link through: some section of
    the fill (its 4 corners, 4 edge midpoints and centre) lies inside the follower at one
    pose or another, every point of it. At all of `swept`'s poses, or at `poses` (indices)
    only. Tested in batches of 64 links (one KD-tree per batch: the per-piece queries,
    not the points, are the cost)."""
    hits: list[int] = []
    cut: list[bool] = []
    for b in range(0, len(links), 64):
        fills = [_spoke_fill(p[:2], p[2:4], p[4:8], step=1.5) for p in links[b : b + 64]]
        pts = np.concatenate(fills)
        inside = swept.inside(pts) if poses is None else swept.inside(pts, poses)
        ends = np.cumsum([len(f) for f in fills])
        for h in np.split(inside, ends[:-1], axis=1):
            hits.append(int(h.sum()))
            # _spoke_fill's rows: 9 points per section along the link
            cut.append(bool(h.any(axis=0).reshape(-1, 9).all(axis=1).any()))
    return hits, cut


def first_poses(swept: SweptBody) -> np.ndarray:
    """`SWEPT_POSES` of the swept body's poses, evenly spread: the first, cheap test of
    many candidate links. A link cut through at some of the poses is cut at all of them,
    so only those it leaves whole need the test at all poses (`link_sweep`)."""
    n = len(swept.rel)
    return np.arange(0, n, max(1, n // SWEPT_POSES))


def _band_section_fill(ps: PairSamples, prm: GeometryParams) -> np.ndarray:
    """(N, 35, 3): a 5 × 7 grid over each band section (driver frame)."""
    nn, bb = sweeps.driver_frames(ps)
    uu, vv = np.meshgrid(
        np.linspace(-prm.band_depth_mm, prm.band_over_mm, 5),
        np.linspace(-prm.band_width_mm / 2, prm.band_width_mm / 2, 7),
    )
    return (
        ps.c1[:, None, :]
        + uu.reshape(-1)[None, :, None] * nn[:, None, :]
        + vv.reshape(-1)[None, :, None] * bb[:, None, :]
    )


def _runs(keep: np.ndarray) -> list[np.ndarray]:
    """Maximal circular runs of True in `keep`, as index arrays."""
    n = len(keep)
    if keep.all():
        return [np.arange(n)]
    start = int(np.argmin(keep))  # a False: runs do not wrap past it
    out, cur = [], []
    for j in range(1, n + 1):
        i = (start + j) % n
        if keep[i]:
            cur.append(i)
        elif cur:
            out.append(np.array(cur))
            cur = []
    if cur:
        out.append(np.array(cur))
    return out


def choose_links(
    mech: dict[str, Any],
    pairs: list[PairSamples],
    carve: Pieces,
    prm: GeometryParams,
    cup: Cup | None = None,
    poses: int | None = None,
    swept: SweptBody | None = None,
) -> tuple[list[tuple[str, int, int, float]], list[dict[str, Any]]]:
    """Spokes (to the hub) or arms (to the cup's wall) where the carve leaves them and the
    band whole. Returns (kind, band, sample, z on the axis) per link, and a report.

    The carve can cut a band into pieces (measured on a 1R: the follower's connectors,
    on its own axis, sweep a ring of radius d_x through every band that crosses it, and
    each cut-off piece was a separate body). So each band's sections are first tested
    against the swept follower (`SweptBody`): a sample whose section keeps < 20 % of its
    points is a cut, and every run between cuts gets its own spokes, as many as its share
    of `spokes_per_band` (at least one; runs under 3° are left out and reported).
    Candidates along a run (every ~4°) go to three heights on the hub (the band's own, and
    the hub's two ends: slanted under or over the follower) and are scored by how often
    points along them lie inside the swept follower; the least hit ones, spread along the
    run, are kept. With a `cup`, arms from the cup's wall are candidates too, and win
    where they are hit less (ties go to spokes). The follower's column (connectors on its
    axis, the post, the joint) sweeps a ring of radius d_x around the driver axis over the
    column's whole height; bands outside that ring cannot reach the hub (measured on all
    three examples: the hub side ended at d_x − 2 mm, the bands began at d_x + 1)."""
    # the caller's, if built (same carve)
    swept = swept or SweptBody(mech, carve, poses or swept_poses(mech, carve))
    zmin, zmax = hub_z_range(pairs, prm)
    w = prm.spoke_width_mm / 2
    chosen: list[tuple[str, int, int, float]] = []
    report: list[dict[str, Any]] = []

    first = first_poses(swept)

    def score(links: list[np.ndarray]) -> list[tuple[tuple[bool, int], float]]:
        """((cut through, hits), length) per link at the first poses: uncut links first,
        then the least hit."""
        lengths = [float(np.linalg.norm(p[4:8].mean(0) - p[:4].mean(0))) for p in links]
        hits, cut = link_sweep(swept, links, first)
        return list(zip(zip(cut, hits, strict=True), lengths, strict=True))

    for k, ps in enumerate(pairs):
        n = len(ps.c1)
        sec = _band_section_fill(ps, prm)
        left = ~swept.inside(sec.reshape(-1, 3)).any(axis=0).reshape(n, -1)
        keep = left.mean(axis=1) >= 0.2
        ang = np.arctan2(ps.c1[:, 1], ps.c1[:, 0])
        step = max(1, n // 90)
        for run in _runs(keep):
            entry: dict[str, Any] = {"band": k, "samples": [int(run[0]), int(run[-1])]}
            if len(run) < max(2, n // 120):
                entry["spokes"] = []
                report.append(entry)
                continue
            keys, pts = [], []
            for i in run[::step]:
                for z_axis in (float(ps.c1[i, 2]), zmin + w + 0.5, zmax - w - 0.5):
                    keys.append((0, int(i), z_axis))
                    pts.append(spoke_points(ps, int(i), z_axis, prm))
                if cup is not None:
                    keys.append((1, int(i), float("nan")))
                    pts.append(arm_points(ps, int(i), cup, prm))
            cands = [
                (rank, kind, length, i, z, j)
                for j, ((kind, i, z), (rank, length)) in enumerate(
                    zip(keys, score(pts), strict=True)
                )
            ]
            want = max(1, int(round(prm.spokes_per_band * len(run) / n)))
            # spread: the run split into `want` equal parts, the best candidate in each
            pos = {int(i): j for j, i in enumerate(run)}
            picked = []
            for part in range(want):
                inpart = [c for c in cands if pos[c[3]] * want // len(run) == part]
                if not inpart:
                    continue
                mid = (part + 0.5) * len(run) / want
                # not cut through, least hit, then spokes before arms, then nearest the middle
                inpart.sort(key=lambda c: (c[0], c[1], abs(pos[c[3]] - mid)))
                # in that order, the first whole at all poses (8 tested at a time; those cut
                # at the first poses are cut at all); if none is, the first of the order
                whole = [c for c in inpart if not c[0][0]]
                choice = ((True, inpart[0][0][1]), *inpart[0][1:5])
                for b in range(0, len(whole), 8):
                    batch = whole[b : b + 8]
                    hits, cut = link_sweep(swept, [pts[c[5]] for c in batch])
                    ok = [q for q in range(len(batch)) if not cut[q]]
                    if ok:
                        choice = ((False, hits[ok[0]]), *batch[ok[0]][1:5])
                        break
                picked.append(choice)
            kinds = ("spoke", "arm")
            entry["spokes"] = [
                {
                    "kind": kinds[kind],
                    "sample": i,
                    "angle_deg": float(np.degrees(ang[i])),
                    "z_axis_mm": None if kind else z_axis,
                    "length_mm": length,
                    "swept_hits": rank[1],
                    "cut_through_by_sweep": rank[0],
                }
                for rank, kind, length, i, z_axis in picked
            ]
            chosen += [(kinds[kind], k, i, z_axis) for _, kind, _, i, z_axis in picked]
            report.append(entry)
    return chosen, report


def plan_driver(
    pairs: list[PairSamples],
    prm: GeometryParams,
    links: list[tuple[str, int, int, float]] | None = None,
    cup: Cup | None = None,
) -> tuple[Pieces, np.ndarray, dict]:
    """Driver bands (hulls of consecutive rectangles along c1), links (`links`: (kind,
    band, sample, z on the axis), kind "spoke" or "arm"; default `default_spokes`), hub,
    flange and the cup's web arms as convex pieces (driver frame), plus points filling
    their volume (for the carve's prefilter) and the hub's dimensions. The cup's wall,
    not convex, is added by `build_parts` (`cup_wall`)."""
    pieces = Pieces()
    fill = []
    for k, ps in enumerate(pairs):
        n = len(ps.c1)
        sec = sweeps.driver_section_points(
            ps,
            slice(None),
            prm.band_depth_mm,
            prm.band_over_mm,
            prm.band_width_mm,
            prm.band_chamfer_mm,
        )
        # hulls of 4 consecutive rectangles, stride 2: neighbours overlap in volume
        # (every other piece 0.01 mm larger: no exactly shared faces, see plan_follower)
        secj = sweeps.driver_section_points(
            ps,
            slice(None),
            prm.band_depth_mm + _JITTER,
            prm.band_over_mm + _JITTER,
            prm.band_width_mm + 2 * _JITTER,
            prm.band_chamfer_mm,
        )
        pieces.add(
            [
                (sec if (i // 2) % 2 == 0 else secj)[np.arange(i, i + 4) % n].reshape(-1, 3)
                for i in range(0, n, 2)
            ],
            f"band{k}",
        )
        fill.append(_band_section_fill(ps, prm).reshape(-1, 3))
    zmin, zmax = hub_z_range(pairs, prm)
    if links is None:
        links = [("spoke", k, i, z) for k, i, z in default_spokes(pairs, prm)]
    for kind, k, i, z_axis in links:
        if kind == "arm":
            assert cup is not None
            link = arm_points(pairs[k], i, cup, prm)
        else:
            link = spoke_points(pairs[k], i, z_axis, prm)
        pieces.add(link, kind)
        fill.append(_spoke_fill(link[:2], link[2:4], link[4:8]))
    if cup is not None:
        zmax = max(zmax, cup.z_top + cup.web)
        pieces.add(cup_web(cup, prm), "web")
    hp = prm.horn_params
    z_flange = zmin - hp["flange_t"]
    hub = np.concatenate(
        [_circle_pts(prm.hub_radius_mm, zmin), _circle_pts(prm.hub_radius_mm, zmax)]
    )
    flange = np.concatenate(
        [_circle_pts(hp["flange_d"] / 2, z_flange), _circle_pts(hp["flange_d"] / 2, zmin + 0.01)]
    )
    pieces.add(hub, "hub")
    pieces.add(flange, "flange")
    for p in (hub, flange):
        zz = np.linspace(p[:, 2].min(), p[:, 2].max(), max(2, int(np.ptp(p[:, 2])) + 1))
        rr = np.linspace(0.0, np.linalg.norm(p[0, :2]), 6)
        aa = np.linspace(0, 2 * np.pi, 24, endpoint=False)
        g = np.array(np.meshgrid(rr, aa, zz)).reshape(3, -1).T
        fill.append(np.stack([g[:, 0] * np.cos(g[:, 1]), g[:, 0] * np.sin(g[:, 1]), g[:, 2]], -1))
    return pieces, np.concatenate(fill), {"z": (zmin, zmax), "z_flange": z_flange}


def points_near(mesh: Any, points: np.ndarray, reach_mm: float) -> np.ndarray:
    """Which of `points` lie within `reach_mm` of a trimesh's surface (bool mask; the
    BVH query, `mesh_queries.near_surface`, only for the points inside its grown bounding
    box)."""
    lo, hi = mesh.bounds[0] - reach_mm, mesh.bounds[1] + reach_mm
    cand = np.nonzero(((points >= lo) & (points <= hi)).all(axis=1))[0]
    out = np.zeros(len(points), bool)
    if len(cand):
        out[cand] = near_surface(mesh, points[cand], reach_mm)
    return out


def _contact_samples(
    piece: m3.Manifold, pairs: list[PairSamples], reach_mm: float
) -> list[tuple[int, np.ndarray]]:
    """(pair, sample indices) of the c1 samples within `reach_mm` of a solid."""
    import trimesh

    mesh = piece.to_mesh()
    tm = trimesh.Trimesh(np.asarray(mesh.vert_properties)[:, :3], mesh.tri_verts, process=False)
    out = []
    for k, ps in enumerate(pairs):
        idx = np.nonzero(points_near(tm, ps.c1, reach_mm))[0]
        if len(idx):
            out.append((k, idx))
    return out


def flange_point(z_flange_mm: float, horn: dict[str, Any]) -> np.ndarray:
    """A point in the driver's flange, the material the servo drives (driver frame): on
    the axis, half-way between the top of the horn's bore and the flange's top."""
    return np.array([0.0, 0.0, z_flange_mm + 0.5 * (horn["bore_depth"] + horn["flange_t"])])


def _holds(man: m3.Manifold, p: np.ndarray, size_mm: float = 0.2) -> bool:
    """Whether the point `p` is in `man`'s material (a small cube there meets it)."""
    cube = m3.Manifold.cube((size_mm,) * 3, True).translate(tuple(float(x) for x in p))
    return (man ^ cube).volume() > 0.0


def link_spans(link: m3.Manifold, pts: np.ndarray, end_mm: float = 0.5) -> bool:
    """Whether one body of a carved link (`spoke_points` / `arm_points` order: the hub or
    wall quad first, the band end's corners next) still runs from end to end: its
    vertices reach, along the link, within `end_mm` of both end faces. A link the
    follower's sweep cuts across has no such body and cannot join what it was built for
    (figure_eight_3r: every spoke from the severed cup to the hub)."""
    start, end = pts[:4].mean(axis=0), pts[4:8].mean(axis=0)
    axis = end - start
    length = float(np.linalg.norm(axis))
    axis /= max(length, 1e-12)
    for comp in link.decompose():
        s = (np.asarray(comp.to_mesh().vert_properties)[:, :3] - start) @ axis
        if len(s) and s.min() <= end_mm and s.max() >= length - end_mm:
            return True
    return False


def reattach_pieces(
    driver: m3.Manifold,
    mech: dict[str, Any],
    pairs: list[PairSamples],
    carve: Pieces,
    prm: GeometryParams,
    cup: Cup | None,
    poses: int | None = None,
    attempts: int = 4,
    swept: SweptBody | None = None,
    driven_at: np.ndarray | None = None,
) -> tuple[m3.Manifold, list[dict[str, Any]]]:
    """Join the band pieces the carve cut off, where they carry designed contacts, back to the
    body with one more link each. `choose_links` decides where bands are cut from a sampled
    test (band sections against the swept follower at `swept_poses` angles); the printed
    carve can cut elsewhere too (rocker_slide_1r1t: three pieces of 20-654 mm³ carrying
    19-37 contact samples each, one behind an arm the carve cut). For each such piece,
    spokes (three heights) and arms (with a cup) from its contact samples are scored against
    the swept follower as in `choose_links`; the least hit one is built, carved on its own
    by the follower's sweep near it (`carve_cutter` on the link's fill points), and kept if
    the piece is then part of the main body (else the next of `attempts` is tried). Pieces
    without contacts are left to `export.drop_free_shreds`. The body the others are joined
    to is the one the servo drives, the one holding `driven_at` (a point in the flange),
    else the largest: on figure_eight_3r the follower's sweep cut the hub itself, and the
    largest body (the cup with most bands, 71 687 mm³) was the one off the servo. Returns
    the driver and a report per piece."""
    comps = driver.decompose()
    if len(comps) <= 1:
        return driver, []
    vols = np.array([c.volume() for c in comps])
    main = int(np.argmax(vols))
    at = [] if driven_at is None else [i for i, c in enumerate(comps) if _holds(c, driven_at)]
    if at:
        main, p_main = at[0], np.asarray(driven_at, float)
    else:  # a vertex of the main body (`_holds`' small cube there meets it)
        p_main = np.asarray(comps[main].to_mesh().vert_properties[0, :3], float)
    reach = prm.clearance_mm + 0.05
    zmin, zmax = hub_z_range(pairs, prm)
    w = prm.spoke_width_mm / 2
    heights = np.linspace(zmin + w + 0.5, zmax - w - 0.5, 7)  # spoke ends on the hub
    out, report = driver, []
    apart: list[tuple[dict[str, Any], np.ndarray]] = []  # pieces left apart, a point in each
    grown: SweptBody | None = None
    for ic, comp in enumerate(comps):
        if ic == main or vols[ic] <= 0:
            continue
        carried = _contact_samples(comp, pairs, reach)
        if not carried or vols[ic] < UNPRINTABLE_MM3:  # left to drop_free_shreds
            continue
        swept = swept or SweptBody(mech, carve, poses or swept_poses(mech, carve))
        cands = []
        for k, idx in carried:
            for i in idx[:: max(1, len(idx) // 12)]:
                i = int(i)
                for z_axis in (float(pairs[k].c1[i, 2]), *heights):
                    cands.append(("spoke", k, i, z_axis, spoke_points(pairs[k], i, z_axis, prm)))
                if cup is not None:
                    cands.append(("arm", k, i, float("nan"), arm_points(pairs[k], i, cup, prm)))
        # a link joins only if its other end (on the axis, or in the cup's wall: its first
        # four points) is in the main body: the hub or the cup can be on either side of a
        # cut (figure_eight_3r: the cup, off the servo, came with the piece)
        ends: dict[tuple[float, ...], bool] = {}

        def reaches_main(pts: np.ndarray, ends=ends) -> bool:
            key = tuple(np.round(pts[:4].mean(axis=0), 3))
            if key not in ends:
                ends[key] = _holds(comps[main], np.asarray(key))
            return ends[key]

        cands = [c for c in cands if reaches_main(c[4])]
        p_piece = np.asarray(comp.to_mesh().vert_properties[0, :3], float)
        # at the first poses (`first_poses`), then, in the order of their hits there, the
        # links left whole at all poses, 8 at a time, until `attempts` are found
        per, cut = link_sweep(swept, [c[4] for c in cands], first_poses(swept))
        order, tested_all = [], 0
        whole = [int(j) for j in np.argsort(per, kind="stable") if not cut[int(j)]]
        for b in range(0, len(whole), 8):
            batch = whole[b : b + 8]
            tested_all += len(batch)
            hits, cut_all = link_sweep(swept, [cands[j][4] for j in batch])
            for j, h, c in zip(batch, hits, cut_all, strict=True):
                per[j], cut[j] = h, c
            order += [j for j, c in zip(batch, cut_all, strict=True) if not c]
            if len(order) >= attempts:
                break
        entry: dict[str, Any] = {
            "piece_mm3": float(vols[ic]),
            "contact_samples": int(sum(len(idx) for _, idx in carried)),
            "pairs": [k for k, _ in carried],
            "candidates": len(cands),
            # the sampled sweep cuts these through (`link_sweep`): not tried (a lower
            # bound once `attempts` whole ones were found: the rest were not tested at
            # all poses)
            "cut_through_by_sweep": int(sum(cut)),
            "tested_at_all_poses": tested_all,
            "tried": [],
            "joined": False,
        }
        # the least hit first; a link the carve cuts through does not join: try the next
        for best in order[:attempts]:
            kind, k, i, z_axis, pts = cands[best]
            fill = _spoke_fill(pts[:2], pts[2:4], pts[4:8])
            cutters, _, _ = carve_cutter(mech, carve, fill, link_carve_params(prm))
            link = m3.Manifold.batch_boolean([hull(pts), *cutters], m3.OpType.Subtract)
            severed = not link_spans(link, pts)
            joined = False
            if not severed:  # else the union with the driver (~1 s) cannot join them
                trial = union([out, link])
                # joined: the trial's body that holds a point of the main body holds one of
                # the piece too (point tests: intersecting the bodies costs ~1 s each)
                body = [c for c in trial.decompose() if _holds(c, p_main)]
                joined = bool(body) and _holds(body[0], p_piece)
            entry["tried"].append(
                {
                    "kind": kind,
                    "band": k,
                    "sample": i,
                    "z_axis_mm": None if kind == "arm" else float(z_axis),
                    "swept_hits": per[best],
                    "severed": severed,
                    "joined": bool(joined),
                }
            )
            if joined:
                out, entry["joined"] = trial, True
                break
        if not entry["joined"] and prm.bent_links:
            if grown is None:  # the follower grown by a link's radius, swept
                r_link = prm.spoke_width_mm / 2
                grown = SweptBody(
                    mech,
                    Pieces([dilate(q, r_link) for q in carve.points], list(carve.feature)),
                    len(swept.rel),
                    voxel_mm=0.6,
                )
            trial, entry["routed"] = _routed_link(
                out, comp, carried, pairs, prm, cup, mech, carve, grown, p_main, p_piece
            )
            if trial is not None:
                out, entry["joined"] = trial, True
        report.append(entry)
        if not entry["joined"]:
            apart.append((entry, p_piece))
    if prm.drop_cut_off and apart:
        out = _without_pieces(out, apart, p_main)
    return out, report


def _routed_link(
    driver: m3.Manifold,
    piece: m3.Manifold,
    carried: list[tuple[int, np.ndarray]],
    pairs: list[PairSamples],
    prm: GeometryParams,
    cup: Cup | None,
    mech: dict[str, Any],
    carve: Pieces,
    grown: SweptBody,
    p_main: np.ndarray,
    p_piece: np.ndarray,
) -> tuple[m3.Manifold | None, dict[str, Any]]:
    """A bent link (`link_routes`) from a cut-off piece to the hub or the cup's wall: the
    driver with it if it joins the piece to the body holding `p_main`, else None; and a
    report. Its path starts inside the piece (`_points_in`; the search keeps the starts
    out of the grown follower) and keeps its centre line out of the follower grown by the
    link's radius (`grown`), so the carve leaves it whole; it is still carved like any
    link. (Starting at the band sections' centres of the piece's contact samples left
    none on the 1R1T's 150 mm³ pieces: the grown follower reaches them all.)"""
    r_link = prm.spoke_width_mm / 2
    zmin, zmax = hub_z_range(pairs, prm)
    starts = _points_in(piece)
    hub_r = prm.hub_radius_mm - 0.5

    def is_goal(x: np.ndarray) -> np.ndarray:
        r = np.hypot(x[:, 0], x[:, 1])
        goal = (r < hub_r) & (x[:, 2] > z_lo) & (x[:, 2] <= z_hi)
        if cup is not None:
            goal |= (
                (r > cup.r_in + 0.3)
                & (r < cup.r_out - 0.3)
                & (x[:, 2] > cup.z_bottom + r_link)
                & (x[:, 2] < cup.z_top)
            )
        return goal

    def cost_to_go(x: np.ndarray) -> np.ndarray:
        r = np.hypot(x[:, 0], x[:, 1])
        dz = np.maximum(zmin - x[:, 2], 0.0) + np.maximum(x[:, 2] - zmax, 0.0)
        d = r + dz
        if cup is not None:
            d = np.minimum(d, np.abs(r - 0.5 * (cup.r_in + cup.r_out)))
        return d

    # the path keeps above the hub's foot: below it are the flange and the support's servo
    # mount, which the follower's sweep does not show (the round-loop 1R's bent links
    # first ran 6 mm under the flange, into the support). Above, it may pass over the
    # follower's highest point (+ 2 mm), and the hub is then raised to meet it.
    cen, rad = carve.bounds()
    rel = grown.rel
    top = float((np.einsum("pj,nj->pn", rel[:, 2, :3], cen) + rel[:, 2, 3:4]).max() + rad.max())
    z_lo, z_hi = zmin + r_link, max(zmax - r_link, top + 2.0 + r_link)
    space = link_routes.Bounded(grown, z_lo, z_hi)
    t0 = time.perf_counter()
    stats: dict[str, Any] = {}
    chain = link_routes.search_path(
        space, starts, is_goal, cost_to_go, budget=prm.link_route_budget, stats=stats
    )
    info: dict[str, Any] = {"starts": int(len(starts)), "path": chain is not None, **stats}
    if chain is None:
        info["search_s"] = time.perf_counter() - t0
        return None, info
    line = link_routes.shorten(space, chain)
    info.update(
        corners=np.round(line, 3).tolist(),
        length_mm=float(np.linalg.norm(np.diff(line, axis=0), axis=1).sum()),
        search_s=time.perf_counter() - t0,
    )
    segs = thick_polyline(line, r_link)
    fills = [_tube_fill(a, b, r_link) for a, b in zip(line[:-1], line[1:], strict=True)]
    end = line[-1]
    if np.hypot(end[0], end[1]) < hub_r and end[2] > zmax - r_link:
        # the path meets the axis over the hub: the hub goes up to it, if the follower's
        # sweep leaves that column free
        riser = np.concatenate(
            [
                _circle_pts(prm.hub_radius_mm, zmax - 1.0),
                _circle_pts(prm.hub_radius_mm, end[2] + r_link),
            ]
        )
        column = _tube_fill(
            np.array([0.0, 0.0, zmax]), np.array([0.0, 0.0, end[2]]), prm.hub_radius_mm
        )
        info["hub_raised_to_mm"] = float(end[2] + r_link)
        if link_routes.blocked(grown, column).any():
            info["joined"] = False
            info["hub_column_swept"] = True
            return None, info
        segs.append(riser)
        fills.append(column)
    cutters, _, _ = carve_cutter(mech, carve, np.concatenate(fills), link_carve_params(prm))
    link = m3.Manifold.batch_boolean([union([hull(q) for q in segs]), *cutters], m3.OpType.Subtract)
    trial = union([driver, link])
    body = [c for c in trial.decompose() if _holds(c, p_main)]
    info["joined"] = bool(body) and _holds(body[0], p_piece)
    return (trial if info["joined"] else None), info


def _points_in(piece: m3.Manifold, most: int = 20_000) -> np.ndarray:
    """Points of a grid (0.75 mm, coarser if the bounding box would hold more than `most`)
    that lie inside the solid: per grid layer, the even-odd rule on the solid's slice at
    that height. (trimesh's ray test, with no embree here, holds every ray's candidate
    triangles at once: on a 14 000 mm³ band piece of figure_eight_3r at 20 mm/unit,
    1 000 rays of it took 8 GB and 20 000 more than 24 GB, 2026-12-24.)"""
    from matplotlib.path import Path as PolyPath

    x0, y0, z0, x1, y1, z1 = piece.bounding_box()
    lo, hi = np.array([x0, y0, z0]), np.array([x1, y1, z1])
    h = max(0.75, float(np.prod(hi - lo) / most) ** (1 / 3))
    axes = [np.arange(lo[a] + h / 2, hi[a], h) for a in range(3)]
    gx, gy = np.meshgrid(axes[0], axes[1], indexing="ij")
    xy = np.column_stack([gx.ravel(), gy.ravel()])
    out = []
    for z in axes[2]:
        inside = np.zeros(len(xy), bool)
        for poly in piece.slice(float(z)).to_polygons():
            inside ^= PolyPath(np.asarray(poly)).contains_points(xy)
        if inside.any():
            out.append(np.column_stack([xy[inside], np.full(int(inside.sum()), z)]))
    return np.concatenate(out) if out else np.zeros((0, 3))


def _tube_fill(a: np.ndarray, b: np.ndarray, r: float, step: float = 0.5) -> np.ndarray:
    """Points filling a tube of radius r around a–b (the carve's prefilter, as
    `_spoke_fill`): the axis and 8 points round it at ≤ `step` mm along it."""
    d = b - a
    u = np.cross(d, [0.0, 0.0, 1.0])
    if np.linalg.norm(u) < 1e-9 * max(float(np.linalg.norm(d)), 1.0):
        u = np.cross(d, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(d / np.linalg.norm(d), u)
    ang = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
    ring = np.concatenate(
        [[[0.0, 0.0, 0.0]], r * (np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v)]
    )
    s = np.linspace(0.0, 1.0, max(2, int(np.ceil(float(np.linalg.norm(d)) / step)) + 1))
    return (a + s[:, None, None] * d + ring[None]).reshape(-1, 3)


def _without_pieces(
    driver: m3.Manifold, apart: list[tuple[dict[str, Any], np.ndarray]], p_main: np.ndarray
) -> m3.Manifold:
    """`GeometryParams.drop_cut_off`: the driver without the bodies that hold a point of a
    piece left apart (never the one holding `p_main`); each such piece's report entry
    gets `dropped`. Pieces without contacts are not in `apart` (`export.drop_free_shreds`
    decides on those)."""
    bodies = driver.decompose()
    keep = [True] * len(bodies)
    for entry, p in apart:
        entry["dropped"] = False
        for b, body in enumerate(bodies):
            if keep[b] and _holds(body, p) and not _holds(body, p_main):
                keep[b], entry["dropped"] = False, True
    if all(keep):
        return driver
    return compose([b for b, k in zip(bodies, keep, strict=True) if k])


def _windows(
    pos: np.ndarray, near: np.ndarray, tol: np.ndarray, brk: np.ndarray | None = None
) -> list[tuple[int, int]]:
    """Pose windows [j0, j1] for one piece: maximal runs of poses where the piece is near,
    split so that its representative points (pos: (P+1,R,3)) stay within tol[j] of the
    chord between the window's end positions (the hull over the window then over-carves
    by at most that much on the inside of the path), and so that no window runs past a
    pose where `brk` is set (a window may end there and the next start there). Greedy:
    each window grows until the next pose would break the bound; the candidate ends are
    tested in blocks, all at once."""
    out = []
    npos = len(near)
    # the first break pose after each pose (npos where none)
    nxt = np.full(npos + 1, npos)
    if brk is not None:
        for j in range(npos - 1, -1, -1):
            nxt[j] = j + 1 if j + 1 < npos and brk[j + 1] else nxt[j + 1]
    # a window may grow to end e (from e - 1) only while the piece is near at e - 1 or e
    grow = np.zeros(npos + 1, bool)
    grow[1:npos] = near[:-1] | near[1:]
    j = 0
    while j < npos - 1:
        if not grow[j + 1]:
            j += 1
            continue
        j0, j1 = j, j + 1
        last = min(npos - 1, int(nxt[j0]))  # the window may not run past this pose
        block = 16
        while j1 + 1 <= last and grow[j1 + 1]:
            # candidate ends e = j1+1 .. stop-1 (the growable run, one block at a time)
            stop = j1 + 1
            while stop < min(last + 1, j1 + 1 + block) and grow[stop]:
                stop += 1
            ends = np.arange(j1 + 1, stop)
            a = pos[j0]
            ab = pos[ends] - a  # (E,R,3)
            mid = pos[j0 + 1 : stop - 1] - a  # (M,R,3): poses strictly inside some window
            w = (
                np.einsum("mri,eri->emr", mid, ab)
                / np.maximum((ab * ab).sum(-1), 1e-12)[:, None, :]
            )
            off = mid[None] - np.clip(w, 0.0, 1.0)[..., None] * ab[:, None]
            d = np.sqrt((off * off).sum(-1)).max(axis=-1)  # (E,M)
            # only the poses before each end count: mid index m ↔ pose j0+1+m < e
            d[np.arange(len(mid))[None, :] >= (ends - j0 - 1)[:, None]] = 0.0
            dev = d.max(axis=1)
            lim = np.minimum.accumulate(tol[j0:stop])[ends - j0]  # min tol[j0..e]
            bad = np.nonzero(dev > lim)[0]
            if len(bad):
                j1 = int(ends[bad[0]]) - 1
                break
            j1 = stop - 1
            block *= 2
        out.append((j0, j1))
        j = j1
    return out


def _key_poses(pos: np.ndarray, tol: float) -> np.ndarray:
    """Indices of the poses of a window (pos: (W,R,3), its representative points) whose
    polyline keeps every other pose's points within `tol` (Douglas-Peucker on the path;
    the ends always). The hull over the key poses then misses the piece at a left-out
    pose by at most `tol`."""
    keep = np.zeros(len(pos), bool)
    keep[[0, -1]] = True
    stack = [(0, len(pos) - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        ab = pos[b] - pos[a]  # (R,3)
        mid = pos[a + 1 : b] - pos[a]  # (M,R,3)
        w = np.clip((mid * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
        d = np.linalg.norm(mid - w[..., None] * ab, axis=-1).max(axis=1)  # (M,)
        m = int(np.argmax(d))
        if d[m] > tol:
            keep[a + 1 + m] = True
            stack += [(a, a + 1 + m), (a + 1 + m, b)]
    return np.nonzero(keep)[0]


@dataclass(frozen=True)
class PlayEnvelope:
    """What `_carve_points` needs to pose a piece inside the follower's play: the joint
    (`play_envelope.joint_of`), the driver-frame inverse and follower poses D⁻¹, M2 at the
    carve poses (P+1, 4, 4), and the play there (rad, mm; P+1)."""

    joint: tuple[str, np.ndarray, np.ndarray]
    dinv: np.ndarray
    m2: np.ndarray
    rot: np.ndarray
    tra: np.ndarray

    def poses(self, j: np.ndarray, scale: float) -> np.ndarray:
        """(len(j)·V, 4, 4) follower → driver at poses j, at every vertex of the play
        envelope shrunk by `scale`."""
        e = play_envelope.joint_displacements(self.joint, scale * self.rot[j], scale * self.tra[j])
        return (self.dinv[j][:, None] @ e @ self.m2[j][:, None]).reshape(-1, 4, 4)


def _posed(q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Points q (V,3) at each of the poses r (J,4,4), stacked: (J·V, 3)."""
    return (np.matmul(q, r[:, :3, :3].transpose(0, 2, 1)) + r[:, None, :3, 3]).reshape(-1, 3)


def _carve_points(
    todo: list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    rel: np.ndarray,
    tols: tuple[tuple[float, float, float], tuple[float, float, float]],
    env: PlayEnvelope | None = None,
    target_too: bool = False,
) -> list[list[tuple[np.ndarray, bool]]]:
    """Per piece (index, points, centre, near[P+1], level[P+1], scale[P+1]): the points
    whose hull is each of its carve windows' cutter (`carve_cutter`), (key poses × hull
    vertices, 3), and whether the window is posed inside the play. tols: the window and
    key-pose tolerances per level (coarse, near a contact, fine). A window where the
    piece's play scale is > 0 at every pose is posed at every vertex of the follower's
    play envelope (`env`) shrunk by the window's least scale, not only at the target
    (rel); `target_too`: such a window is also given at the target poses alone (for a
    carve whose play hulls cut only part of the driver, `carve_driver`)."""
    win_tol, key_tol = (np.asarray(t, float) for t in tols)
    out = []
    for i, p, c, near_i, fine_i, scale_i in todo:
        # representative points: the centre and the three points farthest from it
        far = np.argsort(np.linalg.norm(p - c, axis=1))[-3:]
        rep = np.concatenate([c[None], p[far]])
        pos = np.einsum("jab,rb->jra", rel[:, :3, :3], rep) + rel[:, None, :3, 3]
        tol = win_tol[fine_i]
        # the hull over a window is the hull of the piece's own hull vertices at each pose:
        # the other points only cost time (3-6× fewer points to pose and hull)
        ext = p[ConvexHull(p).vertices]
        windows = []
        # windows end where the play scale turns 0 or stops being 0 (both ends of that
        # step), so that the runs inside the play get windows of their own
        live = scale_i > 0
        brk = None
        if env is not None and live.any():
            turn = np.nonzero(live[1:] != live[:-1])[0]
            brk = np.zeros(len(live), bool)
            brk[turn] = brk[turn + 1] = True
        for w, (j0, j1) in enumerate(_windows(pos, near_i, tol, brk)):
            level = int(fine_i[j0 : j1 + 1].max())
            key = _key_poses(pos[j0 : j1 + 1], float(key_tol[level]))
            r = rel[j0 : j1 + 1][key]
            # scaled by 1 + 3e-4·((i + 2w) mod 4) about its centre (< 0.003 mm): neighbours
            # in space or time never share a face exactly (see plan_follower)
            q = c + (1.0 + 3e-4 * ((i + 2 * w) % 4)) * (ext - c)
            if brk is not None and live[j0 : j1 + 1].all():
                if target_too:
                    windows.append((_posed(q, r), False))
                played = env.poses(j0 + key, float(scale_i[j0 : j1 + 1].min()))
                windows.append((_posed(q, played), True))
            else:
                windows.append((_posed(q, r), False))
        out.append(windows)
    return out


def contact_carrying(plan: FollowerPlan, n_poses: int) -> np.ndarray:
    """(carve pieces, n_poses + 1) bool: the pieces that carry a designed contact at each
    carve pose (the ridge span around the sample of that pose, ± one span); the carve
    takes them with the fine tolerance and never through the play."""
    fine = np.zeros((len(plan.carve.points), n_poses + 1), bool)
    tj = np.arange(n_poses + 1) / n_poses
    for ip, _k, i0, i1, n in plan.carve_spans:
        span = i1 - i0
        ij = (tj * n) % n
        fine[ip] = ((ij - (i0 - span)) % n) <= 3 * span
    return fine


CONTACT_NEAR_MM = 0.5  # carve_cutter: a piece this near an engaged contact: carve_near_mm


def _hull_contact_distance(
    p: np.ndarray,
    rel: np.ndarray,
    rinv: np.ndarray,
    centre: np.ndarray,
    ball: np.ndarray,
    ctree: cKDTree,
) -> np.ndarray:
    """Per pose (rel (J,4,4) follower → driver, rinv its inverse): a lower bound of the
    distance from the convex piece `p` (follower frame) to the nearest engaged contact
    within ball[j] of its centre (inf: none). The bound is the largest signed distance to
    the hull's facet planes, exact where the nearest point of the hull is on a facet,
    less near its edges."""
    eq = ConvexHull(p).equations  # (F, 4): n·x + b ≤ 0 inside, n unit
    cj = centre @ rel[:, :3, :3].transpose(0, 2, 1) + rel[:, :3, 3]
    found = ctree.query_ball_point(cj, ball)
    out = np.full(len(rel), np.inf)
    j = np.repeat(np.arange(len(rel)), [len(f) for f in found])
    if not len(j):
        return out
    q = ctree.data[np.concatenate([np.asarray(f, int) for f in found])]
    qf = np.einsum("nab,nb->na", rinv[j, :3, :3], q) + rinv[j, :3, 3]
    d = (qf @ eq[:, :3].T + eq[:, 3]).max(axis=1)
    np.minimum.at(out, j, np.maximum(d, 0.0))
    return out


PLAY_SUBSTEP_MM = 0.5  # _hull_path_gap: the longest step between sub-poses ...
PLAY_SUBPOSES = 8  # ... and the most sub-poses per carve pose step


def _hull_path_gap(
    p: np.ndarray,
    centre: np.ndarray,
    radius: float,
    relf: np.ndarray,
    rinvf: np.ndarray,
    near: np.ndarray,
    disp: np.ndarray,
    step: np.ndarray,
    ctree: cKDTree,
) -> np.ndarray:
    """(P+1,) for one convex piece `p`: a lower bound of its distance to the nearest
    engaged contact over its path from the pose before to the pose after each carve pose
    (inf where it is not near). relf/rinvf: follower → driver at PLAY_SUBPOSES sub-poses
    per carve pose step and their inverses; step (P,) its points' largest step per carve
    pose step. Each step near the driver is split into k (a power of 2) sub-steps of at
    most PLAY_SUBSTEP_MM, the hull's distance (`_hull_contact_distance`) taken at each
    sub-pose, and less half a sub-step between them (the triangle inequality)."""
    k_max = PLAY_SUBPOSES
    npos = len(near)
    out = np.full(npos, np.inf)
    segs = np.nonzero((near[:-1] | near[1:]) & (np.maximum(disp[:-1], disp[1:]) > 0))[0]
    if not len(segs):
        return out
    want = np.maximum(step[segs] / PLAY_SUBSTEP_MM, 1.0)
    k = np.minimum(2 ** np.ceil(np.log2(want)).astype(int), k_max)
    counts = k + 1
    seg_of = np.repeat(np.arange(len(segs)), counts)
    u = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    idx = segs[seg_of] * k_max + u * (k_max // k[seg_of])
    sub = step[segs] / k  # the largest step between neighbouring sub-poses
    ball = radius + CONTACT_NEAR_MM + np.maximum(disp[segs], disp[segs + 1]) + sub
    hd = _hull_contact_distance(p, relf[idx], rinvf[idx], centre, ball[seg_of], ctree)
    hd = np.minimum(hd, ball[seg_of] - radius)  # none within the ball: at least that far
    seg_gap = np.minimum.reduceat(hd, np.cumsum(counts) - counts) - sub / 2
    np.minimum.at(out, segs, seg_gap)
    np.minimum.at(out, segs + 1, seg_gap)
    return out


def _path_gap(gap: np.ndarray, step: np.ndarray) -> np.ndarray:
    """(M, P+1): the least distance to a contact over a piece's path from the pose before
    to the pose after, from the distances at the poses (gap, lower bounds) and the
    largest step of its points between them (step (M, P)): on a step of length s from a
    point at distance a to one at distance b, no point comes nearer than (a + b − s) / 2
    (triangle inequality)."""
    with np.errstate(invalid="ignore"):  # inf − inf: both far
        seg = (gap[:, :-1] + gap[:, 1:] - step) / 2
    seg[np.isnan(seg)] = np.inf
    out = gap.copy()
    out[:, 1:] = np.minimum(out[:, 1:], seg)
    out[:, :-1] = np.minimum(out[:, :-1], seg)
    return out


def link_carve_params(prm: GeometryParams) -> GeometryParams:
    """The carve settings for a link added to re-join a cut-off band piece: the driver's
    own, but at the target poses only where the play carve is limited to the bands'
    rims (`carve_play_core_mm` > 0: links keep the target carve, `band_rims`)."""
    if prm.carve_play > 0 and prm.carve_play_core_mm > 0:
        return replace(prm, carve_play=0.0)
    return prm


def subtract_batched(body: m3.Manifold, cutters: list[m3.Manifold]) -> m3.Manifold:
    """body minus the union of `cutters`, subtracted in batches of 1000 hulls (in piece
    order, so each batch is a few pieces' whole sweeps): 1.5× faster than one union of all
    of them, the same result."""
    for c in range(0, len(cutters), 1000):
        body = m3.Manifold.batch_boolean([body, *cutters[c : c + 1000]], m3.OpType.Subtract)
        body.num_tri()  # evaluate (manifold is lazy) batch by batch
    return body


def carve_driver(
    driver: m3.Manifold,
    cutters: list[m3.Manifold],
    in_play: np.ndarray,
    zone: m3.Manifold | None = None,
) -> m3.Manifold:
    """The driver less the carve's hulls (`carve_cutter`; in_play marks those posed inside
    the play); with a `zone` (`band_rims`), the play's hulls carve only inside it:
    (D − T − P) ∪ ((D − T) − zone), T the unmarked hulls, P the play's; T must carve
    everything outside the zone (`carve_cutter` gives every play window at its target
    poses too when `carve_play_core_mm` > 0)."""
    if zone is None or not in_play.any():
        return subtract_batched(driver, cutters)
    target = subtract_batched(driver, [c for c, p in zip(cutters, in_play, strict=True) if not p])
    kept = target - zone
    played = subtract_batched(target, [c for c, p in zip(cutters, in_play, strict=True) if p])
    return played + kept


def band_core(pairs: list[PairSamples], prm: GeometryParams) -> m3.Manifold:
    """The middle of every driver band, ±`carve_play_core_mm` across its contact face
    (b = t1 × n1) and 0.05 mm past its faces along n1: hulls of 4 consecutive sections,
    stride 2, like the bands (`plan_driver`)."""
    hulls = []
    w = 2.0 * min(prm.carve_play_core_mm, 0.5 * prm.band_width_mm)
    for ps in pairs:
        n = len(ps.c1)
        sec = sweeps.driver_section_points(
            ps, slice(None), prm.band_depth_mm + 0.05, prm.band_over_mm + 0.05, w
        )
        hulls += [hull(sec[np.arange(i, i + 4) % n].reshape(-1, 3)) for i in range(0, n, 2)]
    return union(hulls)


def band_rims(pairs: list[PairSamples], prm: GeometryParams, driver: Pieces) -> m3.Manifold:
    """Where the play carve may cut with `GeometryParams.carve_play_core_mm` > 0: the
    driver's bands (its "band" pieces) less their cores (`band_core`). The links, hub and
    cup are outside it: carved through the play they were cut off their bands
    (figure_eight_3r at 20 mm/unit: band 10 with 358 of its 360 contact samples, twenty-
    fifth session)."""
    bands = union(
        [
            hull(p)
            for p, f in zip(driver.points, driver.feature, strict=True)
            if f.startswith("band")
        ]
    )
    return bands - band_core(pairs, prm)


def carve_cutter(
    mech: dict[str, Any],
    carve: Pieces,
    driver_fill: np.ndarray,
    prm: GeometryParams,
    contact_piece: np.ndarray | None = None,
    contacts: np.ndarray | None = None,
    held: np.ndarray | None = None,
) -> tuple[list[m3.Manifold], dict[str, Any], np.ndarray]:
    """The follower grown by the clearance, *swept* over the whole period, in the driver
    frame, as a union of convex hulls: for each grown convex piece and each window of
    carve poses t_j0..t_j1 (P = `carve_poses` per turn) in which the piece comes near the
    uncarved driver, hull(piece at the window's key poses, below). It contains the piece's
    path up to the chord sag between poses, r·Δφ²/8 (≈ 0.002 mm at 1°, 40 mm); it
    over-carves by the path's deviation from a straight line over the window, kept
    ≤ `carve_fine_mm` where the piece carries a designed contact (contact_piece[i, j])
    and ≤ `carve_coarse_mm` elsewhere. Near = the piece's bounding sphere comes within
    1 mm (> half the fill spacing) of a point filling the uncarved driver (KD-tree).
    `contacts` (M,3), driver frame: the engaged designed contacts; a piece whose bounding
    sphere comes within `CONTACT_NEAR_MM` of one at a pose is carved there with
    `carve_near_mm` (key poses `carve_key_near_mm`) instead of the coarse bounds (a
    ridge passing an engaged contact of another time at 0.1 mm, coarse, over-carved it
    by up to 0.15 mm: 0.25–0.35 mm gaps at 177 of 322 contacts of a pair, carve-aware
    1R1T at 10 mm/unit, 2026-12-22).

    Each hull is taken over the window's *key poses* only (`_key_poses`): those whose
    polyline keeps the piece's points at every other pose of the window within
    `carve_key_fine_mm` (0.003 mm, a window with a designed contact) or
    `carve_key_coarse_mm` (0.04 mm) of it. The hull of a piece's path is a finely faceted
    curved surface, and the union of the hulls, not the subtraction, is the carve's cost:
    on figure_eight_3r 17 927 hulls of 3.9 M triangles took 74 s to union and subtract,
    over key poses 2.1 M triangles (the carve 31 s faster). A left-out pose can stick out
    of the hull by that tolerance, which leaves the driver that much nearer the follower
    than the clearance there (0.04 of 0.2 mm away from the contacts); the check measures
    the gaps and the interference on the printed parts.

    With `prm.carve_play` > 0, a window is also posed at the vertices of the follower's
    play envelope (`play_envelope`; the play that the contacts `held` (M',3), driver frame,
    default `contacts`, leave at the clearance), shrunk as far as keeps the piece
    `CONTACT_NEAR_MM` off each of those contacts over its path (`_hull_path_gap`); a
    piece carrying its designed contact is never swept so. The third value marks those
    hulls (the windows posed inside the play) among the first; with
    `prm.carve_play_core_mm` > 0 each of them comes with its window at the target poses
    (unmarked)."""
    nposes = prm.carve_poses
    tj = np.arange(nposes + 1) / nposes
    rel = relative_poses(mech, tj)
    tree = cKDTree(driver_fill)
    cen, rad = carve.bounds()
    margin = 1.0
    pts = carve.points
    m = len(pts)
    # the play envelope (`play_envelope`): how far each piece can move inside the play
    env, disp = None, np.zeros((m, nposes + 1))
    play_rot = play_tra = np.zeros(nposes + 1)
    if prm.carve_play > 0:
        play_rot, play_tra = play_envelope.play_per_pose(
            mech,
            nposes,
            prm.clearance_mm,
            _alive_for_play(mech, nposes),
            prm.carve_play_max_deg,
        )
        play_rot, play_tra = prm.carve_play * play_rot, prm.carve_play * play_tra
        env = PlayEnvelope(
            play_envelope.joint_of(mech),
            np.linalg.inv(driver_poses(mech, tj)),
            follower_poses(mech, tj),
            play_rot,
            play_tra,
        )
        arms = play_envelope.arm_lengths(mech, cen, rad)
        disp = arms[:, None] * play_rot[None] + play_tra[None]
    near = np.zeros((m, nposes + 1), bool)
    # per piece and pose: 0 coarse, 1 near an engaged contact, 2 carries its designed one
    fine = np.zeros((m, nposes + 1), np.int8)
    # per piece and pose, a lower bound of its distance to the nearest holding contact
    # (bounding spheres here, the piece's hull below where that is too coarse), and how
    # far any of its points moves to the next pose (the centre's step plus the radius
    # times the turn: the contact may lie between two poses' positions)
    gap = np.full((m, nposes + 1), np.inf)
    cpos = np.einsum("jab,mb->mja", rel[:, :3, :3], cen) + rel[None, :, :3, 3]
    step = step_at = np.zeros((m, nposes))
    if env is not None:  # only the play carve needs the steps
        turn = rel[1:, :3, :3] @ rel[:-1, :3, :3].transpose(0, 2, 1)
        theta = np.arccos(np.clip((np.trace(turn, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0))
        step = np.linalg.norm(cpos[:, 1:] - cpos[:, :-1], axis=-1) + rad[:, None] * theta[None]
        step_at = np.maximum(np.pad(step, ((0, 0), (1, 0))), np.pad(step, ((0, 0), (0, 1))))
    ctree = cKDTree(contacts) if contacts is not None and len(contacts) else None
    held = contacts if held is None else held
    htree = cKDTree(held) if held is not None and len(held) else None
    for j in range(nposes + 1):
        cj = cpos[:, j]
        reach = rad + margin + disp[:, j]
        d, _ = tree.query(cj, distance_upper_bound=float(reach.max()))
        near[:, j] = d < reach
        if ctree is not None:
            d, _ = ctree.query(cj, distance_upper_bound=float(rad.max()) + CONTACT_NEAR_MM)
            fine[:, j] = d < rad + CONTACT_NEAR_MM
        if htree is not None and env is not None:
            ub = float((rad + CONTACT_NEAR_MM + disp[:, j] + step_at[:, j]).max())
            d, _ = htree.query(cj, distance_upper_bound=ub)
            gap[:, j] = np.minimum(d, ub) - rad
    hulls: list[m3.Manifold] = []
    per_feature: dict[str, int] = {}
    tris_feature: dict[str, int] = {}
    if contact_piece is not None:
        fine[contact_piece] = 2
    # the share of the play each piece is swept through at each pose: as much as keeps it
    # CONTACT_NEAR_MM off every holding contact, on its path between the poses too
    scale = np.zeros((m, nposes + 1))
    if env is not None and htree is not None:
        path = _path_gap(gap, step)
        short = (path - CONTACT_NEAR_MM < disp) & near & (disp > 0)
        # where the spheres leave too little room, the piece's own hull, at sub-poses
        # PLAY_SUBSTEP_MM apart: a connector 6 mm long and 4 mm thick has a 5 mm sphere,
        # and a ridge piece of fig11 1R at 20 mm/unit moves 2.2 mm from pose to pose
        k_max = PLAY_SUBPOSES
        relf = relative_poses(mech, np.arange(nposes * k_max + 1) / (nposes * k_max))
        rinvf = np.linalg.inv(relf)
        for i in np.nonzero(short.any(axis=1))[0]:
            own = _hull_path_gap(
                pts[i], cen[i], rad[i], relf, rinvf, near[i], disp[i], step[i], htree
            )
            path[i] = np.maximum(path[i], own)
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.clip((path - CONTACT_NEAR_MM) / disp, 0.0, 1.0)
        scale[(fine == 2) | (disp <= 0)] = 0.0
        if prm.carve_play_connectors:
            scale[carve.of("connector")[:, None] & (fine < 2) & (disp > 0)] = 1.0
    elif env is not None:  # no contact holds the follower: nothing to keep off
        scale = np.where((disp > 0) & (fine < 2), 1.0, 0.0)
    tols = (
        (prm.carve_coarse_mm, prm.carve_near_mm, prm.carve_fine_mm),
        (prm.carve_key_coarse_mm, prm.carve_key_near_mm, prm.carve_key_fine_mm),
    )
    todo = [
        (int(i), pts[i], cen[i], near[i], fine[i], scale[i])
        for i in np.nonzero(near.any(axis=1))[0]
    ]
    # The windows and key poses are Python loops over thousands of pieces (figure_eight_3r:
    # 6.3 s of the 12 s); they run in two forked processes (the workers only run numpy and
    # scipy; where there is no fork, here: `forking.fork_context`), on interleaved pieces
    # (their sizes vary along the list), and the hulls are built here, in piece order.
    # a play carve limited to the bands' rims (`carve_driver`) needs every window at the
    # target poses as well: outside the rims only those carve
    both = prm.carve_play_core_mm > 0
    ctx = fork_context()
    chunks = [todo[0::2], todo[1::2]] if len(todo) > 200 and ctx is not None else [todo]
    if len(chunks) > 1:
        with ProcessPoolExecutor(len(chunks), mp_context=ctx) as pool:
            parts = list(
                pool.map(_carve_points, chunks, [rel] * 2, [tols] * 2, [env] * 2, [both] * 2)
            )
        posed = [None] * len(todo)
        posed[0::2], posed[1::2] = parts
    else:
        posed = _carve_points(todo, rel, tols, env, both)
    in_play: list[bool] = []
    for (i, *_), windows in zip(todo, posed, strict=True):
        f = carve.feature[i].rstrip("0123456789")
        for q, played in windows:
            hulls.append(hull(q))
            in_play.append(played)
            per_feature[f] = per_feature.get(f, 0) + 1
            tris_feature[f] = tris_feature.get(f, 0) + hulls[-1].num_tri()
    info = {
        "poses": nposes,
        "pieces": len(hulls),
        "pieces_by_feature": per_feature,
        "triangles_by_feature": tris_feature,
        "fine_mm": prm.carve_fine_mm,
        "near_mm": prm.carve_near_mm,
        "coarse_mm": prm.carve_coarse_mm,
        # the play envelope the quiet windows were swept through
        "play": {
            "factor": prm.carve_play,
            "rotation_deg_max": float(np.degrees(play_rot.max())),
            "slide_mm_max": float(play_tra.max()),
            # of the near (piece, pose)s: swept through the whole play / through some
            "full_fraction": float((scale[near] >= 1.0).mean()) if near.any() else 0.0,
            # the same of the connectors' pieces alone (`carve_play_connectors`: 1)
            "connectors_full_fraction": _share_full(scale, near, carve.of("connector")),
            "some_fraction": float((scale[near] > 0.0).mean()) if near.any() else 0.0,
            "windows": int(sum(in_play)),
        },
    }
    return hulls, info, np.asarray(in_play, bool)


def _share_full(scale: np.ndarray, near: np.ndarray, pieces: np.ndarray) -> float:
    """Of the near (piece, pose)s of the `pieces` (mask): the share swept through the
    whole play (1.0 where there are none)."""
    sel = near & pieces[:, None]
    return float((scale[sel] >= 1.0).mean()) if sel.any() else 1.0


def balance_follower(
    with_pad: Any, pad_c: np.ndarray, side: float, post_xy: np.ndarray
) -> tuple[dict[str, Any], dict[str, Any]]:
    """Put the follower's centre of mass on its joint axis (follower-frame z) by moving its
    tag pad across and thickening it. A 1R/1R1T follower's weight then has no moment about
    the joint in any orientation: without it gravity across the axis turns the follower
    through its play at the clearance (the carve-aware K = 9 1R1T, gravity +x: 1.44° of
    orientation error; with its centre of mass on the axis 0.94°, 2026-12-23).

    `with_pad(pad_c, thick)` builds the follower with the pad's top face centred at pad_c.
    The pad keeps its bottom face, so it grows upwards, and stays over its post (centre
    within side/2 − 4 mm of `post_xy`); the thinnest pad (3–10 mm) that reaches balance
    within that is taken, then refined by Newton steps on the built solid. Returns the
    post and pad (`with_pad`'s pieces) and a report (the centre of mass's distance from the
    axis before and after, mm; the pad's shift and thickness)."""
    vol, com = volume_centroid(with_pad(pad_c, PAD_THICK_MM)[0])
    before = float(np.hypot(*com[:2]))
    area = side * side
    reach = side / 2 - 4.0
    # the pad (area × t at centre c) contributes area·t·c to the moment V·com_xy
    rest = vol * com[:2] - area * PAD_THICK_MM * pad_c[:2]
    thick, centre = BALANCE_PAD_MAX_MM, None
    for t in np.arange(PAD_THICK_MM, BALANCE_PAD_MAX_MM + 1e-9, 0.5):
        c = -rest / (area * t)
        if np.linalg.norm(c - post_xy) <= reach:
            thick, centre = float(t), c
            break
    if centre is None:  # out of reach: as far as the pad goes, towards balance
        d = -rest / (area * thick) - post_xy
        centre = post_xy + d * (reach / np.linalg.norm(d))
    top = pad_c[2] + thick - PAD_THICK_MM
    builds = 0
    while builds < 4:
        follower, chosen = with_pad(np.array([*centre, top]), thick)
        builds += 1
        vol, com = volume_centroid(follower)
        if np.hypot(*com[:2]) <= BALANCE_TOL_MM:
            break
        step = centre - vol * com[:2] / (area * thick)
        d = step - post_xy
        centre = post_xy + d * min(1.0, reach / max(float(np.linalg.norm(d)), 1e-12))
    after = float(np.hypot(*com[:2]))
    report = {
        "com_off_axis_before_mm": before,
        "com_off_axis_mm": after,
        "balanced": after <= BALANCE_TOL_MM,
        "pad_shift_mm": (centre - pad_c[:2]).tolist(),
        "pad_thickness_mm": thick,
        "builds": builds,
    }
    return chosen, report


COUNTERWEIGHT_ARM_MM = 4.0  # balance_follower_3r: the arm's radius
COUNTERWEIGHT_REACH_MM = 55.0  # ... the weight's distance from the pivot it aims for
COUNTERWEIGHT_R_MM = (8.0, 20.0)  # ... the weight's radius, least and most
COUNTERWEIGHT_CONE_MARGIN_DEG = 15.0  # ... how far the arm keeps off the post's opening


def counterweight_pieces(
    w: np.ndarray, radius: float, start_mm: float, grow_mm: float = 0.0
) -> list[np.ndarray]:
    """A 3R counterweight's convex pieces (follower frame, mm): a ball of `radius` at `w`
    on an arm from `start_mm` out along its direction from the pivot (inside the
    socket's shell, which the joint cut then clears). `grow_mm`: grown, for the carve."""
    d = w / np.linalg.norm(w)
    arm = thick_polyline(np.array([start_mm * d, w]), COUNTERWEIGHT_ARM_MM, grow_mm)
    return [*arm, _sphere_pts(w, grown_radius(radius, grow_mm, 24), 24)]


def balance_follower_3r(
    with_weight: Any, base: m3.Manifold, start_mm: float, cone_half_deg: float
) -> tuple[tuple[np.ndarray, float] | None, dict[str, Any]]:
    """Put a 3R follower's centre of mass on the pivot with a counterweight: a ball on an
    arm from the socket's shell, opposite the centre of mass. Its weight then has no moment
    about the ball joint in any orientation. Without it gravity turns the follower through
    its play, where the driver meets it off its target pose: figure_eight_3r at 20
    mm/unit, printed follower 53 mm off centre, jams with gravity −z and +x (2026-12-24).

    `with_weight(w, radius)` builds the follower with the weight's ball centred at w
    (follower frame); `base` is it without. The ball's radius is chosen for a reach near
    `COUNTERWEIGHT_REACH_MM` (within `COUNTERWEIGHT_R_MM`); its centre is then refined by
    Newton steps on the built solid (the ball moves the first moment by its volume per mm,
    the arm by about half its own). Returns (centre, radius), or None where the arm would
    point into the post's opening (a cone of `cone_half_deg` round −z), and a report."""
    vol0, com0 = volume_centroid(base)
    before = float(np.linalg.norm(com0))
    report: dict[str, Any] = {"com_off_pivot_before_mm": before, "balanced": False}
    moment = vol0 * before  # mm⁴ the weight must balance
    d = -com0 / max(before, 1e-12)
    from_down = float(np.degrees(np.arccos(np.clip(-d[2], -1.0, 1.0))))
    if from_down < cone_half_deg + COUNTERWEIGHT_CONE_MARGIN_DEG:
        report["reason"] = (
            f"the counterweight's direction is {from_down:.1f}° from −z, inside the post's"
            f" opening ({cone_half_deg:.1f}° + {COUNTERWEIGHT_CONE_MARGIN_DEG:g}°)"
        )
        return None, report
    a2 = np.pi * COUNTERWEIGHT_ARM_MM**2
    aim = COUNTERWEIGHT_REACH_MM
    arm_moment = a2 * (aim - start_mm) * (aim + start_mm) / 2
    radius = float(
        np.clip(np.cbrt(max(moment - arm_moment, 0.0) / aim / (4 / 3 * np.pi)), *COUNTERWEIGHT_R_MM)
    )
    vb = 4 / 3 * np.pi * radius**3
    # reach r: vb·r + a2·(r² − s²)/2 = moment
    qa, qb, qc = a2 / 2, vb, -moment - a2 * start_mm**2 / 2
    r = float((-qb + np.sqrt(qb * qb - 4 * qa * qc)) / (2 * qa))
    w = r * d
    builds = 0
    while builds < 6:
        vol, com = volume_centroid(with_weight(w, radius))
        builds += 1
        if np.linalg.norm(com) <= BALANCE_TOL_MM:
            break
        reach = float(np.linalg.norm(w))
        w = w - vol * com / (vb + a2 * (reach - start_mm) / 2)
    after = float(np.linalg.norm(com))
    report.update(
        {
            "com_off_pivot_mm": after,
            "balanced": after <= BALANCE_TOL_MM,
            "counterweight": {
                "centre_mm": [float(v) for v in w],
                "radius_mm": radius,
                "arm_radius_mm": COUNTERWEIGHT_ARM_MM,
                "volume_mm3": float(vol - vol0),
            },
            "builds": builds,
        }
    )
    return (w, radius), report


def build_parts(mech: dict[str, Any], prm: GeometryParams) -> Parts:
    """Build all parts of a mechanism (see module docstring)."""
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    cls = mech["class"]
    pairs = pair_samples(mech, prm.samples)
    d_x = float(mech["driver"]["axis_point"][0])
    tr = mech["motion"].get("translation_mm") or [0.0]
    # a cup's wall goes round the whole follower, pivot and all: no post reaches a 3R's
    # ball through its sweep, so 3R bands that stay off the post's circle get no cup
    no_cup = prm.driver_connection == "spokes" or (
        cls == "3R" and prm.driver_connection == "auto" and bands_clear_of_post(pairs, prm, d_x)
    )
    # 3R: routed only on spokes, and keeping off the spokes' traces (`reserved_link_traces`).
    # With the driver round the pivot (a cup), routed ones cut a 904 mm³ band piece off
    # figure_eight_3r's driver (2026-12-22). On spokes (`--c1-radius-max-mm`, 20 mm/unit),
    # the fixed routes' sweep took 374 of the 496 engaged contacts lost at K = 9, and
    # routes that kept off the contacts only cut a band off the hub there and eight of
    # eleven at K = 11 (2026-12-24).
    routed = prm.route_connectors and (cls in ("1R", "1R1T") or no_cup)
    # the driver's paths in the follower frame, for the ribs and the routes
    traces = _traces(mech, pairs, prm, 360) if routed or ring_web(cls) else None
    ribs, rib_report = choose_ribs(mech, pairs, prm, traces=traces)
    # the post's largest tilt seen from the follower: angle between M2(t)ᵀ(−z) and −z
    m2 = follower_poses(mech, np.arange(360) / 360)
    tilt = float(np.degrees(np.arccos(np.clip(m2[:, 2, 2], -1.0, 1.0))).max())
    motion_tr = (float(min(tr)), float(max(tr)))
    router = None
    if routed and cls == "3R":
        # the spokes the follower leaves whole without its connectors: the routes keep
        # off their traces, so the links chosen below (with the connectors) can be those
        fixed = plan_follower(pairs, cls, prm, motion_tr, ribs, None, post_tilt_deg=tilt)
        bare = fixed.carve.without("connector")
        spokes, _ = choose_links(
            mech, pairs, bare, prm, None, swept=SweptBody(mech, bare, swept_poses(mech, bare))
        )
        half = opening_half_angle_deg(tilt)
        router = connector_router(
            mech,
            pairs,
            prm,
            traces=traces,
            reserved=reserved_link_traces(mech, pairs, prm, spokes),
            post_cone=(half, post_cone_margin_mm(prm, half)),
            body_penalties=ROUTE_BODY_PENALTIES_3R,
        )
        timings["reserved_links"] = float(len(spokes))
    elif routed:
        router = connector_router(mech, pairs, prm, traces=traces)
    plan = plan_follower(pairs, cls, prm, motion_tr, ribs, router, post_tilt_deg=tilt)
    timings["ribs_s"] = time.perf_counter() - t0

    # follower: ridges ∪ webs ∪ plates ∪ connectors ∪ joint ∪ post ∪ pad, then the joint
    # cut and the pad's holes
    top = int(np.argmax([c[2] for c in plan.plate_core]))
    core_top = plan.plate_core[top]
    anchor_top = plan.plate_anchor[top]
    side_f = 1.25 * prm.tag_follower_mm + 12.0  # quiet zone + room for four M3 holes
    pad_z = max(float(ps.c2[:, 2].max()) for ps in pairs) + prm.ridge_along_mm + 8.0
    # 1R/1R1T: the post rises on the joint axis from the top plate's anchor (it sweeps
    # nothing there); 3R: from the top plate's core
    foot = anchor_top if cls in ("1R", "1R1T") and anchor_top[0] == 0.0 else core_top
    # 3R: the opening reaches as far down as any follower material could
    reach = max(float(np.linalg.norm(ps.c2, axis=1).max()) for ps in pairs)
    joint_cut = follower_joint_cut(plan, cls, prm, tilt, max(60.0, reach + 20.0))

    def pad_pieces(pad_c: np.ndarray, thick: float) -> dict[str, Any]:
        """Post, tag pad (top face at pad_c, `thick` deep) and the pad's holes."""
        pose = tag_pad_pose(pad_c, (0, 0, 1))
        line = np.array([core_top, foot, [foot[0], foot[1], pad_c[2] - 2.0]])
        radii = post_radii(line, pairs, prm)
        corner = side_f / 2 - 3.5
        holes = [
            cylinder_z(1.7, pad_c[2] - thick - 7, pad_c[2] + 1, pad_c[:2] + np.array(s) * corner)
            for s in ((1, 1), (1, -1), (-1, 1), (-1, -1))
        ]
        return {
            "pose": pose,
            "line": line,
            "radii": radii,
            "post": thick_polyline(line, radii),
            "pad": pad_points(pose, side_f, thick),
            "holes": holes,
        }

    pad_c = np.array([foot[0], foot[1], pad_z])
    chosen = pad_pieces(pad_c, PAD_THICK_MM)
    balance: dict[str, Any] | None = None
    if prm.balance and cls in ("1R", "1R1T"):
        base = union([plan.pieces.solid(), *plan.plates])

        def with_pad(pad_c: np.ndarray, thick: float) -> tuple[m3.Manifold, dict[str, Any]]:
            pc = pad_pieces(pad_c, thick)
            solid = union([base, *(hull(p) for p in pc["post"]), hull(pc["pad"])])
            return solid - union([joint_cut, *pc["holes"]]), pc

        # the trial solids only measure the centre of mass; the follower is built below
        chosen, balance = balance_follower(with_pad, pad_c, side_f, foot[:2])
    tag_f_pose, post_line, post_r = chosen["pose"], chosen["line"], chosen["radii"]
    if prm.balance and cls == "3R":
        posts = [hull(p) for p in chosen["post"]]
        base = union([plan.pieces.solid(), *plan.plates, *posts, hull(chosen["pad"])])
        cut = union([joint_cut, *chosen["holes"]])
        start = socket_shell_radius_mm(prm) - 1.0

        def with_weight(w: np.ndarray, radius: float) -> m3.Manifold:
            pieces = counterweight_pieces(w, radius, start)
            return union([base, *(hull(p) for p in pieces)]) - cut

        weight, balance = balance_follower_3r(
            with_weight, base - cut, start, float(plan.info["opening_half_angle_deg"])
        )
        if weight is not None:
            plan.pieces.add(counterweight_pieces(*weight, start), "counterweight")
            plan.carve.add(
                counterweight_pieces(*weight, start, grow_mm=prm.clearance_mm), "counterweight"
            )
    plan.pieces.add(chosen["post"], "post")
    plan.pieces.add(chosen["pad"], "pad")
    plan.carve.add(
        thick_polyline(post_line, post_r, grow_mm=prm.clearance_mm)
        + [dilate(chosen["pad"], prm.feature_clearance_mm)],
        "post",
    )
    follower = union([plan.pieces.solid(), *plan.plates])
    follower = follower - union([joint_cut, *chosen["holes"]])
    follower, islands = drop_plate_islands(follower)
    timings["follower_s"] = time.perf_counter() - t0

    # driver: bands along c1, spokes to the hub, hub + horn flange; then carved
    t1 = time.perf_counter()
    cup = None if no_cup else plan_cup(mech, pairs, plan.carve, prm)
    # the swept follower, for the link choice and the re-attachment
    swept = SweptBody(mech, plan.carve, swept_poses(mech, plan.carve))
    links, link_report = choose_links(mech, pairs, plan.carve, prm, cup, swept=swept)
    if prm.driver_connection == "auto" and not any(kind == "arm" for kind, *_ in links):
        cup = None
    timings["links_s"] = time.perf_counter() - t1
    dpieces, dfill, hub = plan_driver(pairs, prm, links, cup)
    zmin, zmax = hub["z"]
    z_flange = hub["z_flange"]
    hp = prm.horn_params
    driver = dpieces.solid()
    if cup is not None:
        driver = union([driver, cup_wall(cup)])
    horn_cut = []
    if hp["n_bolts"]:
        for k in range(int(hp["n_bolts"])):
            a = 2 * np.pi * k / hp["n_bolts"]
            rc = hp["bolt_circle_d"] / 2
            horn_cut.append(
                cylinder_z(
                    hp["bolt_d"] / 2, z_flange - 1, zmin + 6.0, (rc * np.cos(a), rc * np.sin(a)), 16
                )
            )
        horn_cut.append(cylinder_z(hp["bore_d"] / 2, z_flange - 1, z_flange + hp["bore_depth"]))
    timings["driver_sweep_s"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    fine = contact_carrying(plan, prm.carve_poses)
    engaged_c1 = np.concatenate(
        [ps.c1[_engaged(mech, k, len(ps.c1))] for k, ps in enumerate(pairs)]
    )
    # the play carve keeps off the contacts that hold the follower (the play's own)
    held = _alive_for_play(mech, prm.samples)
    held_c1 = np.concatenate([ps.c1[held[k]] for k, ps in enumerate(pairs)])
    cutters, carve_info, in_play = carve_cutter(
        mech, plan.carve, dfill, prm, fine, engaged_c1, held_c1
    )
    timings["carve_hulls_s"] = time.perf_counter() - t2
    driver = m3.Manifold.batch_boolean([driver, *horn_cut], m3.OpType.Subtract)
    if prm.carve_play > 0 and prm.carve_play_core_mm > 0 and in_play.any():
        zone = band_rims(pairs, prm, dpieces)
        carve_info["play"]["core_mm"] = prm.carve_play_core_mm
        driver = carve_driver(driver, cutters, in_play, zone)
    else:
        # the batches here, not through subtract_batched: rebinding `driver` leaves the
        # horn cut a lazy node owned once, which manifold merges into the first batch;
        # a call keeps the caller's reference and the boolean apart, and the driver came
        # out 24 triangles different (the round-loops 1R of tests/test_geometry.py, whose
        # thin-ray edge test it then failed). So a build without the option stays what it
        # was, to the triangle.
        for c in range(0, len(cutters), 1000):
            driver = m3.Manifold.batch_boolean([driver, *cutters[c : c + 1000]], m3.OpType.Subtract)
            driver.num_tri()  # evaluate (manifold is lazy) batch by batch
    timings["carve_s"] = time.perf_counter() - t2
    timings["carve_pieces"] = carve_info["pieces"]
    t4 = time.perf_counter()
    driver, reattached = reattach_pieces(
        driver,
        mech,
        pairs,
        plan.carve,
        prm,
        cup,
        swept=swept,
        driven_at=flange_point(z_flange, hp),
    )
    timings["reattach_s"] = time.perf_counter() - t4

    # support: base plate, follower pillar with pin / post+ball, driver pillar + servo mount
    t3 = time.perf_counter()
    support, sup_info, tags = build_support(
        cls, plan, prm, d_x, z_flange, pairs, tag_f_pose, side_f, mech
    )
    if cls == "3R":
        # the ball post runs from the base to the pivot; can it get there at all?
        sup_info["post_access"] = post_access(
            driver, mech, sup_info["base_z_mm"][1], prm.joint_pin_d_mm / 2 + prm.clearance_mm
        )
    timings["support_s"] = time.perf_counter() - t3

    geometry = {
        "params": {k: v for k, v in asdict(prm).items()},
        "clearance_mm": prm.clearance_mm,
        "ridge": {
            "section": "half-ellipse",
            "along_minus_n_mm": prm.ridge_along_mm,
            "across_mm": prm.ridge_across_mm,
            "height_mm": prm.ridge_along_mm,  # the names sim/collision.py reads
            "half_width_mm": prm.ridge_across_mm,
            "theta_deg": sweeps._THETA_DEG.tolist(),
            # the base's corners (θ = ±90°) at ± this, inside the plate's faces
            "base_across_mm": ridge_base_across(prm),
        },
        "plate_thickness_mm": prm.plate_thickness_mm,
        "follower_islands_dropped": islands,
        "plate_web": {
            "web_mm": prm.plate_web_mm if ring_web(cls) else 0.0,
            "hub_mm": prm.plate_hub_mm,
            "rib_mm": prm.plate_rib_mm,
            "bands": rib_report,
        },
        "driver_band": {
            "section": "rectangle",
            "depth_mm": prm.band_depth_mm,
            "over_mm": prm.band_over_mm,
            "width_mm": prm.band_width_mm,
        },
        "hub": {
            "radius_mm": prm.hub_radius_mm,
            # raised where a bent link meets the axis above it (`_routed_link`)
            "z_mm": [
                zmin,
                max(
                    [zmax]
                    + [
                        r["routed"].get("hub_raised_to_mm", zmax)
                        for r in reattached
                        if "routed" in r
                    ]
                ),
            ],
            "flange_z_mm": z_flange,
        },
        "links": link_report,
        # the driver angles of the link choice's swept follower (`swept_poses`)
        "link_sweep_poses": len(swept.rel),
        "reattached": reattached,
        "cup": None if cup is None else asdict(cup),
        "horn": {"preset": prm.horn, **hp},
        "joint": plan.info,
        # per connection (consecutive plates, then the lowest plate to the joint)
        "connectors": {
            "radius_mm": prm.connector_radius_mm,
            "routed": routed,
            "connections": plan.connectors,
        },
        "support": sup_info,
        "bands": [
            {
                "pair": k,
                "z_band": list(ps.z_band),
                "plate_normal": plan.plate_normal[k].tolist(),
                "plate_core": plan.plate_core[k].tolist(),
                # webs everywhere would cover this much of the crest; built: web_fraction
                "web_past_crest_fraction": web_past_crest(
                    ps, prm, plan.plate_normal[k], plan.plate_core[k]
                ),
                "web_fraction": plan.web_fraction[k],
                "samples": prm.samples,
            }
            for k, ps in enumerate(pairs)
        ],
        "tag_post_radii_mm": post_r,
        "balance": balance,
        "tag_pads": [
            {
                "id": t["id"],
                "body": t["body"],
                "center": np.asarray(t["pose"])[:3, 3].tolist(),
                "side_mm": t["pad_mm"],
            }
            for t in tags
        ],
        "carve": carve_info,
        "convex_pieces": {
            "follower": len(plan.pieces.points) + len(plan.plates),
            "driver": len(dpieces.points),
        },
    }
    return Parts(follower, driver, support, tags, geometry, timings)


def swept_envelope(
    driver: m3.Manifold, step_mm: float = 0.25, pad_mm: float = 5.0
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The space the driver sweeps turning about its axis (driver-frame z through the
    origin), as a raster over (r, z): (occupied[z, r], r cell centres, z cell centres),
    with `pad_mm` of empty border (distances to the envelope are taken on the raster).
    Each slice's connected regions cover an interval of radii, from the region's nearest
    point to the axis (0 if it holds the axis) to its farthest vertex."""
    bb = np.array(driver.bounding_box()).reshape(2, 3)
    z = np.arange(bb[0, 2] - pad_mm, bb[1, 2] + pad_mm, step_mm)
    r_max = float(np.linalg.norm(np.abs(bb[:, :2]).max(axis=0)))
    r = np.arange(step_mm / 2, r_max + pad_mm, step_mm)
    occ = np.zeros((len(z), len(r)), bool)
    for i, zi in enumerate(z):
        if not bb[0, 2] < zi < bb[1, 2]:
            continue
        for comp in driver.slice(float(zi)).decompose():
            loops = [np.asarray(p, float) for p in comp.to_polygons()]
            if not loops:
                continue
            far = max(float(np.linalg.norm(p, axis=1).max()) for p in loops)
            holds_axis = (comp ^ m3.CrossSection.circle(1e-3, 8)).area() > 0
            near = 0.0 if holds_axis else min(_nearest_on_loop(p) for p in loops)
            occ[i, (r >= near - step_mm / 2) & (r <= far + step_mm / 2)] = True
    return occ, r, z


def _nearest_on_loop(p: np.ndarray) -> float:
    """Distance from the origin to a closed polygon's edges."""
    a, b = p, np.roll(p, -1, axis=0)
    ab = b - a
    t = np.clip(-(a * ab).sum(1) / np.maximum((ab * ab).sum(1), 1e-12), 0.0, 1.0)
    return float(np.linalg.norm(a + t[:, None] * ab, axis=1).min())


def post_access(
    driver: m3.Manifold, mech: dict[str, Any], z_base: float, radius_mm: float
) -> dict[str, Any]:
    """Can a straight post of `radius_mm` (post + clearance) run from the base plane up to
    the 3R pivot (W origin) without entering the driver's swept envelope? Tests the
    vertical post and straight posts leaning up to 60° from it (every 5° of azimuth and
    10° of lean), and whether any post, bent too, could get out (`pivot_enclosed`).
    The (r, z) map is 1-Lipschitz, so the post's material stays within `radius_mm` of its
    axis's image: an axis point farther than that from every occupied cell is clear."""
    from scipy.ndimage import distance_transform_edt, label

    occ, r, z = swept_envelope(driver)
    step = float(r[1] - r[0])
    clear = distance_transform_edt(~occ) * step  # mm from the nearest swept cell
    w2d = np.linalg.inv(driver_poses(mech, np.array([0.0]))[0])

    def blocked(u: np.ndarray) -> np.ndarray:
        """z (W) of the post axis points that are too near the envelope."""
        s = np.arange(0.0, (0.0 - z_base) / max(-u[2], 1e-6), 0.25)
        p = s[:, None] * u[None, :]
        q = p @ w2d[:3, :3].T + w2d[:3, 3]
        ir = np.clip(
            np.round((np.linalg.norm(q[:, :2], axis=1) - r[0]) / step).astype(int), 0, len(r) - 1
        )
        iz = np.round((q[:, 2] - z[0]) / step).astype(int)
        inside = (iz >= 0) & (iz < len(z))
        near = np.zeros(len(s), bool)
        near[inside] = clear[iz[inside], ir[inside]] < radius_mm
        return p[near, 2]

    # any post at all, bent too: in the half-plane through the driver axis and the pivot
    # (r, z) are Cartesian, so a free path on the raster is a buildable planar post. Free
    # cells = those ≥ radius from the envelope; is the pivot's region open to the border?
    pivot = w2d[:3, 3]
    ip = (
        int(np.clip(np.round((pivot[2] - z[0]) / step), 0, len(z) - 1)),
        int(np.clip(np.round((np.linalg.norm(pivot[:2]) - r[0]) / step), 0, len(r) - 1)),
    )
    regions, _ = label(clear >= radius_mm)
    own = regions == regions[ip] if regions[ip] else np.zeros_like(occ)
    border = np.zeros_like(occ)
    border[[0, -1], :] = True
    border[:, -1] = True
    enclosed = not bool((own & border).any())
    vertical = blocked(np.array([0.0, 0.0, -1.0]))
    free = []
    for lean in range(10, 61, 10):
        for az in range(0, 360, 5):
            a, b = np.radians(lean), np.radians(az)
            u = np.array([np.sin(a) * np.cos(b), np.sin(a) * np.sin(b), -np.cos(a)])
            if not len(blocked(u)):
                free.append([lean, az])
    return {
        "post_radius_with_clearance_mm": radius_mm,
        "vertical_post_blocked": bool(len(vertical)),
        "vertical_post_blocked_z_mm": (
            [float(vertical.min()), float(vertical.max())] if len(vertical) else None
        ),
        "free_leaning_posts_deg": free,  # [lean from vertical, azimuth] of clear posts
        "directions_tested": 1 + 6 * 72,
        # no path of any shape from the pivot out of the envelope (flood fill over (r, z))
        "pivot_enclosed": enclosed,
        "pivot_pocket_mm": (
            {
                "r": [float(r[own.any(axis=0)].min()), float(r[own.any(axis=0)].max())],
                "z": [float(z[own.any(axis=1)].min()), float(z[own.any(axis=1)].max())],
            }
            if own.any()
            else None
        ),
    }


def build_support(
    cls: str,
    plan: FollowerPlan,
    prm: GeometryParams,
    d_x: float,
    z_flange: float,
    pairs: list[PairSamples],
    tag_f_pose: np.ndarray,
    side_f: float,
    mech: dict[str, Any],
) -> tuple[m3.Manifold, dict[str, Any], list[dict[str, Any]]]:
    """Base plate with a follower pillar (pin / rod / ball post) and a driver pillar with a
    servo mount (servo body below the horn flange); support tag pads on the base's front."""
    servo = {"body_mm": [28.5, 46.5, 34.0], "shaft_offset_mm": 10.25}  # XM430 envelope
    reach = max(float(np.linalg.norm(ps.c2[:, :2], axis=1).max()) for ps in pairs)
    z_servo_top = z_flange - 0.5
    z_base_top = z_servo_top - servo["body_mm"][2] - 2.0
    base_t = 5.0
    x0, x1 = -reach - 20.0, d_x + 45.0
    y0, y1 = -reach - 45.0, reach + 20.0
    parts = [box((x0, y0, z_base_top - base_t), (x1, y1, z_base_top))]
    info: dict[str, Any] = {"base_z_mm": [z_base_top - base_t, z_base_top]}
    if cls in ("1R", "1R1T"):
        zb0 = plan.info["boss_z_mm"][0]
        t_lo = plan.info["translation_range_mm"][0]
        # 0.5 mm under the blind bore's top at the follower's lowest translation
        pin_top = plan.info["bore_top_z_mm"] + t_lo - 0.5
        parts.append(
            cylinder_z(
                prm.joint_boss_d_mm / 2,
                z_base_top - 0.1,
                zb0 + t_lo - 2.0 - (plan.info["translation_range_mm"][1] - t_lo),
            )
        )
        parts.append(cylinder_z(prm.joint_pin_d_mm / 2, z_base_top - 0.1, pin_top, seg=32))
        info["pin_top_z_mm"] = pin_top
    else:
        parts.append(cylinder_z(prm.joint_pin_d_mm / 2, z_base_top - 0.1, 0.0, seg=32))
        parts.append(m3.Manifold.sphere(prm.joint_ball_d_mm / 2, 48))
        info["ball_center"] = [0.0, 0.0, 0.0]
    # servo cradle: four walls around the servo body, open at the top for the horn
    sx, sy, sz = servo["body_mm"]
    cx, cy = d_x, -servo["shaft_offset_mm"] + sy / 2 - sy / 2
    lo = np.array([cx - sx / 2 - 3, cy - sy / 2 - 3, z_base_top - 0.1])
    hi = np.array([cx + sx / 2 + 3, cy + sy / 2 + 3, z_servo_top - 6.0])
    cradle = box(lo, hi) - box(
        (cx - sx / 2 - 0.2, cy - sy / 2 - 0.2, z_base_top + 2.0),
        (cx + sx / 2 + 0.2, cy + sy / 2 + 0.2, hi[2] + 1),
    )
    parts.append(cradle)
    info["servo"] = {
        **servo,
        "shaft_axis": [d_x, 0.0],
        "top_z_mm": z_servo_top,
        "cradle": [lo.tolist(), hi.tolist()],
    }
    tags: list[dict[str, Any]] = [
        {
            "id": 0,
            "family": "tag36h11",
            "size_mm": prm.tag_follower_mm,
            "body": "follower",
            "pose": tag_f_pose,
            "pad_mm": side_f,
        }
    ]
    side_s = 1.25 * prm.tag_support_mm + 4.0
    for j, x in enumerate((x0 + side_s / 2 + 3, x1 - side_s / 2 - 3)):
        pose = tag_pad_pose(np.array([x, y0 + side_s / 2 + 3, z_base_top + 1.5]), (0, 0, 1), 0.0)
        parts.append(pad_solid(pose, side_s, 1.6))
        tags.append(
            {
                "id": 10 + j,
                "family": "tag36h11",
                "size_mm": prm.tag_support_mm,
                "body": "support",
                "pose": pose,
                "pad_mm": side_s,
            }
        )
    return union(parts), info, tags
