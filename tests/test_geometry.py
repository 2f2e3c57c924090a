"""Printable geometry and its checks, on a real synthesized 1R1T mechanism.

The geometry run is the session fixture `geometry_1r1t` (tests/conftest.py), with coarse
sampling (`CARVE` poses, `ANGLES` check angles); the full 360-pose runs are in
`benchmarks/geometry.py`.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import trimesh
from conftest import GEOMETRY_CARVE_POSES as CARVE
from conftest import GEOMETRY_CHECK_ANGLES as ANGLES
from conftest import build_and_check, synthesize_example

from mpcmech.cli import main
from mpcmech.errors import CheckFailed
from synth.geometry_cli import build_geometry, check_parts

BROKEN = 60  # carve poses and check angles for the deliberately broken build

UNDERCUT = (
    "synthesis undercut (open; measured by synthesis as mechanism.json metrics.carved): the "
    "follower's ridges sweep through the designed driver contacts at other poses, so the "
    "carve removes the driver there (and shreds thin fragments off it); the check reports it"
)
FOLD = (
    "the synthesized c2 curves fold tighter (curvature radius ~0.4 mm) than the ridge "
    "(2.4 × 1.4 mm), so the ridge covers its own crest at the folds; the check reports it"
)


@pytest.fixture(scope="session")
def built(geometry_1r1t):
    return geometry_1r1t


def test_geometry_writes_parts_and_keys(built):
    out, _ = built
    mech = json.loads((out / "mechanism.json").read_text())
    assert set(mech["parts"]) == {"driver", "follower", "support"}
    for rel in mech["parts"].values():
        mesh = trimesh.load_mesh(out / rel)
        assert len(mesh.faces) > 100
    for name in ("assembly.glb", "preview.png"):
        assert (out / "parts" / name).stat().st_size > 1000
    bodies = {t["body"] for t in mech["tags"]}
    assert bodies == {"follower", "support"}
    for t in mech["tags"]:
        pose = np.asarray(t["pose"])
        assert pose.shape == (4, 4)
        assert np.allclose(pose[:3, :3] @ pose[:3, :3].T, np.eye(3), atol=1e-9)
        assert t["family"] == "tag36h11"
    g = mech["geometry"]
    assert g["clearance_mm"] == 0.2
    assert len(g["bands"]) == mech["metrics"]["K"]
    assert g["carve"]["poses"] == CARVE and g["carve"]["pieces"] > 0
    assert "samples" in mech and "pairs" in mech  # existing keys kept


def test_parts_are_watertight_solids(built):
    _, rep = built
    integ = rep["results"]["integrity"]
    for name, r in integ.items():
        assert r["watertight"] and r["winding_consistent"], name
        assert r["volume_mm3"] > 0, name
    assert integ["follower"]["bodies"] == 1
    assert integ["support"]["bodies"] == 1


def test_no_interference_over_the_motion(built):
    _, rep = built
    r = rep["results"]["interference"]
    assert r["angles"] == ANGLES
    assert r["driver_follower_max_mm3"] <= 0.5
    assert r["support_follower_max_mm3"] <= 0.5
    assert r["support_driver_max_mm3"] <= 0.5


def test_groove_keeps_the_clearance_where_the_driver_is_left(built):
    # wherever a designed contact still has driver material behind it, the groove bottom
    # is the clearance away (not closer: the parts do not fuse)
    _, rep = built
    g = rep["results"]["contact_gap"]
    assert g["min_mm"] >= 0.05
    assert g["fraction_ok"] > 0.0


@pytest.mark.xfail(strict=True, reason=UNDERCUT)
def test_contacts_kept_at_every_designed_contact(built):
    _, rep = built
    g = rep["results"]["contact_gap"]
    assert g["fraction_ok"] == 1.0
    assert rep["results"]["curves"]["c1_max_distance_mm"] <= 0.25
    assert rep["results"]["integrity"]["driver"]["bodies"] == 1


@pytest.mark.xfail(strict=True, reason=FOLD)
def test_follower_surface_through_every_c2(built):
    _, rep = built
    c = rep["results"]["curves"]
    assert c["c2_max_distance_mm"] <= 0.05
    assert c["c2_max_normal_error_deg"] <= 5.0


def test_follower_surface_through_c2_where_it_does_not_fold(built):
    # most crest samples are on the surface, with the outward normal −n2
    _, rep = built
    c = rep["results"]["curves"]
    assert c["c2_fraction_within_mm"] > 0.6
    assert c["c2_fraction_normal_within"] > 0.6


@pytest.fixture(scope="module")
def round_loops_1r(tmp_path_factory):
    """A real carve-aware 1R synthesis at 10 mm per unit, whose c2 loops are round (radius
    ~5 mm, no hairpins): geometry and check at the tests' coarse sampling."""
    from synth.search import SearchSettings, carve_aware_settings

    settings = carve_aware_settings(
        SearchSettings(dx_values=(5.0,), unit_mm=10.0, workers=2, seed=0)
    )
    out = tmp_path_factory.mktemp("round") / "1r"
    result = synthesize_example("fig11_nonuniform_1r", settings, out)
    assert result.ok, result.reason
    rep, _ = build_and_check(out, preview=False)
    return out, rep


def test_round_loops_follower_passes_through_c2_and_driver_touches_every_contact(
    round_loops_1r,
):
    # where the synthesized curves are round, the parts are what the design says: the
    # follower surface through every c2 sample with outward normal −n2, and the carved
    # driver at the clearance behind every designed contact (all engaged for this 1R)
    _, rep = round_loops_1r
    c = rep["results"]["curves"]
    assert c["c2_max_distance_mm"] <= 0.05
    assert c["c2_max_normal_error_deg"] <= 5.0
    assert c["c1_engaged_fraction"] == 1.0
    assert c["c1_max_distance_mm"] <= 0.25
    g = rep["results"]["contact_gap"]
    assert g["fraction_ok"] == 1.0
    assert 0.05 <= g["min_mm"] and g["max_finite_mm"] <= 0.25
    assert rep["results"]["engaged_closure"]["E_valiTime"] == 1.0


def test_round_loops_driver_is_one_body_held_by_a_cup(round_loops_1r):
    # the bands lie outside the ring the follower's column sweeps around the driver axis
    # (radius d_x), so radial spokes are cut there; the cup's arms come from outside
    out, rep = round_loops_1r
    mech = json.loads((out / "mechanism.json").read_text())
    geo, d_x = mech["geometry"], mech["driver"]["axis_point"][0]
    assert geo["cup"] is not None and geo["cup"]["r_in"] > d_x
    links = [lk for band in geo["links"] for lk in band["spokes"]]
    assert {band["band"] for band in geo["links"]} == {0, 1}
    assert links and all(lk["kind"] == "arm" and lk["swept_hits"] == 0 for lk in links)
    assert rep["results"]["integrity"]["driver"]["bodies"] == 1
    assert rep["results"]["integrity"]["driver"]["watertight"]
    assert not [f for f in rep["failures"] if f["check"] == "interference"]


def test_spokes_only_leave_the_round_loop_bands_cut_off(round_loops_1r, tmp_path):
    # the same mechanism with radial spokes only: the driver falls apart (the reason for
    # the cup), and the check says so
    out, _ = round_loops_1r
    alt = tmp_path / "spokes"
    shutil.copytree(out, alt)
    rep, passed = build_and_check(alt, preview=False, driver_connection="spokes")
    assert not passed
    assert rep["results"]["integrity"]["driver"]["bodies"] > 1


def test_wall_thickness_is_measured_with_places(built):
    _, rep = built
    for name, w in rep["results"]["wall"].items():
        assert w["rays"] > 100, name
        assert len(w["thinnest"]) == 5 and w["thinnest"][0]["thickness_mm"] == w["min_mm"]
    assert rep["results"]["wall"]["support"]["min_mm"] >= 1.2


def test_clearance_zero_fails(copy_of_synth_1r1t):
    out = copy_of_synth_1r1t
    build_geometry(out, clearance=0.0, carve_poses=BROKEN, preview=False)
    with pytest.raises(CheckFailed):
        check_parts(out, angles=BROKEN)
    rep = json.loads((out / "check.json").read_text())
    assert rep["pass"] is False
    gap = [f for f in rep["failures"] if f["check"] == "gap" and "< 0.05 mm" in f["message"]]
    assert gap, rep["failures"]
    assert gap[0]["angle_deg"] is not None and len(gap[0]["location"]) == 3
    assert rep["results"]["contact_gap"]["min_mm"] < 0.05


def test_shifted_follower_fails_with_location(built, tmp_path, capsys):
    src, _ = built
    out = tmp_path / "m"
    shutil.copytree(src, out)
    mesh = trimesh.load_mesh(out / "parts" / "follower.stl")
    mesh.apply_translation((1.0, 0.0, 0.0))
    mesh.export(out / "parts" / "follower.stl")
    with pytest.raises(SystemExit) as exc:
        main(["check", str(out), "--angles", str(ANGLES)])
    assert exc.value.code == 3
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("mpcmech: check ")
    assert "at (" in err[0]
    rep = json.loads((out / "check.json").read_text())
    kinds = {f["check"] for f in rep["failures"]}
    assert "c2" in kinds and "interference" in kinds
    inter = {f["part"]: f for f in rep["failures"] if f["check"] == "interference"}
    assert "driver/follower" in inter
    assert inter["driver/follower"]["angle_deg"] is not None
    assert len(inter["driver/follower"]["location"]) == 3
    assert rep["results"]["curves"]["c2_fraction_within_mm"] < 0.2


def test_missing_mechanism_is_input_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["geometry", str(tmp_path)])
    assert exc.value.code == 2
    assert "mechanism.json" in capsys.readouterr().err


def test_flat_shell_pinched_at_a_vertex_is_dropped_and_the_body_kept():
    # a boolean can leave a flat tetrahedron sharing one vertex with the body; an STL's
    # edge adjacency counts it as a second body, manifold3d's decompose does not
    from synth.geometry import export

    box = trimesh.creation.box((10.0, 10.0, 10.0))
    corner = int(np.argmax(box.vertices.sum(axis=1)))  # (5, 5, 5)
    p = box.vertices[corner]
    flat = np.array([p + [1.0, 0.0, 0.0], p + [0.0, 1.0, 0.0], p + [0.5, 0.5, 0.0]])
    v = np.vstack([box.vertices, flat])
    a, b, c = len(box.vertices), len(box.vertices) + 1, len(box.vertices) + 2
    tet = [[corner, a, b], [corner, b, c], [corner, c, a], [a, c, b]]
    mesh = trimesh.Trimesh(v, np.vstack([box.faces, tet]), process=False)
    assert len(mesh.split(only_watertight=False)) == 2
    out, n = export.drop_flat_shells(mesh)
    assert n == 1
    assert len(out.faces) == len(box.faces) and out.is_watertight
    assert out.volume == pytest.approx(1000.0)
    # a shell with volume is kept
    small = trimesh.creation.box((1.0, 1.0, 1.0)).apply_translation((20.0, 0.0, 0.0))
    two = trimesh.util.concatenate([box, small])
    assert export.drop_flat_shells(two)[1] == 0
