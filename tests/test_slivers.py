"""The carve's slivers (synth.geometry.slivers) and the simulator leaving them out of the
printed driver's contact pieces (sim.part_pieces, PatchSettings.min_feature_mm)."""

from __future__ import annotations

import manifold3d as m3
import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from sim.part_pieces import PatchSettings, fit_pieces
from synth.geometry.slivers import signed_distance, thin_faces

BLADE_MM = 0.1  # the blade's thickness (x)


def _block_with_blade() -> trimesh.Trimesh:
    """A 10 mm cube (z ≤ 0) with a blade 0.1 mm thick, 6 mm long and 3 mm tall on top."""
    cube = m3.Manifold.cube((10.0, 10.0, 10.0)).translate((-5.0, -5.0, -10.0))
    blade = m3.Manifold.cube((BLADE_MM, 6.0, 3.0)).translate((-BLADE_MM / 2, -3.0, -0.5))
    mesh = (cube + blade).to_mesh()
    tm = trimesh.Trimesh(
        np.asarray(mesh.vert_properties, float)[:, :3], np.asarray(mesh.tri_verts, int)
    )
    # fine triangles, as the carve leaves them (a face is judged at its centroid)
    v, f = trimesh.remesh.subdivide_to_size(tm.vertices, tm.faces, 0.5)
    return trimesh.Trimesh(v, f)


def _on_blade(points: np.ndarray) -> np.ndarray:
    return (np.abs(points[:, 0]) <= BLADE_MM / 2 + 1e-6) & (points[:, 2] > 1e-6)


def _on_blade_sides(points: np.ndarray) -> np.ndarray:
    return (np.abs(np.abs(points[:, 0]) - BLADE_MM / 2) < 1e-6) & (points[:, 2] > 1e-6)


def test_thin_faces_are_the_blades_and_only_its() -> None:
    mesh = _block_with_blade()
    faces, depth = thin_faces(mesh, 0.2)
    cen = mesh.triangles_center
    side = _on_blade_sides(cen)
    # every face found is on the blade, the blade's two sides are found whole
    assert _on_blade(cen[faces]).all()
    assert np.isin(np.flatnonzero(side), faces).all()
    assert mesh.area_faces[faces].sum() >= 2 * 6.0 * 2.5
    # the probe that left the part is the first past the blade's thickness
    assert np.all(depth[np.isin(faces, np.flatnonzero(side))] <= BLADE_MM + 0.025 + 1e-9)
    # a limit under the blade's thickness finds nothing, on the blade or the block
    assert len(thin_faces(mesh, 0.05)[0]) == 0


def knife_wedge(
    half_deg: float = 10.0, length: float = 5.0, height: float = 4.0
) -> trimesh.Trimesh:
    """A wedge whose knife edge is the z axis (x = y = 0, 0 ≤ z ≤ height), opening
    towards −x: its lower face finely meshed (0.25 mm), its upper face a fan of long
    triangles from two far corners (both share the edge's vertices: a closed mesh)."""
    h = np.radians(half_deg)
    up = np.array([-np.cos(h), np.sin(h), 0.0])
    lo = np.array([-np.cos(h), -np.sin(h), 0.0])
    z = np.linspace(0.0, height, 17)
    s = np.linspace(0.0, length, 21)
    grid = (s[None, :, None] * lo + z[:, None, None] * [0, 0, 1.0]).reshape(-1, 3)  # (17*21)
    ni, nj = len(z), len(s)
    idx = np.arange(ni * nj).reshape(ni, nj)
    a0, a1 = len(grid), len(grid) + 1
    verts = np.vstack([grid, length * up, length * up + [0, 0, height]])
    tris = []
    for i in range(ni - 1):  # the lower face
        for j in range(nj - 1):
            tris += [
                [idx[i, j], idx[i + 1, j], idx[i + 1, j + 1]],
                [idx[i, j], idx[i + 1, j + 1], idx[i, j + 1]],
            ]
    mid = ni // 2
    for i in range(ni - 1):  # the upper face (edge j = 0) and the back (j = nj - 1)
        a = a0 if i < mid else a1
        tris += [[idx[i, 0], a, idx[i + 1, 0]], [idx[i, -1], idx[i + 1, -1], a]]
    tris += [[idx[mid, 0], a0, a1], [idx[mid, -1], a1, a0]]
    for j in range(nj - 1):  # the caps
        tris += [[idx[0, j], idx[0, j + 1], a0], [idx[-1, j], a1, idx[-1, j + 1]]]
    mesh = trimesh.Trimesh(verts, np.array(tris), process=True)
    trimesh.repair.fix_normals(mesh)
    return mesh


def test_signed_distance_takes_the_side_from_the_face_the_point_is_in_front_of() -> None:
    """Beside a knife edge (its faces' normals 160° apart) a point outside, whose closest
    point is on the edge, is in front of one face and behind the other's plane; the
    nearest face centroids are all on the finely meshed lower face. Taking the side from
    the face of the closest point's nearest centroid (`local_signed_distance`, the
    simulator's fit test) calls 10 of these 21 points inside."""
    wedge = knife_wedge()
    tree = cKDTree(wedge.triangles_center)
    h = np.radians(10.0)
    n_up = np.array([np.sin(h), np.cos(h), 0.0])  # the upper face's outward normal
    n_down = n_up * [1, -1, 1]
    w = np.linspace(0.0, 1.0, 21)[:, None]
    dirs = (1 - w) * n_up + w * n_down
    dirs /= np.linalg.norm(dirs, axis=1)[:, None]
    for z in (1.1, 2.0, 2.6):
        q = np.array([0.0, 0.0, z]) + 0.05 * dirs
        assert np.all(signed_distance(wedge, tree, q) < 0.0)
    # and inside, the distance to the nearer face
    inside = signed_distance(wedge, tree, np.array([[-0.5, 0.0, 2.0]]))
    assert inside[0] == pytest.approx(0.5 * np.sin(h), abs=1e-9)


def test_the_driver_pieces_leave_out_the_blade_with_a_min_feature() -> None:
    mesh = _block_with_blade()
    # the other part's swept points: all round the blade and the block's top near it
    g = np.mgrid[-2:2.01:0.25, -4:4.01:0.25, -0.5:3.01:0.25].reshape(3, -1).T
    tree = cKDTree(g)
    labels = np.zeros((1, 3))
    pair = np.zeros(1, dtype=int)
    every = fit_pieces(mesh, tree, 0.6, labels, pair, PatchSettings())
    kept = fit_pieces(mesh, tree, 0.6, labels, pair, PatchSettings(min_feature_mm=0.2))

    def blade_fronts(dp) -> int:
        """Pieces made of the blade's sides."""
        return sum(int(_on_blade_sides(pc.front).all()) for pc in dp.patches)

    assert blade_fronts(every) > 0
    assert blade_fronts(kept) == 0
    assert kept.stats["sliver_faces_left_out"] > 0
    assert kept.stats["sliver_area_left_out_mm2"] >= 2 * 6.0 * 2.5
    # the block's top still has its pieces
    top = [pc for pc in kept.patches if np.all(np.abs(pc.front[:, 2]) < 1e-6)]
    assert len(top) > 0


def test_the_fidelity_test_does_not_count_the_slivers_left_out(monkeypatch) -> None:
    """`missing_material` at one pose (the poses are not what is tested): a follower
    block 0.3 mm beside the blade. The blade's sides have no piece with a min feature,
    which the test counts as missing material unless told they were left out."""
    import sim.part_pieces as pp

    monkeypatch.setattr(pp, "relative_poses", lambda mech, t: np.repeat(np.eye(4)[None], len(t), 0))
    driver = _block_with_blade()
    box = m3.Manifold.cube((2.0, 6.0, 2.0)).translate((BLADE_MM / 2 + 0.3, -3.0, 0.3))
    bm = box.to_mesh()
    follower = trimesh.Trimesh(np.asarray(bm.vert_properties, float)[:, :3], bm.tri_verts)
    v, f = trimesh.remesh.subdivide_to_size(follower.vertices, follower.faces, 0.5)
    follower = trimesh.Trimesh(v, f)
    g = np.mgrid[-2:2.01:0.25, -4:4.01:0.25, -0.5:3.01:0.25].reshape(3, -1).T
    kept = fit_pieces(
        driver,
        cKDTree(g),
        0.6,
        np.zeros((1, 3)),
        np.zeros(1, int),
        PatchSettings(min_feature_mm=0.2),
    )
    args = ({}, driver, follower, kept.patches)
    counted = pp.missing_material(*args, poses=1)
    told = pp.missing_material(*args, poses=1, min_feature_mm=0.2)
    assert counted["uncovered"] > 0  # the blade's side facing the follower
    assert told["near_on_slivers_left_out"] > 0
    assert told["uncovered"] == 0
    assert told["near"] + told["near_on_slivers_left_out"] == counted["near"]
