"""Convex collision pieces fitted to a printed part: the driver's contact geometry from
`OUT/parts/driver.stl` (below), and with `mpcmech sim --printed-follower` the follower's
from `OUT/parts/follower.stl` (`build_follower_pieces`; the same `fit_pieces`).

The driver is printed carved by the follower's motion. Where the design's contacts
survive the carve, the groove wall is at the clearance from c1, and tiles built on c1
(`sim.collision`) represent it. Where a ridge sweeps through designed contacts
(`mechanism.json` `metrics.carved`), the printed groove is deeper and wider than the
design, and only the printed surface tells where the follower can touch. So, when the
geometry stage has written the part, the driver's collision geometry is built from it:

* the faces of the part near the space the model's follower sweeps (its capsules, or
  the grown ridges; within `near_mm`; a face larger than half a cell is first cut,
  `refine_near`, so that only the stretch of a long flat face the follower comes near
  gets pieces) are grouped by cell (their centroids in a grid) and by outward-normal
  direction (six bins), so a group never holds the two faces of a thin wall;
* each group becomes a convex piece: the hull of its triangles' vertices and of the same
  vertices moved `back_mm` into the part (MuJoCo collides convex hulls);
* a group is split into its smooth connected parts (faces sharing a corner, normals
  within `smooth_deg`), so two walls that share a cell (across a slot or a thin fin)
  never become one hull spanning the gap;
* a piece must lie inside the part to `tol_mm` (`PartTest`, exact against the part);
  one that does not is halved (`_bisect`: across the direction its normals turn, where
  the hull of a curved wall stands off it), down to `min_cell_mm`, then made thin, then
  cut into single triangles; a triangle that still stands out (a carve sliver thinner
  than the tolerance) is left out.

Whole triangles are kept in one group (by centroid), so neighbouring pieces share their
edges: no seams. What the fit did is counted in the stats.
Lengths mm.
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import fcl
import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, HalfspaceIntersection, QhullError, cKDTree

from synth.geometry.forking import fork_context
from synth.geometry.mesh_queries import (
    local_signed_distance,
    manifold_of,
    mesh_object,
    near_surface,
)
from synth.geometry.slivers import thin_faces
from synth.geometry.sweeps import ridge_section_points
from synth.mechanism_io import pair_samples, relative_poses

_DIRS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float)


@dataclass(frozen=True)
class PatchSettings:
    """Resolution of the mesh-based driver pieces (mm)."""

    cell_mm: float = 2.4  # first grid cell
    min_cell_mm: float = 0.3
    tol_mm: float = 0.03  # a piece may stand out of the printed part this much
    back_mm: float = 0.5  # thickness of a piece behind the surface
    near_mm: float = 1.2  # faces this close to the other part's swept geometry get pieces
    poses: int = 360
    ridge_samples: int = 180
    thin_mm: float = 0.01  # a piece that does not fit at the smallest cell: this thick
    smooth_deg: float = 30.0  # faces are neighbours when they share a corner and their
    # normals are within this angle
    # faces with less material than this behind them (along the inward normal) get no
    # piece: the carve's blades and needles, which a print does not keep as modelled
    # (`synth.geometry.slivers`); 0: every face near the follower gets one
    min_feature_mm: float = 0.0


@dataclass
class Patch:
    """One convex driver piece: hull vertices (driver frame, mm), its nearest pair and
    the surface points, inward normals and depths it was made of."""

    pair: int
    vertices: np.ndarray
    front: np.ndarray  # the piece's points on the printed surface (mm)
    inward: np.ndarray  # their faces' inward unit normals
    depth: np.ndarray  # how far behind each front point the piece reaches (mm)


@dataclass
class DriverPatches:
    patches: list[Patch]
    settings: PatchSettings
    stats: dict[str, Any] = field(default_factory=dict)


def swept_ridge_points(
    mech: dict[str, Any],
    along_mm: float,
    across_mm: float,
    grow_mm: float,
    poses: int = 360,
    samples: int = 180,
) -> np.ndarray:
    """Points of every grown follower ridge posed at `poses` driver angles, driver frame."""
    g = relative_poses(mech, np.arange(poses) / poses)
    out = []
    for ps in pair_samples(mech, samples):
        sec = ridge_section_points(ps, slice(None), along_mm, across_mm, grow_mm).reshape(-1, 3)
        out.append((np.einsum("tab,jb->tja", g[:, :3, :3], sec) + g[:, None, :3, 3]).reshape(-1, 3))
    return np.concatenate(out)


def swept_capsule_axes(
    mech: dict[str, Any], capsules: list, poses: int = 360, step_mm: float = 0.25
) -> tuple[np.ndarray, float]:
    """Points along every capsule's axis (≤ `step_mm` apart) posed at `poses` driver
    angles (driver frame), and the largest capsule radius: a point of the driver within
    d of the capsules' swept surface is within d + radius of these points (+ the chord
    sag of the sampling, ≤ step_mm²/8r)."""
    pts = []
    for c in capsules:
        n = max(2, int(np.ceil(np.linalg.norm(c.p1 - c.p0) / step_mm)) + 1)
        u = np.linspace(0.0, 1.0, n)[:, None]
        pts.append(c.p0 + u * (c.p1 - c.p0))
    axis = np.concatenate(pts)
    g = relative_poses(mech, np.arange(poses) / poses)
    swept = np.einsum("tab,jb->tja", g[:, :3, :3], axis) + g[:, None, :3, 3]
    return swept.reshape(-1, 3), max(float(c.radius) for c in capsules)


def swept_part_points(
    mech: dict[str, Any],
    mesh: trimesh.Trimesh,
    poses: int = 360,
    edge_mm: float = 0.6,
    voxel_mm: float = 0.5,
) -> tuple[np.ndarray, float]:
    """The surface of a printed follower (`mesh`, follower frame) swept over the motion:
    one point per occupied `voxel_mm` cell (driver frame) of the part's vertices, its
    faces first cut to edges ≤ `edge_mm`, posed at `poses` driver angles; and the slack:
    a driver point within d of the follower's surface at any of the poses — or between
    two of them — is within d + slack of a returned point.

    slack = edge/√3 (a point of a face to its nearest corner) + half a cell's diagonal
    + half the farthest any vertex moves from one pose to the next."""
    v, _ = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, edge_mm)
    g = relative_poses(mech, np.arange(poses) / poses)
    # the occupied cells as one boolean grid over the swept bounds (the posed corners of
    # the part's box bound every posed vertex; a 100 mm part: 200³ cells, 8 MB): the
    # same cells in the same (i, j, k) order as merging sorted cell keys pose by pose,
    # 8.4 s instead of 25 s on the CI's 1R1T (np.union1d took 13 s of it)
    lo_v, hi_v = v.min(axis=0), v.max(axis=0)
    box = np.array([[(lo_v, hi_v)[(c >> a) & 1][a] for a in range(3)] for c in range(8)])
    ends = np.einsum("tab,jb->tja", g[:, :3, :3], box) + g[:, None, :3, 3]
    lo = np.floor(ends.reshape(-1, 3).min(axis=0) / voxel_mm).astype(np.int64) - 1
    dims = np.floor(ends.reshape(-1, 3).max(axis=0) / voxel_mm).astype(np.int64) - lo + 2
    grid = np.zeros(int(np.prod(dims)), bool)
    stride = np.array([dims[1] * dims[2], dims[2], 1], np.int64)
    step = 0.0
    prev = v @ g[-1, :3, :3].T + g[-1, :3, 3]
    for t in range(poses):
        w = v @ g[t, :3, :3].T + g[t, :3, 3]
        step = max(step, float(np.sqrt(np.max(np.sum((w - prev) ** 2, axis=1)))))
        prev = w
        grid[(np.floor(w / voxel_mm).astype(np.int64) - lo) @ stride] = True
    cell = np.argwhere(grid.reshape(dims)) + lo
    slack = edge_mm / np.sqrt(3.0) + 0.5 * np.sqrt(3.0) * voxel_mm + 0.5 * step
    return (cell + 0.5) * voxel_mm, float(slack)


def _face_radius(tri: np.ndarray) -> np.ndarray:
    """Distance from each triangle's centroid to its farthest corner (mm)."""
    c = tri.mean(axis=1)
    return np.sqrt(np.max(np.sum((tri - c[:, None, :]) ** 2, axis=2), axis=1))


def refine_near(
    mesh: trimesh.Trimesh, tree: cKDTree, near_mm: float, max_radius_mm: float
) -> trimesh.Trimesh:
    """The part's surface with every face that may come within `near_mm` of the swept
    ridges (points in `tree`) cut by longest-edge bisection until no corner is more than
    `max_radius_mm` from its centroid; faces farther away stay whole.

    A flat face of the carve or the hub can be tens of mm long: judged by its centroid
    and size it is "near" wherever any of it is, and its piece reaches the whole length
    of the face. On the default 3R that made the faces within reach 58 000 mm² where the
    ridges come near 4 800 mm², and long sliver pieces that every follower capsule along
    them has to be tested against in MuJoCo. The surface is the same (the children of a
    face lie in its plane, wound like it); neighbours of a cut face meet it at T-junctions,
    which only keeps the pieces across such an edge apart."""
    tri = mesh.triangles.copy()
    out = []
    while len(tri):
        rad = _face_radius(tri)
        dist, _ = tree.query(tri.mean(axis=1), distance_upper_bound=near_mm + rad.max() + 1.0)
        keep = (rad <= max_radius_mm) | (dist - rad > near_mm)
        out.append(tri[keep])
        cut = tri[~keep]
        if not len(cut):
            break
        # bisect the longest edge: corners (a, b, c) with a–b longest → (a, m, c), (m, b, c)
        e = np.stack([cut[:, 1] - cut[:, 0], cut[:, 2] - cut[:, 1], cut[:, 0] - cut[:, 2]], 1)
        k = np.argmax(np.sum(e**2, axis=2), axis=1)
        rows = np.arange(len(cut))
        a = cut[rows, k]
        b = cut[rows, (k + 1) % 3]
        c = cut[rows, (k + 2) % 3]
        m = 0.5 * (a + b)
        tri = np.concatenate([np.stack([a, m, c], 1), np.stack([m, b, c], 1)])
    tri = np.concatenate(out)
    if len(tri) == len(mesh.faces):
        return mesh
    return trimesh.Trimesh(
        vertices=tri.reshape(-1, 3), faces=np.arange(3 * len(tri)).reshape(-1, 3), process=True
    )


def wall_depth(mesh: trimesh.Trimesh, faces: np.ndarray, probes: np.ndarray) -> np.ndarray:
    """How far behind each face (along its inward normal) the part stays solid, up to
    the largest probe depth: the first probe whose nearest face centroid sees it from
    outside ends the wall. Thin walls and slivers left by the carve get thin pieces, so
    no piece reaches out of the part's other side."""
    cen = mesh.triangles_center
    fn = mesh.face_normals
    tree = cKDTree(cen)
    depth = np.full(len(faces), probes[-1])
    solid = np.ones(len(faces), dtype=bool)
    for k in probes:
        q = cen[faces] - k * fn[faces]
        _, j = tree.query(q)
        inside = np.sum((q - cen[j]) * fn[j], axis=1) < 0.0
        ended = solid & ~inside
        depth[ended] = k
        solid &= inside
    return depth


def _hull(points: np.ndarray, normals: np.ndarray, back: np.ndarray) -> ConvexHull:
    """Hull of surface points and their copies moved `back` into the part."""
    q = np.vstack([points, points - back[:, None] * normals])
    try:
        return ConvexHull(q)
    except QhullError:
        return ConvexHull(q + np.random.default_rng(0).normal(scale=1e-6, size=q.shape))


def _grid_groups(fids: np.ndarray, cen: np.ndarray, fn: np.ndarray, cell: float) -> list:
    """Faces grouped by the grid cell of their centroid and by their normal's bin."""
    key = np.floor(cen[fids] / cell).astype(np.int64)
    key -= key.min(axis=0)
    span = key.max(axis=0) + 1
    b = np.argmax(fn[fids] @ _DIRS.T, axis=1)
    k = ((key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]) * 6 + b
    uk, inv = np.unique(k, return_inverse=True)
    order = np.argsort(inv, kind="stable")
    bounds = np.searchsorted(inv[order], np.arange(len(uk) + 1))
    return [fids[order[bounds[i] : bounds[i + 1]]] for i in range(len(uk))]


def _bisect(fids: np.ndarray, cen: np.ndarray, fn: np.ndarray) -> list:
    """A group that does not fit, halved across the direction its face normals turn
    most (a groove's curvature: the hull of a curved wall stands off it by the sagitta
    across that direction), else across its longest spread; split at the median."""
    if len(fids) < 2:
        return [fids]
    c = cen[fids] - cen[fids].mean(axis=0)
    n = fn[fids] - fn[fids].mean(axis=0)
    # Along a principal direction v of the centroids (spread² w), the normals change
    # at the rate |nᵀc v| / w; the sagitta of a hull over that stretch goes as the rate
    # times the spread², i.e. as |nᵀc v|: cut across the largest.
    _, v = np.linalg.eigh(c.T @ c)
    sag = np.linalg.norm(n.T @ c @ v, axis=0)
    axis = v[:, int(np.argmax(sag))] if sag.max() > 1e-9 else v[:, -1]
    t = c @ axis
    cut = t <= np.median(t)
    if cut.all() or not cut.any():
        cut = np.arange(len(fids)) < len(fids) // 2
    return [fids[cut], fids[~cut]]


def _extent(tri: np.ndarray) -> float:
    """Largest spread of a group's corners along the coordinate axes (mm)."""
    p = tri.reshape(-1, 3)
    return float(np.ptp(p, axis=0).max())


def smooth_adjacency(mesh: trimesh.Trimesh, max_deg: float) -> np.ndarray:
    """Pairs of faces that share a corner and whose normals differ by less than
    `max_deg`: the neighbours on one smooth stretch of surface. Corners, not edges, so
    that the faces either side of a T-junction (a face cut by `refine_near` beside one
    that was not) are neighbours; the normals, so that the two sides of a thin fin or
    the two walls of a slot, which meet at a sharp edge, are not."""
    nf = len(mesh.faces)
    inc = coo_matrix(
        (np.ones(3 * nf), (np.repeat(np.arange(nf), 3), mesh.faces.reshape(-1))),
        shape=(nf, len(mesh.vertices)),
    ).tocsr()
    share = (inc @ inc.T).tocoo()
    a, b = share.row, share.col
    keep = a < b
    a, b = a[keep], b[keep]
    fn = mesh.face_normals
    ok = np.sum(fn[a] * fn[b], axis=1) > np.cos(np.radians(max_deg))
    return np.stack([a[ok], b[ok]], axis=1)


def _components(groups: list[np.ndarray], adjacency: np.ndarray, n_faces: int) -> list:
    """Split each face group into its connected parts (`adjacency`: face pairs): two
    walls that share a cell (across a slot or a thin fin) must not become one hull
    spanning the gap between."""
    gid = np.full(n_faces, -1)
    for i, g in enumerate(groups):
        gid[g] = i
    a, b = adjacency[:, 0], adjacency[:, 1]
    keep = (gid[a] >= 0) & (gid[a] == gid[b])
    graph = coo_matrix((np.ones(int(keep.sum())), (a[keep], b[keep])), shape=(n_faces, n_faces))
    _, label = connected_components(graph, directed=False)
    out = []
    for g in groups:
        lab = label[g]
        if np.all(lab == lab[0]):
            out.append(g)
        else:
            out += [g[lab == v] for v in np.unique(lab)]
    return out


class PartTest:
    """Is a convex piece inside the printed part? Exact tests against the part itself:
    the hull, eroded by `tol`, must not cross the part's surface
    (python-fcl, the convex piece against the part's BVH: a hull bridging a concave
    surface, or a back offset leaving the part beside its face) and must lie inside it
    (ray parity of its centre with manifold3d: a piece on a fin thinner than tol is
    outside). A vertex test cannot see either: a hull of points on a concave surface has
    them all on its boundary while it spans the groove, and on a knife-edge fin of the
    carve the inward normal leads out of the other side at once."""

    _RAYS = ((0.5377, 0.3119, 0.7834), (-0.6712, 0.5523, -0.4944))

    def __init__(self, mesh: trimesh.Trimesh, tol_mm: float) -> None:
        self.surface = mesh_object(mesh)
        self.solid = manifold_of(mesh)
        self.far = float(np.ptp(mesh.vertices, axis=0).max()) * 2.0 + 10.0
        self.tol = tol_mm

    def inside(self, point: np.ndarray) -> bool:
        """Both oblique rays cross the surface an odd number of times."""
        for d in self._RAYS:
            end = point + self.far * np.asarray(d)
            if len(self.solid.ray_cast(tuple(point), tuple(end))) % 2 == 0:
                return False
        return True

    def near_or_inside(self, point: np.ndarray, tol_mm: float | None = None) -> bool:
        """Inside the part, or outside it by at most `tol_mm` (default: tol)."""
        if self.inside(point):
            return True
        sphere = fcl.CollisionObject(fcl.Sphere(0.0), fcl.Transform(point))
        reach = self.tol if tol_mm is None else tol_mm
        return fcl.distance(sphere, self.surface, fcl.DistanceRequest()) <= reach

    def triangle_fits(self, front: np.ndarray, inward: np.ndarray, depth: np.ndarray) -> bool:
        """One triangle and its copy `depth` (thin) behind: a flat prism stands out of the
        part farthest at a corner (beside an acute edge of the carve), so its corners
        and centre must be inside or within tol of the part."""
        pts = np.vstack([front, front + depth[:, None] * inward])
        return all(self.near_or_inside(p) for p in np.vstack([pts, pts.mean(axis=0)]))

    def _eroded(self, pts: np.ndarray, h: ConvexHull | None = None) -> np.ndarray | None:
        """The hull of `pts` (`h` if given) with every face plane moved tol inwards (its
        vertices), or None when it is too thin for that (under 2·tol around its centre)."""
        if h is None:
            try:
                h = ConvexHull(pts)
            except QhullError:
                return None
        eq = h.equations.copy()
        eq[:, 3] += self.tol  # n·x + d ≤ −tol
        centre = pts[h.vertices].mean(axis=0)
        if np.max(eq[:, :3] @ centre + eq[:, 3]) >= -1e-9:
            return None
        try:
            return HalfspaceIntersection(eq, centre).intersections
        except QhullError:
            return None

    def _core_fits(self, core: np.ndarray) -> bool:
        """Centre inside the part, hull not crossing its surface."""
        if not self.inside(core.mean(axis=0)):
            return False
        try:
            hc = ConvexHull(core)
        except QhullError:
            return True  # flat to rounding, its centre inside
        faces = np.hstack([np.full((len(hc.simplices), 1), 3), hc.simplices]).ravel()
        piece = fcl.CollisionObject(fcl.Convex(core, len(hc.simplices), faces))
        return fcl.collide(piece, self.surface, fcl.CollisionRequest(), fcl.CollisionResult()) == 0

    def hull_fits(self, pts: np.ndarray) -> bool:
        """The hull of `pts` lies inside the part to tol (eroded by tol, it stays inside)."""
        core = self._eroded(pts)
        return self.inside(pts.mean(axis=0)) if core is None else self._core_fits(core)

    def back_corners_fit(
        self,
        front: np.ndarray,
        inward: np.ndarray,
        depth: np.ndarray,
        hull: ConvexHull | None = None,
    ) -> bool:
        """The hull's corners behind the surface (`front + depth·inward`, deeper than
        tol) are inside the part or within tol of it. The erosion in `fits` removes every
        part of a hull thinner than 2·tol, so it cannot see a thin blade: a back corner
        carried through a thin wedge of the carve and out of its other side (demo 1R1T,
        2026-12-23: 88 of 39 707 driver pieces had a corner 0.03–0.22 mm out of the
        printed driver, and MuJoCo met the follower 0.062 mm deep there at a target
        pose). The front points lie on the part's surface by construction. Without
        `hull` (a flat piece qhull could not take), every back point is tested."""
        if hull is None:
            k = np.arange(len(front))
        else:
            k = hull.vertices[hull.vertices >= len(front)] - len(front)
        k = k[depth[k] > self.tol]
        back = front[k] + depth[k, None] * inward[k]
        # `front` is whole triangles (`fit_pieces`). A corner reached from just inside
        # its triangle's centre by a segment that crosses no surface is inside: one
        # short ray instead of two across the part (6 against 23 µs; about 2 % of the
        # corners need the full test).
        start = front.reshape(-1, 3, 3).mean(axis=1)[k // 3] + 1e-4 * inward[k]
        return all(
            len(self.solid.ray_cast(tuple(a), tuple(q))) == 0 or self.near_or_inside(q)
            for a, q in zip(start, back, strict=True)
        )

    def fits(
        self,
        front: np.ndarray,
        inward: np.ndarray,
        depth: np.ndarray,
        hull: ConvexHull | None = None,
    ) -> bool:
        """The piece (front points and their copies `depth` behind), eroded by tol: every
        face plane of its hull moved tol inwards. Eroded, a piece whose side face lies in
        the plane of a neighbouring face (a box edge) no longer touches it; one that
        reaches out of the part by more than tol still crosses the surface, unless it is
        a blade thinner than 2·tol, which `back_corners_fit` finds. `hull`: the piece's
        hull if already taken."""
        pts = np.vstack([front, front + depth[:, None] * inward])
        if not self.back_corners_fit(front, inward, depth, hull):
            return False
        core = self._eroded(pts, hull)
        if core is None:
            # too thin to erode (a sliver triangle): sink it tol behind its surface and
            # pull its points tol towards its centre, so that a side lying in the plane
            # of a neighbouring face (a sliver along a box edge) does not touch it
            core = np.vstack([front + self.tol * inward, pts[len(front) :] + self.tol * inward])
            off = core - core.mean(axis=0)
            r = np.linalg.norm(off, axis=1, keepdims=True)
            core = core - off * np.minimum(self.tol, 0.5 * r) / np.maximum(r, 1e-12)
        return self._core_fits(core)


_WORKER_TEST: PartTest | None = None  # a forked worker's copy of the part test


def _init_fit_worker(test: PartTest) -> None:
    global _WORKER_TEST
    _WORKER_TEST = test


def fitted_hull(
    test: PartTest, kind: str, front: np.ndarray, inward: np.ndarray, depth: np.ndarray
) -> np.ndarray | None:
    """The piece's hull vertices if it fits the part (`test.fits`, kind "piece", or
    `test.triangle_fits`), else None: the hull is taken where the test runs, once for
    both (in the fit workers; in the parent it took 6-7 s of a 62 s model build on the
    CI's 1R1T)."""
    if kind == "piece":
        try:
            h = ConvexHull(np.vstack([front, front + depth[:, None] * inward]))
        except QhullError:
            h = None
        if not test.fits(front, inward, depth, h):
            return None
    elif not test.triangle_fits(front, inward, depth):
        return None
    if kind != "piece" or h is None:
        h = _hull(front, -inward, depth)
    return h.points[h.vertices]


def _fits_chunk(job: tuple[str, list]) -> list[np.ndarray | None]:
    kind, items = job
    assert _WORKER_TEST is not None
    return [fitted_hull(_WORKER_TEST, kind, *it) for it in items]


def _fit_pool(test: PartTest) -> ProcessPoolExecutor | None:
    """Two forked workers holding the part test (fcl and manifold objects are inherited by
    the fork, never pickled); None where the platform does not fork."""
    ctx = fork_context()
    if ctx is None:
        return None
    return ProcessPoolExecutor(2, mp_context=ctx, initializer=_init_fit_worker, initargs=(test,))


def build_driver_patches(
    mesh: trimesh.Trimesh,
    mech: dict[str, Any],
    along_mm: float,
    across_mm: float,
    clearance_mm: float,
    settings: PatchSettings | None = None,
    capsules: list | None = None,
    follower: trimesh.Trimesh | None = None,
) -> DriverPatches:
    """Convex pieces of the printed driver where the follower can reach it, each inside
    the part to `tol_mm` (`PartTest`): a face group that does not fit is halved; below
    `min_cell_mm` it is made thin (`thin_mm` behind its surface), then split into single
    triangles (a triangle cannot bridge), and a triangle piece that still does not fit
    (a sliver thinner than the tolerance) is left out.

    `capsules` (`sim.collision.Capsule`, follower frame): the model's follower. Given,
    pieces are made only where these can reach (within `near_mm` of their swept
    surface), not wherever the whole grown ridge sweeps: a driver face that only the
    ridge's flanks come near meets no follower geometry in MuJoCo.

    `follower` (the printed follower, follower frame; `mpcmech sim --printed-follower`):
    pieces wherever the whole printed follower's surface comes within `near_mm` over the
    motion (`swept_part_points`), not only its ridges: its plates, connectors and pads
    meet the driver too when the follower strays (on the 3R, the cup's rim)."""
    s = settings or PatchSettings()
    if follower is not None:
        swept, slack = swept_part_points(mech, follower, s.poses)
        reach = s.near_mm + slack
    elif capsules:
        swept, reach = swept_capsule_axes(mech, capsules, s.poses)
        reach += s.near_mm
    else:
        swept = swept_ridge_points(
            mech, along_mm, across_mm, clearance_mm, s.poses, s.ridge_samples
        )
        reach = s.near_mm
    return fit_pieces(mesh, cKDTree(swept), reach, *_curve_labels(mech, "c1"), s)


def _curve_labels(mech: dict[str, Any], curve: str, n: int = 360) -> tuple[np.ndarray, np.ndarray]:
    """Every pair's contact curve `curve` ("c1": driver frame, "c2": follower frame) at n
    samples, and the pair of each sample: a piece is labelled with its nearest one."""
    pts = np.concatenate([getattr(p, curve) for p in pair_samples(mech, n)])
    return pts, np.repeat(np.arange(len(mech["pairs"])), n)


def fit_pieces(
    mesh: trimesh.Trimesh,
    tree: cKDTree,
    reach: float,
    label_points: np.ndarray,
    label_pair: np.ndarray,
    s: PatchSettings,
) -> DriverPatches:
    """The convex pieces of a printed part (`mesh`, its own frame) on its faces within
    `reach` of the points in `tree` (the other part's geometry swept over the motion, in
    this part's frame); each piece labelled with the pair of its nearest label point."""
    test = PartTest(mesh, s.tol_mm)  # against the part itself, not the refined copy
    n_part_faces = len(mesh.faces)
    mesh = refine_near(mesh, tree, reach, s.cell_mm / 2)
    cen = mesh.triangles_center
    tri = mesh.triangles
    rad = _face_radius(tri)
    dist, _ = tree.query(cen, distance_upper_bound=reach + rad.max() + 1.0)
    faces = np.nonzero(dist - rad <= reach)[0]
    fn = mesh.face_normals
    cen_tree = cKDTree(cen)
    n_slivers, sliver_area = 0, 0.0
    if s.min_feature_mm > 0:
        thin, _ = thin_faces(mesh, s.min_feature_mm, faces=faces, tree=cen_tree)
        n_slivers, sliver_area = len(thin), float(mesh.area_faces[thin].sum())
        faces = np.setdiff1d(faces, thin)
    adjacency = smooth_adjacency(mesh, s.smooth_deg)
    probes = np.linspace(s.back_mm / 10, s.back_mm, 10)
    back = np.zeros(len(mesh.faces))
    # 0.8 of the measured wall, so the probe step cannot carry a piece through it
    back[faces] = np.maximum(0.8 * (wall_depth(mesh, faces, probes) - probes[0]), 0.01)
    # The probe test is approximate near edges: check every face's back vertices
    # against the part and halve the offset where one is outside, until none is.
    todo_f = faces
    for _ in range(6):
        q = (tri[todo_f] - back[todo_f][:, None, None] * fn[todo_f][:, None, :]).reshape(-1, 3)
        bad = local_signed_distance(mesh, cen_tree, q).reshape(-1, 3).min(axis=1) < -0.002
        if not bad.any():
            break
        todo_f = todo_f[bad]
        back[todo_f] = np.maximum(back[todo_f] * 0.5, 0.002)
    pool = _fit_pool(test)

    def fits_all(kind: str, items: list) -> list[np.ndarray | None]:
        """`fitted_hull` of every item, on both cores where the platform forks."""
        if pool is None or len(items) < 64:
            return [fitted_hull(test, kind, *it) for it in items]
        half = (len(items) + 1) // 2
        parts = pool.map(_fits_chunk, [(kind, items[:half]), (kind, items[half:])])
        return [o for part in parts for o in part]

    def piece(g: np.ndarray, thin: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        front = tri[g].reshape(-1, 3)
        inward = -np.repeat(fn[g], 3, axis=0)
        depth = np.full(len(front), s.thin_mm) if thin else np.repeat(back[g], 3)
        return front, inward, depth

    c1_tree = cKDTree(label_points)
    done: list[tuple[tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray]] = []
    counts = {"split": 0, "thin": 0, "triangles": 0, "left_out_triangles": 0}
    groups = _grid_groups(faces, cen, fn, s.cell_mm)
    while groups:
        groups = _components(groups, adjacency, len(mesh.faces))
        pcs = [piece(g) for g in groups]
        hulls = fits_all("piece", pcs)
        failed = [g for g, h in zip(groups, hulls, strict=True) if h is None]
        done += [(pc, h) for pc, h in zip(pcs, hulls, strict=True) if h is not None]
        more = [len(g) > 1 and _extent(tri[g]) >= 2 * s.min_cell_mm for g in failed]
        counts["split"] += sum(more)
        groups = [h for g, m in zip(failed, more, strict=True) if m for h in _bisect(g, cen, fn)]
        rest = [g for g, m in zip(failed, more, strict=True) if not m]
        thins = [piece(g, thin=True) for g in rest]
        hulls = fits_all("piece", thins)
        counts["thin"] += sum(h is not None for h in hulls)
        done += [(pt, h) for pt, h in zip(thins, hulls, strict=True) if h is not None]
        still = [g for g, h in zip(rest, hulls, strict=True) if h is None]
        ones = [piece(np.array([f]), thin=True) for g in still for f in g]
        hulls = fits_all("triangle", ones)
        kept = sum(h is not None for h in hulls)
        counts["triangles"] += kept
        counts["left_out_triangles"] += len(ones) - kept
        done += [(one, h) for one, h in zip(ones, hulls, strict=True) if h is not None]
    if pool is not None:
        pool.shutdown()
    label = label_pair[c1_tree.query([pc[0].mean(axis=0) for pc, _ in done])[1]] if done else []
    patches = [
        Patch(int(lab), h, front, inward, depth)
        for lab, ((front, inward, depth), h) in zip(label, done, strict=True)
    ]
    stats = {
        "pieces": len(patches),
        "faces_covered": int(len(faces)),
        "faces_total": int(n_part_faces),
        "faces_after_refinement": int(len(mesh.faces)),
        "area_covered_mm2": float(mesh.area_faces[faces].sum()),
        "fit_to_part_tol_mm": s.tol_mm,
        "groups_split": counts["split"],
        "made_thin": counts["thin"],
        "triangle_pieces": counts["triangles"],
        "triangles_left_out": counts["left_out_triangles"],
        "sliver_faces_left_out": n_slivers,
        "sliver_area_left_out_mm2": sliver_area,
        "settings": s.__dict__,
    }
    return DriverPatches(patches=patches, settings=s, stats=stats)


def build_follower_pieces(
    mesh: trimesh.Trimesh,
    mech: dict[str, Any],
    driver_points: np.ndarray,
    settings: PatchSettings | None = None,
    poses: int = 120,
) -> DriverPatches:
    """Convex pieces of the printed follower (`mesh`, follower frame) where the driver
    comes near it: `driver_points` (driver frame, e.g. the driver pieces' surface points)
    posed into the follower frame at `poses` driver angles. The crest capsules model the
    designed contact only; where the follower strays from its target its ridges' flanks,
    bases and plates meet the driver too."""
    s = settings or PatchSettings()
    g = np.linalg.inv(relative_poses(mech, np.arange(poses) / poses))  # driver → follower
    pts = driver_points[:: max(1, len(driver_points) // 20000)]
    swept = (np.einsum("tab,jb->tja", g[:, :3, :3], pts) + g[:, None, :3, 3]).reshape(-1, 3)
    return fit_pieces(mesh, cKDTree(swept), s.near_mm, *_curve_labels(mech, "c2"), s)


def missing_material(
    mech: dict[str, Any],
    driver: trimesh.Trimesh,
    follower: trimesh.Trimesh,
    patches: list[Patch],
    reach_mm: float = 0.5,
    samples: int = 20000,
    poses: int = 36,
    tol_mm: float = 0.05,
    min_feature_mm: float = 0.0,
) -> dict[str, Any]:
    """Printed driver surface the model has no piece for, where the printed follower comes
    near: `samples` points on `driver` (random, seeded), and at `poses` target poses those
    within `reach_mm` of `follower`'s surface (python-fcl, `near_surface`); a point is
    covered when it lies inside a piece's hull grown by `tol_mm`. The counterpart of
    `phantom_contacts` (material the model has and the print has not): here the print has
    material the model's follower can meet and the model has none. With `min_feature_mm`
    (`PatchSettings.min_feature_mm`, the slivers the pieces leave out on purpose) points
    on faces with less material than that behind them are not tested, only counted."""
    pts, fidx = trimesh.sample.sample_surface(driver, samples, seed=1)
    pts = np.asarray(pts, float)
    on_slivers = np.zeros(len(pts), dtype=bool)
    if min_feature_mm > 0:
        thin, _ = thin_faces(driver, min_feature_mm, faces=np.unique(fidx))
        on_slivers = np.isin(fidx, thin)
    g = relative_poses(mech, np.arange(poses) / poses)
    # nearest vertex of the follower cut to ≤ edge: within reach + edge/√3 when the surface is
    edge = 0.6
    v, _ = trimesh.remesh.subdivide_to_size(follower.vertices, follower.faces, edge)
    vtree = cKDTree(v)
    surface = mesh_object(follower)
    first = np.full(len(pts), np.nan)
    for t in range(poses):
        gi = np.linalg.inv(g[t])
        pf = pts @ gi[:3, :3].T + gi[:3, 3]
        d, _ = vtree.query(pf, distance_upper_bound=reach_mm + edge / np.sqrt(3.0))
        cand = np.nonzero(np.isfinite(d) & np.isnan(first))[0]
        if len(cand):
            hit = cand[near_surface(follower, pf[cand], reach_mm, surface)]
            first[hit] = 360.0 * t / poses
    near_slivers = int(np.sum(np.isfinite(first) & on_slivers))
    near = np.nonzero(np.isfinite(first) & ~on_slivers)[0]
    cen = np.array([pc.vertices.mean(axis=0) for pc in patches]).reshape(-1, 3)
    rad = max(
        (
            float(np.linalg.norm(pc.vertices - c, axis=1).max())
            for pc, c in zip(patches, cen, strict=True)
        ),
        default=0.0,
    )
    tree = cKDTree(cen) if len(cen) else None
    eqs: dict[int, np.ndarray] = {}
    covered = np.zeros(len(near), dtype=bool)
    for k, i in enumerate(near):
        for j in tree.query_ball_point(pts[i], rad + tol_mm) if tree is not None else []:
            if j not in eqs:
                eqs[j] = ConvexHull(patches[j].vertices).equations
            e = eqs[j]
            if float((e[:, :3] @ pts[i] + e[:, 3]).max()) <= tol_mm:
                covered[k] = True
                break
    miss = near[~covered]
    out: dict[str, Any] = {
        "method": "driver surface samples within reach of the printed follower at target "
        "poses, inside no piece's hull grown by tol",
        "samples": samples,
        "poses": poses,
        "reach_mm": reach_mm,
        "tol_mm": tol_mm,
        "near": int(len(near)),
        "uncovered": int(len(miss)),
        "fraction_uncovered": float(len(miss) / len(near)) if len(near) else 0.0,
        "min_feature_mm": min_feature_mm,
        "near_on_slivers_left_out": near_slivers,
    }
    if len(miss):
        m0 = miss[int(np.argmin(first[miss]))]  # the bare point the follower meets first
        out["first_uncovered_mm"] = [round(float(x), 2) for x in pts[m0]]
        out["first_uncovered_at_driver_angle_deg"] = float(first[m0])
    return out


def load_part_mesh(out_dir: Path, mech: dict[str, Any], part: str) -> trimesh.Trimesh | None:
    """OUT/parts/<part>.stl (its own frame, mm) when the geometry stage wrote it."""
    rel = (mech.get("parts") or {}).get(part)
    path = out_dir / rel if rel else out_dir / "parts" / f"{part}.stl"
    if not path.is_file():
        return None
    mesh = trimesh.load(path, force="mesh")
    return mesh if isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) else None


def load_driver_mesh(out_dir: Path, mech: dict[str, Any]) -> trimesh.Trimesh | None:
    """OUT/parts/driver.stl (driver frame, mm) when the geometry stage wrote it."""
    return load_part_mesh(out_dir, mech, "driver")
