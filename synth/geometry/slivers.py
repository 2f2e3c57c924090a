"""The carve's slivers: where the printed driver is thinner than a printer makes.

The driver is the blank minus the follower's swept pieces (`parts.carve_cutter`). Where
two cuts nearly meet (two ridges' grooves, a groove and the play carve of a band's rim)
they leave blades and needles of material 0.04–0.3 mm thick: on the K = 11
figure_eight_3r at 20 mm/unit 26 000 of the driver's 804 000 faces (745 mm²) have less
than 0.2 mm behind them. No FDM print keeps such a feature as modelled (a slicer drops
it or widens it to one bead, and a blade one bead wide bends or breaks under the contact
forces); in the simulator it stays rigid, and a follower ridge caught on it is held by
faces whose normals point every way (that 3R's −z jam at 218.6° and +x jam at
1 170.5°, twenty-sixth session: each a ridge vertex against a needle that fills 1 % of a
0.3 mm ball around the contact). `thin_faces` finds them, so that the simulator can
leave them out of the driver's contact pieces (`sim.part_pieces`,
`PatchSettings.min_feature_mm`). Lengths mm.
"""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree


def _closest(mesh: trimesh.Trimesh, q: np.ndarray, cand: np.ndarray) -> tuple:
    """Per point of q (M,3), over its candidate faces cand (M,k; -1: none): the offsets
    from the closest points, their lengths and the offsets along the faces' normals."""
    m, k = cand.shape
    safe = np.where(cand < 0, 0, cand)
    tri = mesh.triangles[safe.reshape(-1)]
    cp = trimesh.triangles.closest_point(tri, np.repeat(q, k, axis=0)).reshape(m, k, 3)
    off = q[:, None, :] - cp
    d = np.where(cand < 0, np.inf, np.linalg.norm(off, axis=2))
    along = np.einsum("ijk,ijk->ij", off, mesh.face_normals[safe])
    return d, along


def signed_distance(mesh: trimesh.Trimesh, tree: cKDTree, q: np.ndarray, k: int = 8) -> np.ndarray:
    """Signed distance (> 0 inside) of points near the surface: the closest point on the
    k faces with the nearest centroids. Its side is taken from the faces around that
    closest point (every face at a corner of the face it lies on): where it is on an edge
    or a corner several of them share it, and the one whose normal is most aligned with
    the offset says the side, the face the point lies in front of or behind, not beside.
    (At a knife edge or a needle's tip the faces' normals are more than 90° apart, and
    any one of them can give the wrong side; the nearest centroids can all be on one of
    them, where that face is finely meshed and the other not.)"""
    _, cand = tree.query(q, k=k)
    d, _ = _closest(mesh, q, cand)
    best = cand[np.arange(len(q)), np.argmin(d, axis=1)]
    around = mesh.vertex_faces[mesh.faces[best]].reshape(len(q), -1)  # -1 padded
    d, along = _closest(mesh, q, around)
    dmin = d.min(axis=1)
    tied = d <= dmin[:, None] + 1e-6
    score = np.where(tied, np.abs(along) / np.maximum(d, 1e-12), -1.0)
    side = along[np.arange(len(q)), np.argmax(score, axis=1)]
    return np.where(side > 0, -dmin, dmin)


def thin_faces(
    mesh: trimesh.Trimesh,
    min_feature_mm: float,
    step_mm: float = 0.025,
    faces: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The faces (of `faces`, default all) with less than `min_feature_mm` of material
    behind them along their inward normal, and for each the depth of the first probe
    found outside the part."""
    cen = mesh.triangles_center
    fn = mesh.face_normals
    tree = cKDTree(cen)
    probes = np.arange(step_mm, min_feature_mm + 1e-9, step_mm)
    todo = np.arange(len(cen)) if faces is None else np.asarray(faces, dtype=int)
    out_f, out_d = [], []
    for k in probes:
        sd = signed_distance(mesh, tree, cen[todo] - k * fn[todo])
        ended = sd < 0.0
        out_f.append(todo[ended])
        out_d.append(np.full(int(ended.sum()), k))
        todo = todo[~ended]
    return np.concatenate(out_f).astype(int), np.concatenate(out_d)
