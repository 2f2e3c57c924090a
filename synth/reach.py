"""Reach of the driver's contacts: can driver material at a contact be joined to the hub?

The printed driver is the bands along c1, carved by the follower's sweep, and joined to
the hub by links (`synth.geometry.parts.choose_links`, bent links in
`synth.geometry.link_routes`). A designed contact that the carve leaves
(`synth.undercut`) still holds nothing if the band piece that carries it is cut off from
the hub and every path from it to the hub crosses the follower's sweep: that piece is in
a pocket the follower closes over the period, and no link of any shape can reach it. On
fig11 at 15 mm/unit (2026-12-23), 8 of the 10 pieces the geometry left apart were closed
in that way, most of them by the ridges' own sweeps — a property of the synthesized curves,
which only the synthesis can avoid.

This module decides it on a voxel grid in the driver frame (`REACH_VOXEL_MM`):

- *swept*: every voxel that a point of the follower's bands (ridge sections and plates
  grown by the clearance, as `synth.undercut` models them) enters over the period, with the
  poses between samples interpolated so that no point moves more than half a voxel;
- *free for a link*: the voxels more than one voxel (≥ `LINK_RADIUS_MM`) from the swept set;
- *band*: the voxels of the driver band rectangles (depth behind c1, width across) that
  the sweep leaves;
- the pieces are the 6-connected components of band ∪ free above the hub's foot (links
  keep above it: the flange and the servo mount are below); a contact is reached when the
  band voxels just behind it (1–3 mm behind c1) belong to a component that touches the
  hub (the cylinder on the driver axis over the bands' height) or the cup's side (every
  voxel beyond the sweep's largest radius, where `plan_cup` puts its wall).

The 6-connected components of the voxels a 26-connected swept set leaves cannot cross it,
and the point samples are half a voxel apart in space and time, so the model errs towards
"closed in" (a gap narrower than about a voxel counts as closed). Lengths in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull

from synth.closure import projected_normals
from synth.geometry.sweeps import ridge_frames
from synth.mechanism_io import PairSamples
from synth.undercut import (
    CLEARANCE_MM,
    RIDGE_ACROSS_MM,
    RIDGE_ALONG_MM,
    Plate,
    band_plate,
    closure_of_alive,
    poses_apply,
    refine_poses,
    ring_web,
)

REACH_VOXEL_MM = 1.5  # the bent links' search grid (synth.geometry.link_routes)
LINK_RADIUS_MM = 1.5  # the links' radius (GeometryParams.link_radius_mm)
BAND_DEPTH_MM = 4.0  # GeometryParams.band_depth_mm
BAND_WIDTH_MM = 6.0  # the band width the 1R/1R1T recipes print with (--band-width 6)
HUB_RADIUS_MM = 6.0  # GeometryParams.hub_radius_mm
_PROBE_DEPTHS_MM = (1.0, 2.0, 3.0)  # behind c1, where a contact's band material is looked for


# ReachResult.status per contact
REACHED = 0  # its band material joins the hub or the cup's side
NO_MATERIAL = 1  # the sweep leaves no band material 1-3 mm behind it
CLOSED_IN = 2  # its band material is in a pocket of the sweep that reaches neither


@dataclass(frozen=True)
class ReachResult:
    reached: np.ndarray  # (K, N) bool: status == REACHED
    status: np.ndarray  # (K, N) int8: REACHED, NO_MATERIAL or CLOSED_IN
    enclosed_fraction: np.ndarray  # (K,) the share of each pair's samples not reached


def ridge_points(ps: PairSamples, spacing_mm: float, grow_mm: float) -> np.ndarray:
    """(P,3) follower frame: points filling the crest half of the ridge section (half
    ellipse, semi-axes along + grow on n2 and across + grow on t2 × n2, centre
    c2 + along·n2), along c2 and across the section at most `spacing_mm` apart."""
    n, b = ridge_frames(ps)
    a, w = RIDGE_ALONG_MM + grow_mm, RIDGE_ACROSS_MM + grow_mm
    centre = ps.c2 + RIDGE_ALONG_MM * n
    # the section's grid: u from the centre towards the crest (−n2), v across
    us = np.linspace(0.0, a, max(2, int(np.ceil(a / spacing_mm)) + 1))
    vs = np.linspace(-w, w, max(3, int(np.ceil(2 * w / spacing_mm)) + 1))
    uu, vv = np.meshgrid(us, vs, indexing="ij")
    inside = (uu / a) ** 2 + (vv / w) ** 2 <= 1.0 + 1e-9
    uu, vv = uu[inside], vv[inside]
    # along c2: subdivide each sample interval so that points are ≤ spacing apart
    seg = np.linalg.norm(np.roll(ps.c2, -1, axis=0) - ps.c2, axis=1)
    sub = max(1, int(np.ceil(seg.max() / spacing_mm)))
    f = np.arange(sub) / sub

    def between(x: np.ndarray) -> np.ndarray:  # (N·sub, 3): x and the points between samples
        w = f[None, :, None]
        return (x[:, None] * (1 - w) + np.roll(x, -1, 0)[:, None] * w).reshape(-1, 3)

    cen, nn, bb = between(centre), between(n), between(b)
    pts = cen[:, None] - uu[None, :, None] * nn[:, None] + vv[None, :, None] * bb[:, None]
    return pts.reshape(-1, 3)


def plate_points(plate: Plate, spacing_mm: float) -> np.ndarray:
    """(P,3) follower frame: points filling the plate (its outline's even-odd region, the
    whole thickness), at most `spacing_mm` apart."""
    o = plate.outline
    if not o.polygons:
        return np.zeros((0, 3))
    allp = np.concatenate(o.polygons)
    lo, hi = allp.min(axis=0), allp.max(axis=0)
    xs = np.arange(lo[0], hi[0] + spacing_mm, spacing_mm)
    ys = np.arange(lo[1], hi[1] + spacing_mm, spacing_mm)
    xy = np.stack(np.meshgrid(xs, ys, indexing="ij"), -1).reshape(-1, 2)
    odd = np.zeros(len(xy), bool)
    for path in plate.paths:
        odd ^= path.contains_points(xy)
    # the rim too: a web narrower than the grid spacing would otherwise hold no point
    rim = plate.rim.data if plate.rim is not None else np.zeros((0, 2))
    xy = np.concatenate([xy[odd], rim[:: max(1, int(spacing_mm / 0.05))]])
    h = plate.half
    ws = np.linspace(-h, h, max(2, int(np.ceil(2 * h / spacing_mm)) + 1))
    pts = o.core + xy[:, 0, None] * o.e1 + xy[:, 1, None] * o.e2
    return (pts[:, None] + ws[None, :, None] * o.normal).reshape(-1, 3)


def follower_points(
    ps: PairSamples, ring: bool, spacing_mm: float, clearance_mm: float = CLEARANCE_MM
) -> np.ndarray:
    """(P,3) follower frame: band `ps`'s ridge and plate, grown by the clearance."""
    plate = band_plate(ps, RIDGE_ALONG_MM, clearance_mm, ring)
    return np.concatenate(
        [ridge_points(ps, spacing_mm, clearance_mm), plate_points(plate, spacing_mm)]
    )


def band_points(ps: PairSamples, spacing_mm: float, width_mm: float) -> np.ndarray:
    """(N, Q, 3) driver frame: per sample, a grid over the band's rectangle section
    (BAND_DEPTH_MM behind c1 along −n1, ±width/2 across t1 × n1)."""
    n1 = ps.n1 / np.linalg.norm(ps.n1, axis=1, keepdims=True)
    b = np.cross(ps.t1, n1)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    us = np.linspace(-BAND_DEPTH_MM, 0.0, int(np.ceil(BAND_DEPTH_MM / spacing_mm)) + 1)
    vs = np.linspace(-width_mm / 2, width_mm / 2, int(np.ceil(width_mm / spacing_mm)) + 1)
    uu, vv = (x.ravel() for x in np.meshgrid(us, vs, indexing="ij"))
    return ps.c1[:, None] + uu[None, :, None] * n1[:, None] + vv[None, :, None] * b[:, None]


def _substeps(f_to_d: np.ndarray, pts: np.ndarray, step_mm: float) -> int:
    """Poses per sample interval that keep every point's step within `step_mm`. A point's
    step between two poses is |(R' − R) p + t' − t|, a convex function of p, so its largest
    over the points is at a vertex of their hull: those alone are posed."""
    z = poses_apply(f_to_d, pts[ConvexHull(pts).vertices])
    step = float(np.linalg.norm(np.roll(z, -1, axis=0) - z, axis=-1).max())
    return max(1, int(np.ceil(step / step_mm)))


def contact_reach(
    ps: list[PairSamples],
    driver_to_follower: np.ndarray,
    ring: bool,
    voxel_mm: float = REACH_VOXEL_MM,
    band_width_mm: float = BAND_WIDTH_MM,
    clearance_mm: float = CLEARANCE_MM,
    cup_side: bool = True,
) -> ReachResult:
    """Which designed contacts of the pairs `ps` (all sampled at the same N, mm) lie on
    band material that can be joined to the hub (see the module's doc).
    driver_to_follower (N,4,4) at t_j = j/N."""
    h = voxel_mm
    f_to_d = np.linalg.inv(driver_to_follower)
    fol = [follower_points(p, ring, 0.5 * h, clearance_mm) for p in ps]
    bands = [band_points(p, 0.5 * h, band_width_mm) for p in ps]
    # the grid: the bands and the follower's sweep at the N poses, plus a margin wider than
    # an interpolated pose's departure from them (at most half a sample's step, and the
    # substeps s keep each of the s sub-steps ≤ h/2: ≤ s·h/4)
    # (a rigid motion's extreme points are the point set's hull vertices)
    z_all = [poses_apply(f_to_d, f[ConvexHull(f).vertices]).reshape(-1, 3) for f in fol]
    ext = np.concatenate([*z_all, *(b.reshape(-1, 3) for b in bands)])
    steps = [_substeps(f_to_d, f, 0.5 * h) for f in fol]
    margin = 2 * h + 0.25 * h * max(steps)
    lo = ext.min(axis=0) - margin
    hi = ext.max(axis=0) + margin
    shape = tuple(int(s) for s in np.ceil((hi - lo) / h).astype(int) + 1)
    strides = np.array([shape[1] * shape[2], shape[2], 1], np.int64)
    swept = np.zeros(shape, bool)

    def mark(grid: np.ndarray, g: np.ndarray, x: np.ndarray) -> None:
        # poses g (M,4,4) folded with the grid's scale and origin: one batched matmul
        # gives voxel coordinates (float32: half the memory traffic; 1e-7 relative of a
        # few hundred voxels is far below one)
        a = (g[:, :3, :3] / h).astype(np.float32).transpose(0, 2, 1)
        b = ((g[:, :3, 3] - lo) / h).astype(np.float32)
        v = np.matmul(x.astype(np.float32), a) + b[:, None]
        flat = v.astype(np.int64) @ strides
        grid.reshape(-1)[flat.ravel()] = True

    for f, s in zip(fol, steps, strict=True):
        g = refine_poses(f_to_d, s)
        chunk = max(1, 2_000_000 // max(1, len(f)))
        for i0 in range(0, len(g), chunk):
            mark(swept, g[i0 : i0 + chunk], f)
    band = np.zeros(shape, bool)
    for b in bands:
        mark(band, np.eye(4)[None], b.reshape(-1, 3))
    free = ~ndimage.binary_dilation(swept, iterations=max(1, int(np.ceil(LINK_RADIUS_MM / h))))
    # the targets: the hub cylinder over the bands' height, and the cup's side: every voxel
    # beyond the sweep's largest radius, over the same heights and up (where
    # `plan_cup` puts the wall)
    zc = np.concatenate([p.c1[:, 2] for p in ps])
    zmin, zmax = float(zc.min()) - band_width_mm, float(zc.max()) + band_width_mm / 2
    xs = lo[0] + (np.arange(shape[0]) + 0.5) * h
    ys = lo[1] + (np.arange(shape[1]) + 0.5) * h
    zs = lo[2] + (np.arange(shape[2]) + 0.5) * h
    r = np.hypot(xs[:, None], ys[None, :])
    # links keep above the hub's foot: the flange and the servo mount are below it
    # (synth.geometry.link_routes), so the pieces are joined through the space above only
    above = (zs >= zmin)[None, None, :]
    region = (free | (band & ~swept)) & above
    labels, _ = ndimage.label(region)  # 6-connected
    hub = (r < HUB_RADIUS_MM)[:, :, None] & ((zs >= zmin) & (zs <= zmax))[None, None, :]
    target = set(np.unique(labels[hub & region]).tolist())
    if cup_side:
        ri = np.broadcast_to(r[:, :, None], shape)[swept]
        r_cup = float(ri.max()) + h if ri.size else 0.0
        side = (r >= r_cup)[:, :, None] & above
        target |= set(np.unique(labels[side & region]).tolist())
    target.discard(0)
    tgt = np.zeros(labels.max() + 1, bool)
    tgt[list(target)] = True
    status = []
    for p in ps:
        n1 = p.n1 / np.linalg.norm(p.n1, axis=1, keepdims=True)
        material = np.zeros(len(p.c1), bool)
        ok = np.zeros(len(p.c1), bool)
        for d in _PROBE_DEPTHS_MM:
            x = p.c1 - (clearance_mm + d) * n1
            ijk = np.clip(np.floor((x - lo) / h).astype(np.int64), 0, np.array(shape) - 1)
            at = (ijk[:, 0], ijk[:, 1], ijk[:, 2])
            here = band[at] & ~swept[at]
            material |= here
            ok |= here & tgt[labels[at]]
        status.append(np.where(ok, REACHED, np.where(material, CLOSED_IN, NO_MATERIAL)))
    st = np.array(status, np.int8)
    reached_a = st == REACHED
    return ReachResult(
        reached=reached_a,
        status=st,
        enclosed_fraction=1.0 - reached_a.mean(axis=1),
    )


def reach_closure(
    cls: str,
    ps: list[PairSamples],
    g: np.ndarray,
    carved: dict,
    epsilon: float,
    band_width_mm: float = BAND_WIDTH_MM,
) -> dict:
    """The `reach` block of metrics.carved: the contacts the carve leaves *and* whose band
    material the follower's sweep does not close in (`synth.reach.contact_reach`, every
    band's sweep), and form closure with those alone. g (N,4,4): driver → follower."""
    r = contact_reach(ps, g, ring_web(cls), band_width_mm=band_width_mm)
    alive = np.asarray(carved["alive"], bool) & r.reached
    gn = np.stack([projected_normals(cls, p.p, p.n) for p in ps], axis=1)  # (N,K,D)
    dist = closure_of_alive(gn, alive.T)
    return {
        "voxel_mm": REACH_VOXEL_MM,
        "band_width_mm": band_width_mm,
        "pairs": [
            {
                "closed_in_fraction": float(np.mean(r.status[i] == CLOSED_IN)),
                "no_material_fraction": float(np.mean(r.status[i] == NO_MATERIAL)),
            }
            for i in range(len(ps))
        ],
        "E_valiTime": float(np.mean(dist < -epsilon)),
        "E_maxDist": float(np.max(dist)),
        "alive": alive.tolist(),
        "reached": r.reached.tolist(),
    }


__all__ = ["ReachResult", "contact_reach", "follower_points", "reach_closure"]
