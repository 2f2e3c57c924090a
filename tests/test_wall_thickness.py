"""The wall check measures printed walls, not boolean artefacts (synth.geometry.checks)."""

from __future__ import annotations

import manifold3d as m3
import numpy as np
import pytest
import trimesh

from synth.geometry import checks
from synth.geometry.export import to_trimesh


def _walls(man: m3.Manifold, rays: int = 3000) -> dict:
    rep = checks.Report()
    checks.wall_thickness("part", to_trimesh(man), checks.CheckSettings(wall_rays=rays), rep)
    return rep.results["wall"]["part"]


def test_a_plate_measures_its_thickness() -> None:
    w = _walls(m3.Manifold.cube((20, 20, 1.5)))
    assert abs(w["min_mm"] - 1.5) < 1e-3


@pytest.mark.parametrize("angle_deg", [10.0, 30.0])
def test_a_knife_edge_still_measures_thin(angle_deg: float) -> None:
    # a 10° or 30° wedge: near its edge the wall is genuinely thin for more than the wall's
    # own length (1.2 / tan 30° = 2.1 mm), so it is a wall, not a sharp edge's tip
    tip = 20.0 * np.tan(np.radians(angle_deg))
    wedge = m3.CrossSection([[(0.0, 0.0), (20.0, 0.0), (20.0, tip)]])
    part = m3.Manifold.extrude(wedge, 10.0)
    w = _walls(part, rays=10000)
    assert w["min_mm"] < 0.3


def test_a_thin_fin_on_a_block_fails_the_check() -> None:
    fin = m3.Manifold.cube((0.4, 10, 5)).translate((5, 0, 3))
    part = m3.Manifold.cube((10, 10, 3)) + fin
    rep = checks.Report()
    checks.wall_thickness("p", to_trimesh(part), checks.CheckSettings(wall_rays=3000), rep)
    assert abs(rep.results["wall"]["p"]["min_mm"] - 0.4) < 0.02
    assert rep.failures and rep.failures[0].check == "wall"


def test_a_step_facet_takes_the_normal_of_the_surface_around_it() -> None:
    # two plates fused with a 0.01 mm step, as the jittered convex pieces leave them: the
    # step is one long sliver facet whose corners are 10 mm from its middle, and the large
    # faces either side of it are the surface there
    part = m3.Manifold.cube((10, 20, 3)) + m3.Manifold.cube((10, 20, 3.01)).translate((10, 0, 0))
    mesh = to_trimesh(part)
    p = np.array([[10.0, 10.0, 3.005]])
    fi = trimesh.proximity.closest_point(mesh, p)[2]
    assert abs(mesh.face_normals[fi[0]][0]) > 0.99  # the sliver itself faces sideways
    normal, coherence = checks.surface_normals(mesh, p, fi, 0.2)
    assert normal[0][2] > np.cos(np.radians(30)) and coherence[0] > 0.75


def test_a_sharp_edge_is_listed_as_an_edge_not_failed() -> None:
    # a 60° prism edge: rays next to it measure thin, but the material thinner than the
    # wall ends within one wall of the edge (a tip a print rounds off), so the check lists
    # those rays as an edge's, with the angle between its faces, and passes
    tri = m3.CrossSection([[(0.0, 0.0), (20.0, 0.0), (10.0, 10.0 * np.sqrt(3.0))]])
    w = _walls(m3.Manifold.extrude(tri, 10.0), rays=20000)
    assert w["min_ray_mm"] < 0.5
    assert w["edges"]["rays"] > 10
    assert abs(w["edges"]["min_angle_deg"] - 60.0) < 2.0
    assert w["min_mm"] >= 1.2


def test_a_narrow_lip_is_a_wall_however_narrow() -> None:
    # a 0.4 mm lip standing 1.0 mm out of a block's side, 10 mm long: narrower than the
    # wall, but its faces are parallel, so it is a wall that breaks, not an edge
    lip = m3.Manifold.cube((1.0, 10.0, 0.4)).translate((10.0, 0.0, 2.0))
    part = m3.Manifold.cube((10.0, 10.0, 5.0)) + lip
    rep = checks.Report()
    checks.wall_thickness("p", to_trimesh(part), checks.CheckSettings(wall_rays=20000), rep)
    w = rep.results["wall"]["p"]
    assert abs(w["min_mm"] - 0.4) < 0.02
    assert rep.failures and rep.failures[0].check == "wall"
