"""The carve's slivers: where the printed driver is thinner than a printer makes.

The driver is the blank minus the follower's swept pieces (`parts.carve_cutter`). Where
two cuts nearly meet (two ridges' grooves, a groove and the play carve of a band's rim)
they leave blades and needles of material 0.04–0.3 mm thick: on the K = 11
figure_eight_3r at 20 mm/unit with the rim play carve 24 049 of the driver's 803 756
faces (755 mm²) have less than 0.2 mm behind them. No FDM print keeps such a feature
as modelled (a slicer drops it or widens it to one bead, and a blade one bead wide
bends or breaks under the contact forces); in the simulator it stays rigid, and a
follower ridge caught on it is held by faces whose normals point every way (that 3R's
−z jam at 218.6° and +x jam at 1 170.5°, twenty-sixth session: each a ridge vertex
against a needle that fills about 1 % of a 0.3 mm ball around the contact).
`thin_faces` finds them, so that the simulator can leave them out of the driver's
contact pieces (`sim.part_pieces`, `PatchSettings.min_feature_mm`). Lengths mm.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.sparse import csr_matrix
from scipy.spatial import cKDTree


def _closest(
    mesh: trimesh.Trimesh, q: np.ndarray, qi: np.ndarray, fi: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Per (point q[qi], face fi) pair: the distance to the face's closest point and the
    offset from it along the face's normal (chunks of 10⁶ pairs)."""
    d = np.empty(len(qi))
    along = np.empty(len(qi))
    for c in range(0, len(qi), 1_000_000):
        s = slice(c, c + 1_000_000)
        cp = trimesh.triangles.closest_point(mesh.triangles[fi[s]], q[qi[s]])
        off = q[qi[s]] - cp
        d[s] = np.linalg.norm(off, axis=1)
        along[s] = np.einsum("ij,ij->i", off, mesh.face_normals[fi[s]])
    return d, along


def _vertex_faces(mesh: trimesh.Trimesh) -> csr_matrix:
    """Vertex → incident faces, sparse (trimesh's padded `vertex_faces` is V × the
    largest degree: 23 GB on a refined 3R driver, whose fan vertices have thousands)."""
    f = np.asarray(mesh.faces)
    rows = f.reshape(-1)
    cols = np.repeat(np.arange(len(f)), 3)
    return csr_matrix((np.ones(len(rows), bool), (rows, cols)), shape=(len(mesh.vertices), len(f)))


def signed_distance(
    mesh: trimesh.Trimesh,
    tree: cKDTree,
    q: np.ndarray,
    k: int = 8,
    incident: csr_matrix | None = None,
) -> np.ndarray:
    """Signed distance (> 0 inside) of points near the surface: the closest point on the
    k faces with the nearest centroids. Its side is taken from the faces around that
    closest point (every face at a corner of the face it lies on): where it is on an edge
    or a corner several of them share it, and the one whose normal is most aligned with
    the offset says the side, the face the point lies in front of or behind, not beside.
    (At a knife edge or a needle's tip the faces' normals are more than 90° apart, and
    any one of them can give the wrong side; the nearest centroids can all be on one of
    them, where that face is finely meshed and the other not.) `incident`: the mesh's
    `_vertex_faces`, when the caller queries it more than once."""
    m = len(q)
    _, cand = tree.query(q, k=k)
    d, _ = _closest(mesh, q, np.repeat(np.arange(m), k), cand.reshape(-1))
    best = cand[np.arange(m), np.argmin(d.reshape(m, k), axis=1)]
    vf = incident if incident is not None else _vertex_faces(mesh)
    corners = mesh.faces[best].reshape(-1)  # (3m,)
    counts = vf.indptr[corners + 1] - vf.indptr[corners]
    starts = np.repeat(vf.indptr[corners], counts)
    within = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
    fi = vf.indices[starts + within]
    qi = np.repeat(np.repeat(np.arange(m), 3), counts)
    d, along = _closest(mesh, q, qi, fi)
    dmin = np.full(m, np.inf)
    np.minimum.at(dmin, qi, d)
    score = np.where(d <= dmin[qi] + 1e-6, np.abs(along) / np.maximum(d, 1e-12), -1.0)
    order = np.lexsort((-score, qi))  # per point, the best score first
    first = order[np.r_[0, np.flatnonzero(np.diff(qi[order])) + 1]]
    side = np.empty(m)
    side[qi[first]] = along[first]
    return np.where(side > 0, -dmin, dmin)


def thin_faces(
    mesh: trimesh.Trimesh,
    min_feature_mm: float,
    step_mm: float = 0.025,
    faces: np.ndarray | None = None,
    tree: cKDTree | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The faces (of `faces`, default all) with less than `min_feature_mm` of material
    behind them along their inward normal, and for each the depth of the first probe
    found outside the part. `tree`: the KD-tree of the mesh's face centroids, when the
    caller has one."""
    cen = mesh.triangles_center
    fn = mesh.face_normals
    tree = tree if tree is not None else cKDTree(cen)
    probes = np.arange(step_mm, min_feature_mm + 1e-9, step_mm)
    todo = np.arange(len(cen)) if faces is None else np.asarray(faces, dtype=int)
    incident = _vertex_faces(mesh)
    out_f, out_d = [], []
    for k in probes:
        if len(todo) == 0:
            break
        sd = signed_distance(mesh, tree, cen[todo] - k * fn[todo], incident=incident)
        ended = sd < 0.0
        out_f.append(todo[ended])
        out_d.append(np.full(int(ended.sum()), k))
        todo = todo[~ended]
    return np.concatenate(out_f).astype(int), np.concatenate(out_d)
