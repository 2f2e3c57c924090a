"""The wall check measures printed walls, not boolean artefacts (synth.geometry.checks)."""

from __future__ import annotations

import manifold3d as m3
import numpy as np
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


def test_a_knife_edge_still_measures_thin() -> None:
    # a 10° wedge: near its edge the wall is genuinely thin
    wedge = m3.CrossSection([[(0.0, 0.0), (20.0, 0.0), (20.0, 20.0 * np.tan(np.radians(10)))]])
    part = m3.Manifold.extrude(wedge, 10.0)
    w = _walls(part)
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
