"""Driver contact geometry from the printed driver mesh (`OUT/parts/driver.stl`).

The driver is printed carved by the follower's motion. Where the design's contacts
survive the carve, the groove wall is at the clearance from c1, and tiles built on c1
(`sim.collision`) represent it. Where a ridge sweeps through designed contacts
(`mechanism.json` `metrics.carved`), the printed groove is deeper and wider than the
design, and only the printed surface tells where the follower can touch. So, when the
geometry stage has written the part, the driver's collision geometry is built from it:

* the faces of the part near the space the grown follower ridges sweep (within
  `near_mm`) are grouped by cell (their centroids in a grid) and by outward-normal
  direction (six bins), so a group never holds the two faces of a thin wall;
* each group becomes a convex piece: the hull of its triangles' vertices and of the same
  vertices moved `back_mm` into the part (MuJoCo collides convex hulls);
* a group is split into its edge-connected parts, so two walls that share a cell (across
  a slot or a thin fin) never become one hull spanning the gap;
* a piece whose hull bridges over a concave surface by more than `tol_mm` (the depth of
  its own surface points below the hull) is split again with half the cell, down to
  `min_cell_mm`.

Whole triangles are kept in one group (by centroid), so neighbouring pieces share their
edges: no seams. The bridging depth of every piece is measured and reported (`bridge_*`).
Lengths mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import ConvexHull, QhullError, cKDTree

from synth.geometry.sweeps import ridge_section_points
from synth.mechanism_io import pair_samples, relative_poses

_DIRS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float)


@dataclass(frozen=True)
class PatchSettings:
    """Resolution of the mesh-based driver pieces (mm)."""

    cell_mm: float = 2.4  # first grid cell
    min_cell_mm: float = 0.3
    tol_mm: float = 0.03  # allowed bridging depth of a piece over the printed surface
    back_mm: float = 0.5  # thickness of a piece behind the surface
    near_mm: float = 0.6  # faces this close to the swept (grown) ridges get pieces
    poses: int = 360
    ridge_samples: int = 180


@dataclass
class Patch:
    """One convex driver piece: hull vertices (driver frame, mm), its nearest pair and
    how deep its hull bridges over the printed surface (mm)."""

    pair: int
    vertices: np.ndarray
    bridge_mm: float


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


def local_signed_distance(
    mesh: trimesh.Trimesh, centroid_tree: cKDTree, q: np.ndarray, k: int = 8
) -> np.ndarray:
    """Signed distance (> 0 inside) of points near the surface: the closest point on
    the k faces with the nearest centroids, signed by that face's normal. Exact away from
    edges for a finely meshed part; trimesh's global signed distance runs out of memory
    on parts of 10⁵ faces and 10⁵ points."""
    _, cand = centroid_tree.query(q, k=k)
    tri = mesh.triangles[cand.reshape(-1)]
    cp = trimesh.triangles.closest_point(tri, np.repeat(q, k, axis=0)).reshape(len(q), k, 3)
    d = np.linalg.norm(cp - q[:, None, :], axis=2)
    best = np.argmin(d, axis=1)
    rows = np.arange(len(q))
    face = cand[rows, best]
    side = np.sum((q - cp[rows, best]) * mesh.face_normals[face], axis=1)
    return np.where(side > 0, -d[rows, best], d[rows, best])


def _hull(points: np.ndarray, normals: np.ndarray, back: np.ndarray) -> ConvexHull:
    """Hull of surface points and their copies moved `back` into the part."""
    q = np.vstack([points, points - back[:, None] * normals])
    try:
        return ConvexHull(q)
    except QhullError:
        return ConvexHull(q + np.random.default_rng(0).normal(scale=1e-6, size=q.shape))


def _bridge(h: ConvexHull, n_front: int) -> float:
    """How deep the piece's own surface points (the first `n_front` hull input points)
    lie below its hull boundary: the hull bridging a concave surface (0 when flat or
    convex)."""
    d = h.points[:n_front] @ h.equations[:, :3].T + h.equations[:, 3]  # ≤ 0 inside
    return float(max(0.0, -np.max(d, axis=1).min()))


def _components(groups: list[np.ndarray], adjacency: np.ndarray, n_faces: int) -> list:
    """Split each face group into its edge-connected parts: two walls that share a cell
    (across a slot or a thin fin) must not become one hull spanning the gap between."""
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


def build_driver_patches(
    mesh: trimesh.Trimesh,
    mech: dict[str, Any],
    along_mm: float,
    across_mm: float,
    clearance_mm: float,
    settings: PatchSettings | None = None,
) -> DriverPatches:
    """Convex pieces of the printed driver where the follower can reach it."""
    s = settings or PatchSettings()
    swept = swept_ridge_points(mech, along_mm, across_mm, clearance_mm, s.poses, s.ridge_samples)
    tree = cKDTree(swept)
    cen = mesh.triangles_center
    tri = mesh.triangles
    rad = np.sqrt(np.max(np.sum((tri - cen[:, None, :]) ** 2, axis=2), axis=1))
    dist, _ = tree.query(cen, distance_upper_bound=s.near_mm + rad.max() + 1.0)
    faces = np.nonzero(dist - rad <= s.near_mm)[0]
    fn = mesh.face_normals
    adjacency = mesh.face_adjacency
    cen_tree = cKDTree(cen)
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
    c1 = np.concatenate([p.c1 for p in pair_samples(mech, 360)])
    c1_pair = np.repeat(np.arange(len(mech["pairs"])), 360)
    c1_tree = cKDTree(c1)
    done: list[tuple[np.ndarray, ConvexHull, float]] = []
    level = [faces]
    cell = s.cell_mm
    while level:
        groups = []
        for fids in level:
            key = np.floor(cen[fids] / cell).astype(np.int64)
            key -= key.min(axis=0)
            span = key.max(axis=0) + 1
            b = np.argmax(fn[fids] @ _DIRS.T, axis=1)
            k = ((key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]) * 6 + b
            uk, inv = np.unique(k, return_inverse=True)
            order = np.argsort(inv, kind="stable")
            bounds = np.searchsorted(inv[order], np.arange(len(uk) + 1))
            groups += [fids[order[bounds[i] : bounds[i + 1]]] for i in range(len(uk))]
        groups = _components(groups, adjacency, len(mesh.faces))
        hulls = [
            _hull(tri[g].reshape(-1, 3), np.repeat(fn[g], 3, axis=0), np.repeat(back[g], 3))
            for g in groups
        ]
        reach = np.array([_bridge(h, 3 * len(g)) for h, g in zip(hulls, groups, strict=True)])
        split = (reach > s.tol_mm) & (np.array([len(g) for g in groups]) > 1)
        last = cell / 2 < s.min_cell_mm
        level = []
        for g, h, r, sp in zip(groups, hulls, reach, split, strict=True):
            if sp and not last:
                level.append(g)
            else:
                done.append((g, h, float(r)))
        cell /= 2
    patches: list[Patch] = []
    for g, h, r in done:
        _, j = c1_tree.query(tri[g].reshape(-1, 3).mean(axis=0))
        patches.append(Patch(pair=int(c1_pair[j]), vertices=h.points[h.vertices], bridge_mm=r))
    reach = np.array([p.bridge_mm for p in patches]) if patches else np.zeros(1)
    stats = {
        "pieces": len(patches),
        "faces_covered": int(len(faces)),
        "faces_total": int(len(mesh.faces)),
        "bridge_p95_mm": float(np.percentile(reach, 95)),
        "bridge_max_mm": float(reach.max()),
        "pieces_over_tol": int((reach > s.tol_mm).sum()),
        "settings": s.__dict__,
    }
    return DriverPatches(patches=patches, settings=s, stats=stats)


def load_driver_mesh(out_dir: Path, mech: dict[str, Any]) -> trimesh.Trimesh | None:
    """OUT/parts/driver.stl (driver frame, mm) when the geometry stage wrote it."""
    rel = (mech.get("parts") or {}).get("driver")
    path = out_dir / rel if rel else out_dir / "parts" / "driver.stl"
    if not path.is_file():
        return None
    mesh = trimesh.load(path, force="mesh")
    return mesh if isinstance(mesh, trimesh.Trimesh) and len(mesh.faces) else None
