"""The wall check measures printed walls, not boolean artefacts (synth.geometry.checks)."""

from __future__ import annotations

import manifold3d as m3
import numpy as np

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
