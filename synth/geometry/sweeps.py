"""Cross-sections swept along the conjugate curves (paper §5.3), as plain point sets.

Every solid of the follower ridge and of the driver band is built from these sections, so
a simulator can build convex collision pieces from exactly the same numbers: the convex
hull of two consecutive sections is one short convex piece of the sweep.

Conventions (DESIGN.md): `PairSamples` from `synth.mechanism_io.pair_samples`, millimetres;
n2 / n1 point *into the follower*. The follower ridge has its crest on c2 and bulges along
−n2 (its outward normal at the crest is −n2); the driver band lies on the −n1 side of c1.
"""

from __future__ import annotations

from dataclasses import dataclass

import manifold3d as m3
import numpy as np

from synth.mechanism_io import PairSamples

# Section angles of the half ellipse, dense near the crest (θ = 0) so that the facets next
# to the contact point are within ~2° of the true tangent plane (the check allows 5°).
_THETA_DEG = np.array([-90, -70, -50, -32, -18, -8, -3, 0, 3, 8, 18, 32, 50, 70, 90], float)
# Coarser angles for the carve's grown ridge (vertices on the ellipse: the polygon is
# inside it by at most ~0.02 mm near the crest, well inside the clearance).
CARVE_THETA_DEG = np.array([-90, -60, -35, -15, -5, 0, 5, 15, 35, 60, 90], float)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _frames(normal: np.ndarray, tangent: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = _unit(normal)
    return n, _unit(np.cross(tangent, n))


def ridge_frames(ps: PairSamples) -> tuple[np.ndarray, np.ndarray]:
    """(n, b) per sample in the follower frame: n = n2 (into the follower), b = t2 × n2
    (across the ridge), both unit, (N,3) each."""
    return _frames(ps.n2, ps.t2)


def ridge_section_points(
    ps: PairSamples,
    i: int | np.ndarray | slice,
    along_mm: float,
    across_mm: float,
    offset_mm: float = 0.0,
    theta_deg: np.ndarray | None = None,
    base_across_mm: float | None = None,
) -> np.ndarray:
    """Half-ellipse sections of the follower ridge at sample(s) `i`, follower frame.

    The ellipse centre is at c2 + along·n2; semi-axes `along_mm` (on the normal, the major
    axis) and `across_mm` (on b = t2 × n2). The crest (θ = 0) is exactly c2; the flat base
    is the segment centre ± across·b, along·n2 inside the follower. `offset_mm` grows both
    semi-axes with the same centre (the crest moves to c2 − offset·n2): the dilated ridge
    used to carve the driver with a clearance. `theta_deg`: other section angles (default
    `_THETA_DEG`, dense near the crest). `base_across_mm`: the base's corners (θ = ±90°)
    at ± that instead of ± the across semi-axis (the flanks then run into the base in a
    short chamfer). Returns (P,3) for one i, (len(i),P,3) else.
    """
    n, b = ridge_frames(ps)
    th = np.deg2rad(_THETA_DEG if theta_deg is None else np.asarray(theta_deg, float))
    a, w = along_mm + offset_mm, across_mm + offset_mm
    centre = ps.c2[i] + along_mm * n[i]
    cn = -a * np.cos(th)
    cb = w * np.sin(th)
    if base_across_mm is not None:
        base = np.isclose(np.abs(th), 0.5 * np.pi)
        cb = np.where(base, np.sign(cb) * (base_across_mm + offset_mm), cb)
    return (
        centre[..., None, :] + cn[:, None] * n[i][..., None, :] + cb[:, None] * b[i][..., None, :]
    )


def ridge_base_points(ps: PairSamples, along_mm: float, across_mm: float) -> np.ndarray:
    """(N,2,3): the two ends of each section's flat base (where the plate attaches)."""
    n, b = ridge_frames(ps)
    centre = ps.c2 + along_mm * n
    return np.stack([centre - across_mm * b, centre + across_mm * b], axis=1)


# The plate's rim goes this far past the ridge-base line, into the ridge: it then lies
# inside the ridge, not on its flat base (coincident faces leave degenerate triangles).
PLATE_RIM_MM = 0.3


@dataclass(frozen=True)
class PlateOutline:
    """A band's plate, in the band's best-fit plane (follower frame).

    The loop of ridge-base centres, projected on the plane and filled with the non-zero
    rule, is the band's *fill*. A filled plate (`web_mm` = 0) is the fill offset by
    `PLATE_RIM_MM` (+grow). A web plate is the ring between that outline and the fill
    shrunk by `web_mm` (+grow), a hub disc of `hub_mm` radius at the core (where the
    connectors and the post attach) and straight ribs from the hub to the ring at the
    angles `ribs_deg` (in the plane, from e1 towards e2); a loop too narrow to leave a hole
    stays a filled plate. `polygons` are the region's
    contours in plane coordinates (x along e1, y along e2, origin at `core`), as
    manifold3d returns them: outer contours and holes that do not cross, so a point is
    inside where it is inside an odd number of them."""

    core: np.ndarray  # (3,) centroid of the ridge base
    normal: np.ndarray  # (3,) unit, +z side
    e1: np.ndarray
    e2: np.ndarray
    section: m3.CrossSection
    polygons: list[np.ndarray]  # (M,2) each
    opened: bool = False  # a ring web with hub (and ribs), not a filled plate


@dataclass(frozen=True)
class PlateWeb:
    """How a band's plate is opened (mm, degrees); `web_mm` = 0: a filled plate."""

    web_mm: float = 0.0  # ring width inside the ridge-base line
    hub_mm: float = 0.0  # hub disc radius at the core
    rib_mm: float = 2.4  # rib width
    ribs_deg: tuple[float, ...] = ()


def plane_basis(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing `normal` to a right-handed frame."""
    ref = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(normal, ref)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def plate_plane(base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Best-fit plane normal of a band's ridge-base centres `base` (N,3) (sign towards +z)
    and their centroid."""
    core = base.mean(axis=0)
    _, _, vt = np.linalg.svd(base - core)
    pn = vt[2] if vt[2][2] >= 0 else -vt[2]
    return pn, core


def _disc(r: float, n: int = 32) -> m3.CrossSection:
    return m3.CrossSection.circle(r, n)


def rib_section(angle_deg: float, width_mm: float, length_mm: float) -> m3.CrossSection:
    """A rib from the plane's origin along `angle_deg`, `width_mm` wide, `length_mm` long."""
    h = 0.5 * width_mm
    rect = m3.CrossSection.square((length_mm, 2 * h)).translate((0.0, -h))
    return rect.rotate(angle_deg)


def plate_outline(
    ps: PairSamples,
    along_mm: float,
    grow: float = 0.0,
    simplify: float = 0.0,
    web: PlateWeb = PlateWeb(),
    crest_keepout_mm: tuple[float, float] = (0.0, 0.0),
) -> PlateOutline:
    """The outline of band `ps`'s plate (see `PlateOutline`), grown by `grow` mm.

    `crest_keepout_mm` = (the plate's half thickness, the ridge's across semi-axis): the
    plate is kept off the outer side of every crest it would reach (`_crest_keepout`);
    (0, 0): not."""
    base = ps.c2 + along_mm * ridge_frames(ps)[0]
    pn, core = plate_plane(base)
    e1, e2 = plane_basis(pn)
    rel = base - core
    poly = np.stack([rel @ e1, rel @ e2], -1)
    fill = m3.CrossSection.non_zero([poly])  # self-overlapping loops fill, either winding
    cs = fill.offset(PLATE_RIM_MM + grow, m3.JoinType.Round, quality=16)
    opened = False
    # Only a loop wide enough to leave a hole, and whose core (where the connectors and the
    # post attach) lies inside it, is opened; a narrow one (a hairpin) stays a filled
    # plate. Decided on the ungrown loop, so that a grown copy has the same hub and ribs.
    if (
        web.web_mm > 0
        and not fill.offset(-web.web_mm, m3.JoinType.Round, quality=16).is_empty()
        and (fill ^ _disc(0.05, 8)).area() > 0.0
    ):
        opened = True
        hole = fill.offset(-(web.web_mm + grow), m3.JoinType.Round, quality=16)
        inner = m3.CrossSection()
        if web.hub_mm > 0:
            inner = _disc(web.hub_mm + grow)
        if web.ribs_deg:
            reach = float(np.linalg.norm(poly, axis=1).max()) + 2.0
            ribs = [rib_section(a, web.rib_mm + 2 * grow, reach) for a in web.ribs_deg]
            inner = inner + m3.CrossSection.batch_boolean(ribs, m3.OpType.Add)
        # hub and ribs clipped to the filled outline: nothing of the web leaves the plate
        # a filled plate would be (a rib across a concave stretch of the loop, or a hub
        # wider than a small loop, would cut through the ridge's crest)
        keep = _crest_keepout(ps, pn, core, e1, e2, crest_keepout_mm, grow)
        cs = (cs - hole - keep) + (inner ^ cs)
    if not opened:
        cs = cs - _crest_keepout(ps, pn, core, e1, e2, crest_keepout_mm, grow)
    if simplify > 0:
        cs = cs.simplify(simplify)
    polys = [np.asarray(p, float) for p in cs.to_polygons()]
    return PlateOutline(core, pn, e1, e2, cs, polys, opened)


# The region around a crest that the plate leaves free (the ridge fills its inner part):
# from KEEPOUT_IN_MM inside the crest to KEEPOUT_FAR_MM beyond it along n2, the ridge's
# half-width + KEEPOUT_SIDE_MM across, half a sample spacing + KEEPOUT_SIDE_MM along the
# curve. A plate grown by g (the carve's, and synthesis's copy of it) keeps off the box
# shrunk by g, so that it still holds the follower's plate dilated by g.
KEEPOUT_IN_MM = 0.3
KEEPOUT_FAR_MM = 3.0
KEEPOUT_SIDE_MM = 0.3


def _crest_keepout(
    ps: PairSamples,
    pn: np.ndarray,
    core: np.ndarray,
    e1: np.ndarray,
    e2: np.ndarray,
    half_across: tuple[float, float],
    grow: float,
) -> m3.CrossSection:
    """The plane region (coordinates on e1, e2 from `core`) under the keep-out box of
    every crest sample whose box reaches the plate's slab, the box shrunk by `grow`.

    Where a band crosses its plate's plane with n2 tilted out of it, the plate's rim (the
    ridge base projected on the plane, 0.3 mm out) passes the crest: fig11 at 20 mm/unit,
    98 of the 134 crest samples still covered once the webs stayed behind the crests.
    Which boxes count is decided on the ungrown plate, so a grown copy cuts the same.
    `half_across` (0, ·): no keep-out."""
    half, across = half_across
    if half <= 0:
        return m3.CrossSection()
    n2, b2 = ridge_frames(ps)
    t2 = ps.t2 / np.linalg.norm(ps.t2, axis=1, keepdims=True)
    step = np.linalg.norm(np.roll(ps.c2, -1, axis=0) - ps.c2, axis=1)

    def boxes(g: float) -> np.ndarray:
        uu = (KEEPOUT_IN_MM - g, -(KEEPOUT_FAR_MM - g))
        ww = (across + KEEPOUT_SIDE_MM - g) * np.array([-1.0, 1.0])
        corners = []
        for u in uu:
            for w in ww:
                for sgn in (-1.0, 1.0):
                    s = sgn * np.maximum(0.5 * step + KEEPOUT_SIDE_MM - g, 0.01)
                    corners.append(ps.c2 + u * n2 + w * b2 + s[:, None] * t2)
        return np.stack(corners, axis=1)  # (N, 8, 3)

    h = (boxes(0.0) - core) @ pn
    reach = (h.min(axis=1) < half) & (h.max(axis=1) > -half)
    if not reach.any():
        return m3.CrossSection()
    rel = boxes(grow)[reach] - core
    xy = np.stack([rel @ e1, rel @ e2], -1)  # (M, 8, 2)
    return m3.CrossSection.batch_boolean(
        [m3.CrossSection.hull_points(q) for q in xy], m3.OpType.Add
    )


def driver_frames(ps: PairSamples) -> tuple[np.ndarray, np.ndarray]:
    """(n, b) per sample in the driver frame: n = n1 (into the follower), b = t1 × n1."""
    return _frames(ps.n1, ps.t1)


def driver_section_points(
    ps: PairSamples,
    i: int | np.ndarray | slice,
    depth_mm: float,
    over_mm: float,
    width_mm: float,
    chamfer_mm: float = 0.0,
) -> np.ndarray:
    """Rectangle sections of the driver band at sample(s) `i`, driver frame, (4,3) per i.

    Spans −depth..+over along n1 from c1 (the band reaches `over_mm` past the contact
    into the space the ridge occupies, so carving leaves a groove around the ridge) and
    ±width/2 along b = t1 × n1. Corner order: (−d,−w), (−d,+w), (+o,+w), (+o,−w).
    `chamfer_mm` > 0: the two corners of the contact face cut at 45° by that much, (6,3)
    per i: (−d,−w), (−d,+w), (+o−c,+w), (+o,+w−c), (+o,−w+c), (+o−c,−w). The band's
    side faces face along b; on a 3R that is nearly through the pivot, and a ridge that
    meets the rim there presses the follower into its ball, which no turn of the
    follower can relieve (figure_eight_3r at 20 mm/unit, balanced: jam at 180.8°, 359 N
    at push angle 13.4°, 2026-12-24); a chamfer's face leans 45° off it.
    """
    n, b = driver_frames(ps)
    h = 0.5 * width_mm
    if chamfer_mm > 0:
        c = min(chamfer_mm, h - 0.5, depth_mm + over_mm - 0.5)
        us = np.array([-depth_mm, -depth_mm, over_mm - c, over_mm, over_mm, over_mm - c])
        vs = np.array([-h, h, h, h - c, -h + c, -h])
    else:
        us = np.array([-depth_mm, -depth_mm, over_mm, over_mm])
        vs = h * np.array([-1.0, 1.0, 1.0, -1.0])
    c = ps.c1[i]
    return c[..., None, :] + us[:, None] * n[i][..., None, :] + vs[:, None] * b[i][..., None, :]


def tube_mesh(sections: np.ndarray, closed: bool) -> tuple[np.ndarray, np.ndarray]:
    """Watertight triangle mesh through a sequence of convex polygon sections (M,P,3).

    `closed`: the sequence is a loop (a torus-like tube); otherwise both ends are capped
    with triangle fans. Faces are wound so that the mesh has positive volume whichever way
    the sections run (checked with the signed volume and flipped if needed).
    Returns (vertices (V,3), faces (F,3)).
    """
    m, p, _ = sections.shape
    verts = sections.reshape(-1, 3)
    idx = np.arange(m * p).reshape(m, p)
    rows = m if closed else m - 1
    a = idx[:rows]
    b = idx[(np.arange(rows) + 1) % m]
    a1, b1 = np.roll(a, -1, axis=1), np.roll(b, -1, axis=1)
    faces = np.concatenate(
        [
            np.stack([a, b, b1], -1).reshape(-1, 3),
            np.stack([a, b1, a1], -1).reshape(-1, 3),
        ]
    )
    if not closed:
        k = np.arange(1, p - 1)
        cap0 = np.stack([np.zeros_like(k), k + 1, k], -1)
        cap1 = np.stack([np.zeros_like(k), k, k + 1], -1) + (m - 1) * p
        faces = np.concatenate([faces, cap0, cap1])
    tri = verts[faces]
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    if vol < 0:
        faces = faces[:, ::-1]
    return verts, faces.astype(np.int64)


def plate_mesh(
    core: np.ndarray, rim: np.ndarray, normal: np.ndarray, thickness_mm: float
) -> tuple[np.ndarray, np.ndarray]:
    """Closed plate filling a loop `rim` (N,3): a fan from `core` on both faces, the faces
    ±thickness/2 along `normal`, joined by the rim band. Watertight by construction; flat
    enough loops (star-shaped from the core) give no self-intersection."""
    h = 0.5 * thickness_mm * np.asarray(normal, float)
    n = len(rim)
    verts = np.concatenate([[core + h, core - h], rim + h, rim - h])
    i = np.arange(n)
    j = (i + 1) % n
    top, bot = 2 + i, 2 + n + i
    topj, botj = 2 + j, 2 + n + j
    faces = np.concatenate(
        [
            np.stack([np.zeros(n, int), top, topj], -1),
            np.stack([np.ones(n, int), botj, bot], -1),
            np.stack([top, bot, botj], -1),
            np.stack([top, botj, topj], -1),
        ]
    )
    tri = verts[faces]
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0
    if vol < 0:
        faces = faces[:, ::-1]
    return verts, faces
