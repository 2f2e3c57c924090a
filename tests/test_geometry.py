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
from conftest import build_and_check, follower_plan, synthesize_example

from mpcmech.cli import main
from mpcmech.errors import CheckFailed
from synth.geometry_cli import build_geometry, check_parts
from synth.mechanism_io import load_mechanism, pair_samples, relative_poses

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


def test_crests_the_ridges_bury_are_off_the_printed_follower(built):
    # synthesis's model of crests buried by their own ridge (synth.undercut) against the
    # printed follower: on the demo's 1R1T (360 angles) 47 of its 51 buried crests are
    # off the part, and they are 47 of the 75 crests off
    out, rep = built
    c = rep["results"]["curves"]
    assert c["c2_buried_by_a_ridge"] > 0  # this 1R1T's loops run back beside themselves
    assert c["c2_off_where_buried"] >= 0.8 * c["c2_buried_by_a_ridge"]
    assert c["c2_off_where_buried"] <= c["c2_off"]
    msg = next(f["message"] for f in rep["failures"] if f["check"] == "c2_normal")
    assert "a ridge buries the crest" in msg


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
    out, rep = round_loops_1r
    c = rep["results"]["curves"]
    assert c["c2_max_distance_mm"] <= 0.05
    # and each of its loops faces one way round (synth.facing)
    facing = load_mechanism(out)["metrics"]["facing"]
    assert facing["mixed_fraction"] == [0.0] * len(facing["mixed_fraction"])
    # wider than the ridge (2 × 1.4 mm across), so both branches keep their crests
    assert min(facing["width_mm"]) > 2 * 1.4
    assert c["c2_max_normal_error_deg"] <= 5.0
    assert c["c1_engaged_fraction"] == 1.0
    assert c["c1_max_distance_mm"] <= 0.25
    g = rep["results"]["contact_gap"]
    assert g["fraction_ok"] == 1.0
    assert 0.05 <= g["min_mm"] and g["max_finite_mm"] <= 0.25
    assert rep["results"]["engaged_closure"]["E_valiTime"] == 1.0
    # and the contacts the printed parts have keep the follower in form closure
    pc = rep["results"]["printed_closure"]
    assert pc["E_valiTime"] == 1.0 and pc["driver_bodies"] == 1
    assert min(pc["per_pair_fraction"]) == 1.0
    assert "printed_closure" not in {f["check"] for f in rep["failures"]}


def test_round_loops_printed_play_is_held_and_within_the_first_order_play(round_loops_1r):
    # Two independent answers to "how far can the follower turn": the printed meshes
    # (collision) and the first-order play at the designed contacts (synth.play). Every
    # designed contact touches here, and the printed groove also holds the ridge's flanks,
    # so the printed play is at most the first-order one (plus its linearization error
    # at ~15°), and never 0 (the carve left the clearance).
    from synth.play import play_per_sample

    out, rep = round_loops_1r
    pp = rep["results"]["printed_play"]
    assert pp["held_fraction"] == 1.0 and pp["not_held"] == []
    assert pp["touching_at_target_fraction"] == 0.0
    mech = load_mechanism(out)
    first, _ = play_per_sample(mech, 0.2, np.ones((len(mech["pairs"]), 360), bool))
    printed = np.asarray(pp["rotation_deg_per_angle"], float)
    at = np.arange(pp["angles"]) * 360 // pp["angles"]
    assert np.all(printed <= 1.1 * first[at])
    assert printed.min() > 0.5


def test_reach_model_reaches_every_contact_the_printed_round_loop_driver_has(round_loops_1r):
    """synth.reach on this real mechanism: its printed driver is one body that touches every
    designed contact (above), so no contact may count as closed in. A reach-aware search
    relies on that: a model that walls in what the print reaches would reject good
    mechanisms."""
    from synth.reach import contact_reach
    from synth.undercut import ring_web, stored_or_carved_closure

    out, rep = round_loops_1r
    mech = load_mechanism(out)
    pairs = pair_samples(mech, 360)
    g = np.linalg.inv(relative_poses(mech, np.arange(360) / 360))
    r = contact_reach(pairs, g, ring_web("1R"))
    kept = np.asarray(stored_or_carved_closure(mech, 360)["driver_kept"], bool)
    assert kept.any() and r.reached[kept].all()
    assert rep["results"]["printed_closure"]["driver_bodies"] == 1


def test_round_loops_follower_has_no_thin_wall_at_the_ridge_base_corners(round_loops_1r):
    """The ridge's base corners sit inside the plate: 0.2 mm proud of it they fanned out into
    slivers on tight turns (this mechanism, 40 000 rays: 3 of the follower's 12 thin places
    at along 2.40, across ±1.40 mm in the ridge's frame, the corners exactly)."""
    from synth.geometry.checks import ray_wall_thickness
    from synth.geometry.sweeps import ridge_frames

    out, _ = round_loops_1r
    mech = load_mechanism(out)
    ridge = mech["geometry"]["ridge"]
    a, b = ridge["along_minus_n_mm"], ridge["across_mm"]
    assert ridge["base_across_mm"] < mech["geometry"]["plate_thickness_mm"] / 2
    mesh = trimesh.load_mesh(out / "parts" / "follower.stl")
    pts, th = ray_wall_thickness(mesh, 40000, 0.2, seed=0)
    thin = pts[th < 1.2]
    at_corner = 0
    for ps in pair_samples(mech, 720):
        n, bb = ridge_frames(ps)
        i = np.linalg.norm(thin[:, None] - ps.c2[None], axis=2).argmin(axis=1)
        d = thin - ps.c2[i]
        along, across = np.einsum("ij,ij->i", d, n[i]), np.einsum("ij,ij->i", d, bb[i])
        at_corner += int((np.hypot(along - a, np.abs(across) - b) < 0.15).sum())
    assert at_corner == 0, f"{at_corner} of {len(thin)} thin places at the base corners"


def test_round_loops_1r_passes_every_check(round_loops_1r):
    """The carve-aware 1R at 10 mm/unit (`mpcmech synth examples/fig11_nonuniform_1r.yaml
    --carve-aware --unit-mm 10`), default geometry options: every check passes, walls
    included, at the tests' sampling (90 carve poses, 90 check angles)."""
    from synth.geometry_cli import passed_summary

    _, rep = round_loops_1r
    assert rep["pass"] and not rep["failures"], [f["message"] for f in rep["failures"]]
    assert rep["results"]["printed_closure"]["E_valiTime"] == 1.0
    # `mpcmech check` says what the pass rests on, in numbers
    line = passed_summary(rep)
    walls = rep["results"]["wall"]
    assert f"walls ≥ {walls['follower']['min_mm']:.2f} / {walls['driver']['min_mm']:.2f}" in line
    assert "rays at sharp edges set aside" in line and "printed closure 1.000" in line


def test_round_loops_thin_rays_are_sharp_edges_away_from_the_contacts(round_loops_1r):
    """The carve leaves sharp edges where its groove meets a band's side (61–80° on this
    mechanism at full sampling): 40 000 rays find thin readings beside them, and the check
    lists every one as an edge's tip (faces at 45° or more, the wall reached within one
    wall across), none within 2 mm of a designed contact; so the wall check passes on
    walls, and says how many edge rays it set aside."""
    from synth.geometry.checks import edge_tips, wall_rays
    from synth.geometry.mesh_queries import manifold_of

    out, rep = round_loops_1r
    mech = load_mechanism(out)
    c1 = np.concatenate([ps.c1 for ps in pair_samples(mech, 720)])
    thin_total = 0
    for part in ("driver", "follower"):
        mesh = trimesh.load_mesh(out / "parts" / f"{part}.stl")
        man = manifold_of(mesh)
        w = wall_rays(mesh, 40000, 0.2, seed=0, man=man)
        thin = np.flatnonzero(w.thickness < 1.2)
        thin_total += thin.size
        tip = edge_tips(man, w, thin, 1.2, 45.0)
        assert tip.all(), (part, w.thickness[thin[~tip]], w.points[thin[~tip]])
        if part == "driver" and thin.size:
            gap = np.linalg.norm(w.points[thin][:, None] - c1[None], axis=2).min(axis=1)
            assert gap.min() > 2.0, gap.min()
        wall = rep["results"]["wall"][part]
        assert wall["min_mm"] >= 1.2 and wall["min_ray_mm"] <= wall["min_mm"]
    assert thin_total > 0  # the edges are there to be told apart
    assert not [f for f in rep["failures"] if f["check"] == "wall"]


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


def test_links_hold_their_bands_with_full_walls(round_loops_1r):
    # every arm enters its band as a prism as wide as the link: no surface point within
    # 3 mm of where a link takes hold of a band is thinner than the wall (a band end in
    # the section's plane tapered the arms to 0.03-0.6 mm there, on this mechanism)
    import trimesh

    from synth.geometry.checks import ray_wall_thickness
    from synth.geometry.parts import Cup, GeometryParams, arm_points, spoke_points
    from synth.mechanism_io import pair_samples

    out, _ = round_loops_1r
    mech = json.loads((out / "mechanism.json").read_text())
    geo = mech["geometry"]
    fields = GeometryParams.__dataclass_fields__
    prm = GeometryParams(**{k: v for k, v in geo["params"].items() if k in fields})
    pairs = pair_samples(mech, prm.samples)
    cup = Cup(**geo["cup"]) if geo.get("cup") else None
    ends = []
    for band in geo["links"]:
        for lk in band["spokes"]:
            k, i = band["band"], lk["sample"]
            if lk["kind"] == "arm":
                pts = arm_points(pairs[k], i, cup, prm)
            else:
                pts = spoke_points(pairs[k], i, lk["z_axis_mm"], prm)
            ends.append(pts[4:])
    ends = np.concatenate(ends)
    points, thick = ray_wall_thickness(
        trimesh.load(out / mech["parts"]["driver"]), 20000, 0.2, seed=3
    )
    near = np.linalg.norm(points[:, None] - ends[None], axis=2).min(axis=1) < 3.0
    assert near.sum() > 100  # the junctions are sampled
    assert thick[near].min() >= prm.wall_mm


def test_spokes_only_leave_the_round_loop_bands_cut_off(round_loops_1r, tmp_path):
    # the same mechanism with straight radial spokes only: the driver falls apart (the
    # reason for the cup), and the check says so
    out, _ = round_loops_1r
    alt = tmp_path / "spokes"
    shutil.copytree(out, alt)
    rep, passed = build_and_check(alt, preview=False, driver_connection="spokes", bent_links=False)
    assert not passed
    assert rep["results"]["integrity"]["driver"]["bodies"] > 1
    # `mpcmech geometry --drop-cut-off` on it: the pieces left apart that carry contacts
    # are gone (one driver body, less volume by theirs), marked dropped, the integrity
    # check no longer reports them, and the printed closure, which only counts contacts
    # on the driven body, is the same
    g = json.loads((alt / "mechanism.json").read_text())["geometry"]
    left = [r for r in g["reattached"] if not r["joined"]]
    assert left
    dropped = tmp_path / "dropped"
    shutil.copytree(out, dropped)
    rep2, _ = build_and_check(
        dropped, preview=False, driver_connection="spokes", drop_cut_off=True, bent_links=False
    )
    g2 = json.loads((dropped / "mechanism.json").read_text())["geometry"]
    assert g2["params"]["drop_cut_off"] is True
    assert [r["piece_mm3"] for r in g2["reattached"]] == pytest.approx(
        [r["piece_mm3"] for r in g["reattached"]]
    )
    assert all(r["dropped"] for r in g2["reattached"] if not r["joined"])
    d1, d2 = rep["results"]["integrity"]["driver"], rep2["results"]["integrity"]["driver"]
    shreds = sum(g2["driver_shreds_dropped_mm3"]) - sum(g["driver_shreds_dropped_mm3"])
    assert d1["bodies"] - d2["bodies"] == len(left)
    assert d1["volume_mm3"] - d2["volume_mm3"] - shreds == pytest.approx(
        sum(r["piece_mm3"] for r in left), rel=1e-3
    )
    assert "geometry.reattached" not in " ".join(
        f["message"] for f in rep2["failures"] if f["check"] == "integrity"
    )
    assert rep2["results"]["printed_closure"]["E_valiTime"] == pytest.approx(
        rep["results"]["printed_closure"]["E_valiTime"], abs=0.01
    )


def test_bent_links_join_the_round_loop_bands_straight_spokes_cannot(round_loops_1r, tmp_path):
    """With spokes only (no cup), every straight link to the two round-loop bands is cut
    through by the follower's sweep; a bent link (`link_routes`) through the space the
    sweep leaves free joins each band to the hub, and the parts keep clear of each other
    (no driver–follower interference)."""
    out, _ = round_loops_1r
    alt = tmp_path / "bent"
    shutil.copytree(out, alt)
    # a budget of 2 L of 1.5 mm voxels: on the 2026-12-24 machine's round-loop 1R both
    # searches reached the hub after classifying 308 600 voxels, just past the default
    # 300 000, where they stopped ('budget')
    rep, _ = build_and_check(
        alt, preview=False, driver_connection="spokes", link_route_budget=600_000
    )
    g = json.loads((alt / "mechanism.json").read_text())["geometry"]
    assert len(g["reattached"]) == 2
    for r in g["reattached"]:
        assert r["joined"] and r["routed"]["joined"]
        assert all(not t["joined"] for t in r["tried"])  # no straight one joined
        assert len(r["routed"]["corners"]) >= 3  # bent, not straight
    # here both go over the follower to the axis: the hub is raised to meet them, and its
    # report says how high it now goes
    raised = [r["routed"]["hub_raised_to_mm"] for r in g["reattached"]]
    assert g["hub"]["z_mm"][1] == max(raised)
    assert rep["results"]["integrity"]["driver"]["bodies"] == 1
    assert not [f for f in rep["failures"] if f["check"] in ("integrity", "interference")]


def test_driver_pieces_apart_carry_contacts_and_were_tried(built):
    """Every driver body apart from the main one carries a designed contact (loose shreds
    are dropped) and is one that `reattach_pieces` tried and could not join, or whose
    every candidate link the sampled sweep cuts through."""
    from synth.geometry.parts import pair_samples

    out, rep = built
    mech = json.loads((out / "mechanism.json").read_text())
    g = mech["geometry"]
    mesh = trimesh.load_mesh(out / mech["parts"]["driver"])
    shells = sorted(mesh.split(only_watertight=False), key=lambda m: -m.volume)
    c1 = np.concatenate([ps.c1 for ps in pair_samples(mech, g["params"]["samples"])])
    for shell in shells[1:]:
        _, d, _ = trimesh.proximity.closest_point(shell, c1)
        assert d.min() <= g["clearance_mm"] + 0.05 + 1e-6
    not_joined = [r for r in g["reattached"] if not r["joined"]]
    assert len(shells) - 1 <= len(not_joined)
    for r in g["reattached"]:
        # tried, or every candidate cut through by the sampled sweep (not tried)
        assert r["tried"] or r["cut_through_by_sweep"] == r["candidates"]
        assert r["joined"] == (bool(r["tried"]) and r["tried"][-1]["joined"])
    if len(shells) > 1:  # the check says why they are apart
        msg = [
            f["message"]
            for f in rep["failures"]
            if f["check"] == "integrity" and f["part"] == "driver"
        ]
        assert msg and "geometry.reattached" in msg[0]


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


def test_band_width_option_narrows_the_driver_bands(copy_of_synth_1r1t, built):
    """`mpcmech geometry OUT --band-width 6` builds the driver's bands 6 mm across (not
    7.6): recorded in geometry.driver_band, and the carved driver holds less material."""
    out = copy_of_synth_1r1t
    with pytest.raises(SystemExit) as exc:
        main(["geometry", str(out), "--band-width", "6", "--carve-poses", str(CARVE), "--quiet"])
    assert exc.value.code == 0
    mech = json.loads((out / "mechanism.json").read_text())
    assert mech["geometry"]["driver_band"]["width_mm"] == 6.0
    src, _ = built
    mech0 = json.loads((src / "mechanism.json").read_text())
    assert mech0["geometry"]["driver_band"]["width_mm"] == 7.6
    # the driver's material within 5.5 mm of its curves c1: the bands' sections (7.6 or 6
    # by 4 mm, less the same groove), where the links only enter them. The whole part's
    # volume does not tell: its hub, cup and links are most of it and change with the
    # links the narrower bands get (on the 2026-12-24 machine's 1R1T the 6 mm driver was
    # the larger part, 103 914 against 95 166 mm³; 87 491 against 91 816 on 2026-12-21)
    import manifold3d as m3

    from synth.geometry.mesh_queries import manifold_of

    balls = [
        m3.Manifold.sphere(5.5, 16).translate(tuple(float(v) for v in p))
        for ps in pair_samples(mech, 120)
        for p in ps.c1[::2]
    ]
    near_c1 = m3.Manifold.batch_boolean(balls, m3.OpType.Add)

    def near(path) -> float:
        return (manifold_of(trimesh.load_mesh(path)) ^ near_c1).volume()

    narrow, wide = near(out / mech["parts"]["driver"]), near(src / mech0["parts"]["driver"])
    # 6 / 7.6 of the band less the groove is about 0.75 of it
    assert narrow < 0.9 * wide, (narrow, wide)


def test_shifted_follower_fails_with_location(built, tmp_path, capsys):
    src, _ = built
    out = tmp_path / "m"
    shutil.copytree(src, out)
    mesh = trimesh.load_mesh(out / "parts" / "follower.stl")
    mesh.apply_translation((1.0, 0.0, 0.0))
    mesh.export(out / "parts" / "follower.stl")
    with pytest.raises(SystemExit) as exc:
        main(["check", str(out), "--angles", str(ANGLES), "--wall-rays", "500"])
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
    # a crest off the follower's surface is no contact: closure with the printed contacts
    # is lost where c2 is
    assert "printed_closure" in kinds
    pc = rep["results"]["printed_closure"]
    assert pc["E_valiTime"] < 1.0
    # a waived condition only adds contacts: the closure it gives is never less
    waived = pc["E_valiTime_if_waived"]
    assert set(waived) == {
        "crest_on_surface",
        "crest_normal",
        "driver_at_clearance",
        "on_the_driven_body",
    }
    assert all(v >= pc["E_valiTime"] for v in waived.values())
    assert rep["settings"]["wall_rays"] == 500
    assert {w["rays"] for w in rep["results"]["wall"].values()} == {500}


def test_contacts_off_the_driven_body_do_not_count_for_printed_closure(built, tmp_path):
    """The printed closure counts a driver contact only on the body the servo turns: with
    the flange moved onto a separate block, every contact is on an undriven body, so none
    counts and closure fails, while the gaps to the whole driver stay what they were."""
    import manifold3d as m3

    from synth.geometry import checks, export

    src, rep0 = built
    out = tmp_path / "m"
    shutil.copytree(src, out)
    mech = json.loads((out / "mechanism.json").read_text())
    hub = mech["geometry"]["hub"]
    hub["flange_z_mm"] = float(hub["flange_z_mm"]) + 500.0
    (out / "mechanism.json").write_text(json.dumps(mech))
    flange = checks._flange_point(mech["geometry"])
    drv = trimesh.load_mesh(out / mech["parts"]["driver"])
    block = export.to_trimesh(m3.Manifold.cube((10.0, 10.0, 10.0), True).translate(tuple(flange)))
    trimesh.util.concatenate([drv, block]).export(out / mech["parts"]["driver"])
    with pytest.raises(CheckFailed):
        check_parts(out, angles=ANGLES)
    rep = json.loads((out / "check.json").read_text())
    pc = rep["results"]["printed_closure"]
    assert pc["driver_bodies"] >= 2
    assert pc["per_pair_fraction"] == [0.0] * len(pc["per_pair_fraction"])
    assert pc["E_valiTime"] == 0.0
    step = 360.0 / pc["samples"]
    assert pc["open_at_deg"] == [[0.0, 360.0 - step]]  # free over the whole period
    # the intact part's open runs: as many samples as its closure misses
    pc0 = rep0["results"]["printed_closure"]
    n_open = sum(round((b - a) / step) + 1 for a, b in pc0["open_at_deg"])
    assert n_open == round(pc0["samples"] * (1.0 - pc0["E_valiTime"]))
    fail = [f for f in rep["failures"] if f["check"] == "printed_closure"]
    assert fail and "the driven driver's surface" in fail[0]["message"]
    assert fail[0]["angle_deg"] is not None
    # with the block's body counted as driven the contacts are those of the intact part:
    # the check says how much closure the cut-off body costs
    p0 = rep0["results"]["printed_closure"]["E_valiTime"]
    assert pc["E_valiTime_if_waived"]["on_the_driven_body"] == p0 > 0.0
    assert f"{p0:.3f} if the cut-off driver pieces were driven" in fail[0]["message"]
    g0, g = rep0["results"]["contact_gap"], rep["results"]["contact_gap"]
    assert g["fraction_ok"] == g0["fraction_ok"] and g["min_mm"] == g0["min_mm"]


def test_carve_key_poses_keep_every_left_out_pose_within_the_bound():
    """The carve's hull over a window's key poses: ends always kept, and the piece's
    points at every other pose lie within the tolerance of the key poses' polyline."""
    from synth.geometry.parts import _key_poses

    rng = np.random.default_rng(3)
    line = np.linspace(0.0, 1.0, 9)[:, None, None] * np.ones((1, 4, 3))
    assert _key_poses(line, 1e-6).tolist() == [0, 8]  # a straight path needs its ends only
    for _ in range(300):
        n = int(rng.integers(2, 40))
        t = np.cumsum(rng.uniform(0.0, 0.3, n))
        pos = np.stack(
            [np.stack([(5 + k) * np.cos(t + k), 5 * np.sin(t), 0.2 * k * t], -1) for k in range(4)],
            axis=1,
        )
        tol = float(rng.choice([0.003, 0.02, 0.2]))
        key = _key_poses(pos, tol)
        assert key[0] == 0 and key[-1] == n - 1 and np.all(np.diff(key) > 0)
        for a, b in zip(key[:-1], key[1:], strict=True):
            assert _chord_deviation(pos, int(a), int(b)) <= tol + 1e-12
        if _chord_deviation(pos, 0, n - 1) > tol:  # the ends' chord misses: a pose between
            assert len(key) > 2


def test_missing_mechanism_is_input_error(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["geometry", str(tmp_path)])
    assert exc.value.code == 2
    assert "mechanism.json" in capsys.readouterr().err


@pytest.mark.parametrize(
    "option", [["--carve-play-core", "1.5"], ["--carve-play-connectors"]], ids=lambda o: o[0]
)
def test_play_carve_options_without_the_play_carve_are_input_errors(tmp_path, capsys, option):
    # they would do nothing: one line naming the option, exit 2, before any work
    with pytest.raises(SystemExit) as exc:
        main(["geometry", str(tmp_path), *option])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and option[0] in err and "--carve-play > 0" in err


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


def test_closed_void_is_filled_and_not_counted_as_a_body():
    import manifold3d as m3

    from synth.geometry import checks, export

    cube = m3.Manifold.cube((10.0, 10.0, 10.0), True)
    hollow = cube - m3.Manifold.cube((2.0, 2.0, 2.0), True)  # an 8 mm³ sealed void
    mesh = export.to_trimesh(hollow)
    assert len(mesh.split(only_watertight=False)) == 2
    rep = checks.Report()
    checks.integrity("part", mesh, rep)
    assert rep.results["integrity"]["part"]["bodies"] == 1
    assert rep.results["integrity"]["part"]["cavities_mm3"] == pytest.approx([8.0])
    assert not rep.failures
    filled, voids = export.fill_cavities(mesh)
    assert voids == pytest.approx([8.0])
    assert filled.is_watertight and filled.volume == pytest.approx(1000.0)
    # two separate cubes stay two bodies, and the check says so
    two = export.to_trimesh(cube + cube.translate((20.0, 0.0, 0.0)))
    assert export.fill_cavities(two)[1] == []
    rep = checks.Report()
    checks.integrity("part", two, rep)
    assert rep.results["integrity"]["part"]["bodies"] == 2 and rep.failures


def test_a_driver_cut_in_two_says_which_body_the_servo_drives():
    """`checks.integrity` with the flange point: of two bodies the one holding it is
    driven; when the other holds more, the failure says that much is not driven."""
    import manifold3d as m3

    from synth.geometry import checks, export

    small = m3.Manifold.cube((4.0, 4.0, 4.0), True)  # the flange side, 64 mm³
    big = m3.Manifold.cube((10.0, 10.0, 10.0), True).translate((20.0, 0.0, 0.0))
    two = export.to_trimesh(small + big)
    rep = checks.Report()
    checks.integrity("driver", two, rep, driven_at=np.zeros(3))
    r = rep.results["integrity"]["driver"]
    assert r["driven_body_mm3"] == pytest.approx(64.0)
    assert r["not_driven_mm3"] == pytest.approx(1000.0)
    (fail,) = rep.failures
    assert "the servo's flange is on a body of 64 mm³" in fail.message
    assert "1e+03 mm³ of the part is not driven" in fail.message
    assert fail.location == pytest.approx([0.0, 0.0, 0.0])
    # the flange in the big body: two bodies still fail, but nothing big is undriven
    rep = checks.Report()
    checks.integrity("driver", two, rep, driven_at=np.array([20.0, 0.0, 0.0]))
    assert rep.results["integrity"]["driver"]["not_driven_mm3"] == pytest.approx(64.0)
    (fail,) = rep.failures
    assert "not driven" not in fail.message
    # parts.reattach_pieces joins pieces to the body holding the flange point
    from synth.geometry.parts import _holds

    assert _holds(small, np.zeros(3)) and not _holds(big, np.zeros(3))


def test_free_shreds_without_a_contact_are_dropped_and_others_kept():
    from synth.geometry import export

    body = trimesh.creation.box((20.0, 20.0, 20.0))
    shred = trimesh.creation.box((1.0, 1.0, 1.0)).apply_translation((15.0, 0.0, 0.0))
    carrier = trimesh.creation.box((1.0, 1.0, 1.0)).apply_translation((0.0, 15.0, 0.0))
    mesh = trimesh.util.concatenate([body, shred, carrier])
    contacts = np.array([[0.0, 15.6, 0.0], [0.0, 0.0, 10.1]])  # 0.1 mm off the carrier
    out, dropped = export.drop_free_shreds(mesh, contacts, reach_mm=0.25)
    assert dropped == pytest.approx([1.0])
    assert len(out.split(only_watertight=False)) == 2
    assert out.volume == pytest.approx(8001.0)
    # out of reach, the carrier goes too; a detached piece over 1 % of the part stays
    big = trimesh.creation.box((8.0, 8.0, 8.0)).apply_translation((30.0, 0.0, 0.0))
    mesh = trimesh.util.concatenate([body, carrier, big])
    out, dropped = export.drop_free_shreds(mesh, contacts, reach_mm=0.05)
    assert dropped == pytest.approx([1.0])
    assert out.volume == pytest.approx(8512.0)
    # a chip too small to print goes even where it touches a contact
    chip = trimesh.creation.box((0.2, 0.2, 0.2)).apply_translation((0.0, 0.0, 10.2))
    out, dropped = export.drop_free_shreds(
        trimesh.util.concatenate([body, chip]), contacts, reach_mm=0.25
    )
    assert dropped == pytest.approx([0.008])


def _crown_band(n: int = 180, r_mm: float = 15.0, h_mm: float = 5.0, tilt_deg: float = 45.0):
    """A band far from planar: a circle of radius r_mm whose height swings ±h_mm twice a
    turn, n2 towards the axis tilted tilt_deg up (as on fig11 at 20 mm/unit, whose ridges
    lie up to 8 mm off their plate's plane)."""
    from synth.mechanism_io import PairSamples

    a = 2 * np.pi * np.arange(n) / n
    c2 = np.stack([r_mm * np.cos(a), r_mm * np.sin(a), 10.0 + h_mm * np.cos(2 * a)], -1)
    t2 = np.gradient(c2, axis=0)
    t2 /= np.linalg.norm(t2, axis=1, keepdims=True)
    radial = np.stack([np.cos(a), np.sin(a), np.zeros(n)], -1)
    b = np.radians(tilt_deg)
    n2 = -np.cos(b) * radial + np.sin(b) * np.array([0.0, 0.0, 1.0])
    n2 -= np.sum(n2 * t2, axis=1, keepdims=True) * t2
    n2 /= np.linalg.norm(n2, axis=1, keepdims=True)
    return PairSamples(
        t=np.arange(n) / n, c2=c2, n2=n2, t2=t2, c1=c2, n1=n2, t1=t2, p=c2, n=n2,
        z_band=(4.0, 16.0),
    )  # fmt: skip


def _crest_covered(solid, ps) -> np.ndarray:
    out = np.zeros(len(ps.c2), bool)
    for i in range(len(ps.c2)):
        h = solid.ray_cast(tuple(ps.c2[i] - ps.n2[i]), tuple(ps.c2[i] + ps.n2[i]))
        out[i] = (not h) or abs(2.0 * h[0].distance - 1.0) > 0.05
    return out


def test_webs_stay_behind_the_crest_of_a_band_far_from_planar():
    from synth.geometry.parts import (
        GeometryParams,
        plan_follower,
        union,
        web_past_crest_mask,
    )

    ps = _crown_band()
    covered = {}
    for on in (False, True):
        prm = GeometryParams(samples=len(ps.c2), web_behind_crest=on)
        plan = plan_follower([ps], "1R", prm, (0.0, 0.0), [()])
        covered[on] = _crest_covered(union([plan.pieces.solid(), *plan.plates]), ps)
        if not on:
            # the section model says where webs everywhere cover the crest
            mask = web_past_crest_mask(ps, prm, plan.plate_normal[0], plan.plate_core[0])
            assert np.mean(mask == covered[on]) >= 0.95
        else:
            assert 0.3 < plan.web_fraction[0] < 1.0
    assert covered[False].mean() > 0.1
    assert not covered[True].any()


def _inside(solid, pts: np.ndarray) -> np.ndarray:
    import manifold3d as m3

    cube = m3.Manifold.cube((0.004, 0.004, 0.004), True)
    return np.array([(solid ^ cube.translate(tuple(p))).volume() > 0 for p in pts])


def test_plate_keeps_off_the_crests_and_its_grown_copy_holds_it_dilated(monkeypatch):
    # a band whose crest faces almost along its plate's normal: the plate's rim, the ridge
    # base projected on the plane, passes the crest where the band crosses the plane
    import synth.geometry.parts as parts

    ps = _crown_band(h_mm=5.0, tilt_deg=85.0)
    prm = parts.GeometryParams(samples=len(ps.c2))
    outside = ps.c2 - 0.06 * ps.n2  # just beyond each crest
    plate, _, _ = parts.plate_solid(ps, prm)
    assert not _inside(plate, outside).any()
    grown, _, _ = parts.plate_solid(ps, prm, grow=prm.clearance_mm)
    mesh = trimesh.Trimesh(
        np.asarray(plate.to_mesh().vert_properties)[:, :3], np.asarray(plate.to_mesh().tri_verts)
    )
    idx = np.random.default_rng(0).choice(len(mesh.vertices), 300, replace=False)
    moved = mesh.vertices[idx] + 0.9 * prm.clearance_mm * mesh.vertex_normals[idx]
    assert _inside(grown, moved).all()  # the carve's plate holds the follower's, dilated
    with monkeypatch.context() as mp:
        mp.setattr(parts, "crest_keepout", lambda prm: (0.0, 0.0))
        bare, _, _ = parts.plate_solid(ps, prm)
    assert _inside(bare, outside).mean() > 0.1


def _greedy_windows_reference(pos, near, tol):
    """The plain definition of the carve windows: grow one pose at a time."""
    out, npos, j = [], len(near), 0
    while j < npos - 1:
        if not (near[j] or near[j + 1]):
            j += 1
            continue
        j0, j1 = j, j + 1
        while j1 + 1 < npos and (near[j1] or near[j1 + 1]):
            a, b, mid = pos[j0], pos[j1 + 1], pos[j0 + 1 : j1 + 1]
            ab = b - a
            w = np.clip(np.einsum("mri,ri->mr", mid - a, ab) / (ab * ab).sum(-1), 0, 1)
            dev = np.linalg.norm(mid - (a + w[..., None] * ab), axis=-1).max()
            if dev > tol[j0 : j1 + 2].min():
                break
            j1 += 1
        out.append((j0, j1))
        j = j1
    return out


def _chord_deviation(pos: np.ndarray, a: int, b: int) -> float:
    """Largest distance of the points at poses a+1..b-1 from their chords a → b (0 if none)."""
    ab, mid = pos[b] - pos[a], pos[a + 1 : b]
    if not len(mid):
        return 0.0
    w = np.clip(np.einsum("mri,ri->mr", mid - pos[a], ab) / (ab * ab).sum(-1), 0, 1)
    return float(np.linalg.norm(mid - (pos[a] + w[..., None] * ab), axis=-1).max())


def test_carve_windows_are_the_greedy_windows_and_keep_the_bound():
    from synth.geometry.parts import _windows

    rng = np.random.default_rng(1)
    for _ in range(300):
        n = int(rng.integers(3, 120))
        t = np.cumsum(rng.uniform(0.0, 0.2, n))
        pos = np.stack(
            [
                np.stack([(5 + k) * np.cos(t + k), 5 * np.sin(t + k), 0.3 * k * t], -1)
                for k in range(4)
            ],
            axis=1,
        )
        near = rng.random(n) < rng.uniform(0.3, 1.0)
        tol = np.where(rng.random(n) < 0.5, 0.01, 0.15)
        got = _windows(pos, near, tol)
        assert got == _greedy_windows_reference(pos, near, tol)
        for j0, j1 in got:  # every pose inside a window lies within tol of its chord
            assert _chord_deviation(pos, j0, j1) <= tol[j0 : j1 + 1].min() + 1e-12


def test_post_access_finds_where_the_driver_sweeps_across_the_post():
    """A ring on the driver axis (25 mm from the pivot) sweeps a washer; the vertical
    post through the pivot is blocked only where the washer reaches its radius."""
    import manifold3d as m3

    from synth.geometry.parts import post_access, swept_envelope

    mech = {"driver": {"axis_point": [25.0, 0.0, 0.0]}}

    def ring(r0: float, r1: float, z0: float, z1: float) -> m3.Manifold:
        tube = m3.Manifold.cylinder(z1 - z0, r1, r1, 96) - m3.Manifold.cylinder(z1 - z0, r0, r0, 96)
        return tube.translate((0.0, 0.0, z0))

    wide = ring(10.0, 40.0, -12.0, -10.0)  # crosses r = 25 ± 2.2: the post is blocked
    occ, r, z = swept_envelope(wide)
    at = occ[np.argmin(np.abs(z + 11.0))]
    assert at[(r > 10.5) & (r < 39.5)].all() and not at[(r < 9.5) | (r > 40.5)].any()
    acc = post_access(wide, mech, -40.0, 2.2)
    assert acc["vertical_post_blocked"]
    lo, hi = acc["vertical_post_blocked_z_mm"]
    assert -14.5 < lo < -13.5 and -8.5 < hi < -7.5  # the washer's z ± the post radius
    assert not acc["pivot_enclosed"]  # a bent post gets round the washer's rim
    narrow = ring(5.0, 20.0, -12.0, -10.0)  # inside r = 25 - 2.2: the vertical post is clear
    acc = post_access(narrow, mech, -40.0, 2.2)
    assert not acc["vertical_post_blocked"] and acc["free_leaning_posts_deg"]
    # a closed can around the pivot (floor, wall and lid sweep a closed shell): no way out
    can = (
        m3.Manifold.cylinder(30.0, 40.0, 40.0, 96)
        - m3.Manifold.cylinder(26.0, 38.0, 38.0, 96).translate((0.0, 0.0, 2.0))
    ).translate((0.0, 0.0, -15.0))
    acc = post_access(can, mech, -40.0, 2.2)
    assert acc["vertical_post_blocked"] and not acc["free_leaning_posts_deg"]
    assert acc["pivot_enclosed"]


def test_swept_body_voxel_classes_give_the_half_space_answer(synth_1r1t_dir):
    """SweptBody answers from its voxel classes where they are certain and tests only the
    boundary voxels' points: on a real follower its answer is the plain half-space test of
    every piece at every pose, for points around the follower's bands and far from it."""
    from scipy.spatial import ConvexHull

    from synth.geometry.parts import SweptBody

    mech, prm, pairs, plan = follower_plan(synth_1r1t_dir)
    swept = SweptBody(mech, plan.carve, poses=12)
    rng = np.random.default_rng(5)
    c1 = np.concatenate([p.c1 for p in pairs])
    pts = np.concatenate(
        [
            c1[rng.integers(len(c1), size=1500)] + rng.normal(0, 2.0, (1500, 3)),
            rng.uniform(-60, 60, (300, 3)),
        ]
    )
    got = swept.inside(pts)
    r, t = swept.rel[:, :3, :3], swept.rel[:, :3, 3]
    q = np.matmul(pts[None] - t[:, None], r)  # (poses, points, 3), follower frame
    want = np.zeros(q.shape[:2], bool)
    for p in plan.carve.points:
        eq = ConvexHull(p).equations
        want |= (q @ eq[:, :3].T + eq[:, 3] <= 0).all(axis=-1)
    assert 0.02 < want.mean() < 0.98  # both answers occur
    assert (swept.state == 1).mean() < 0.5  # most voxels are decided without a test
    np.testing.assert_array_equal(got, want)


def test_surface_distance_is_trimesh_closest_point_distance(built):
    """The check's point-to-surface distance (python-fcl) against trimesh's closest point,
    on the printed driver and follower, for the designed curves, points on the surface and
    points far off."""
    from synth.geometry.checks import surface_distance
    from synth.geometry.mesh_queries import near_surface

    out, _ = built
    mech = load_mechanism(out)
    pairs = pair_samples(mech, 120)
    rng = np.random.default_rng(2)
    for part, curve in (("driver", "c1"), ("follower", "c2")):
        mesh = trimesh.load_mesh(out / mech["parts"][part], process=True)
        pts = np.concatenate([getattr(p, curve) for p in pairs])
        pts = np.concatenate(
            [
                pts,
                mesh.vertices[rng.integers(len(mesh.vertices), size=30)],
                pts[:30] + rng.normal(0, 20.0, (30, 3)),
            ]
        )
        _, want, _ = trimesh.proximity.closest_point(mesh, pts)
        got = surface_distance(mesh, pts)
        assert want.max() > 5.0  # far points are in the set
        np.testing.assert_allclose(got, want, atol=1e-4)
        # the reattach's and the shred filter's "within reach" test (a ball against the
        # BVH), at the contact reach: both sides of it are in the set
        reach = 0.25
        near = near_surface(mesh, pts, reach)
        sure = np.abs(want - reach) > 1e-4
        assert near[sure].any() and not near[sure].all()
        assert np.array_equal(near[sure], want[sure] <= reach)


def test_link_sweep_says_cut_through_only_when_a_whole_section_is_swept() -> None:
    """`parts.link_sweep` on a straight 20 mm link (`spoke_points` order: the axis quad,
    then the band end's corners) against a swept follower that holds the points of a
    slab across it (every point of some sections, at one pose or another), or of half
    its width only (hits, but material left in every section)."""
    from synth.geometry.parts import link_sweep

    y = np.array([1.5, 1.5, -1.5, -1.5])
    z = np.array([-1.5, 1.5, -1.5, 1.5])
    start = np.stack([np.zeros(4), y, z], axis=1)
    link = np.concatenate([start, start + [20.0, 0, 0], np.zeros((2, 3))])

    class Slab:
        """Inside at pose 0 where lo ≤ x ≤ hi (and y ≥ y_min), at pose 1 nowhere."""

        def __init__(self, lo: float, hi: float, y_min: float = -np.inf) -> None:
            self.lo, self.hi, self.y_min = lo, hi, y_min

        def inside(self, pts: np.ndarray) -> np.ndarray:
            at0 = (pts[:, 0] >= self.lo) & (pts[:, 0] <= self.hi) & (pts[:, 1] >= self.y_min)
            return np.stack([at0, np.zeros(len(pts), bool)])

    hits, cut = link_sweep(Slab(9.0, 11.0), [link])
    assert cut == [True] and hits[0] > 0
    hits, cut = link_sweep(Slab(9.0, 11.0, y_min=0.0), [link])  # the +y half only
    assert cut == [False] and hits[0] > 0
    hits, cut = link_sweep(Slab(30.0, 40.0), [link])  # beyond its end
    assert cut == [False] and hits == [0]


def test_grown_polyline_pieces_hold_the_pieces_grown_by_the_clearance() -> None:
    """`thick_polyline(..., grow_mm=c)` (the carve's connector and post pieces): each
    piece's hull holds the hull of the ungrown piece grown by c — exactly: every facet of
    the grown hull lies at least c beyond the ungrown piece's support in its normal — and
    no facet lies farther out than c / inradius; it is tighter than `dilate`'s 26-point
    growth, from 124 points instead of 3224."""
    from scipy.spatial import ConvexHull

    from synth.geometry.parts import dilate, sphere_inradius, thick_polyline

    line = np.array([[0.0, 0.0, 0.0], [10.0, 2.0, -3.0], [12.0, 8.0, 1.0], [12.5, 8.2, 9.0]])
    r, c = 1.8, 0.2
    plain, grown = thick_polyline(line, r), thick_polyline(line, [r, 2.5, r], grow_mm=c)
    plain[1] = thick_polyline(line, 2.5)[1]
    for p, g in zip(plain, grown, strict=True):
        eq = ConvexHull(g).equations  # n·x + d ≤ 0 inside, |n| = 1
        out = -eq[:, 3] - (p @ eq[:, :3].T).max(axis=0)  # facet offset beyond p's support
        assert out.min() >= c - 1e-9
        assert out.max() <= c / sphere_inradius(12) + 1e-9
        assert len(g) == len(p) < len(dilate(p, c))
        assert ConvexHull(g).volume < ConvexHull(dilate(p, c)).volume


def test_3r_spokes_rule_is_the_c1_circle_that_misses_the_post() -> None:
    # `mpcmech geometry` builds a 3R driver on spokes (no cup round the pivot) only when
    # every c1 and half a band's width stay inside the circle the ball's post keeps clear
    # of: d_x - pin radius - clearance (35 - 2 - 0.2 = 32.8 mm here, band half-width 3.8)
    from synth.geometry.parts import GeometryParams, bands_clear_of_post
    from synth.mechanism_io import PairSamples

    prm = GeometryParams()
    t = np.arange(360) / 360

    def ring(r: float) -> PairSamples:
        a = 2 * np.pi * t
        c = np.stack([r * np.cos(a), r * np.sin(a), 0 * a], axis=1)
        z = np.zeros_like(c)
        return PairSamples(t, c, z, z, c, z, z, c, z, (0.0, 1.0))

    assert bands_clear_of_post([ring(20.0), ring(28.9)], prm, 35.0)
    assert not bands_clear_of_post([ring(20.0), ring(29.1)], prm, 35.0)
    # the default figure_eight_3r's curves go round the pivot (c1 up to 60 mm at d_x 25)
    assert not bands_clear_of_post([ring(60.0)], prm, 25.0)


def test_a_balanced_follower_has_its_centre_of_mass_on_the_joint_axis(
    built, synth_1r1t_dir, tmp_path
):
    """`mpcmech geometry --balance` moves and thickens the tag pad until the follower's
    centre of mass lies on its joint axis (≤ 0.05 mm), measured here on the written STL;
    the same mechanism built without it has its centre of mass off the axis. The moved
    pad is carved like the unmoved one: no driver–follower interference, one follower
    body, and the follower tag's pose in mechanism.json sits on the moved pad."""
    out0, rep0 = built
    mech0 = load_mechanism(out0)
    com0 = trimesh.load_mesh(out0 / mech0["parts"]["follower"]).center_mass
    assert np.hypot(*com0[:2]) > 0.3  # unbalanced by default

    out = tmp_path / "balanced"
    shutil.copytree(synth_1r1t_dir, out)
    rep, _ = build_and_check(out, preview=False, balance=True)
    mech = load_mechanism(out)
    bal = mech["geometry"]["balance"]
    assert bal["balanced"] and bal["com_off_axis_mm"] <= 0.05
    assert bal["com_off_axis_before_mm"] == pytest.approx(np.hypot(*com0[:2]), abs=0.02)
    mesh = trimesh.load_mesh(out / mech["parts"]["follower"])
    assert np.hypot(*mesh.center_mass[:2]) <= 0.06  # the written part, after export
    res = rep["results"]
    assert res["integrity"]["follower"]["bodies"] == 1
    assert res["integrity"]["follower"]["watertight"]
    assert res["interference"]["driver_follower_max_mm3"] <= res["interference"]["allowed_mm3"]
    tag = next(t for t in mech["tags"] if t["body"] == "follower")
    centre = np.asarray(tag["pose"])[:2, 3]
    tag0 = next(t for t in mech0["tags"] if t["body"] == "follower")
    shift = centre - np.asarray(tag0["pose"])[:2, 3]
    assert np.allclose(shift, bal["pad_shift_mm"], atol=1e-6) and np.linalg.norm(shift) > 0.1


def test_link_sweep_tests_at_angles_close_enough_for_the_thinnest_feature(synth_1r1t_dir):
    """The link choice's swept follower is tested at as many driver angles as keep every
    follower vertex within `SWEPT_STEP_MM` of its place at the angle before (measured
    here, at that many angles, on every vertex). `link_sweep` gives the answer of testing
    each link's fill points at each angle; the first, cheap stage's angles (`first_poses`)
    miss follower material that all angles see; and the links `choose_links` reports
    whole are whole at all angles."""
    from synth.geometry.parts import (
        SWEPT_POSES,
        SWEPT_STEP_MM,
        SweptBody,
        _spoke_fill,
        choose_links,
        first_poses,
        hub_z_range,
        link_sweep,
        spoke_points,
        swept_poses,
    )
    from synth.mechanism_io import relative_poses

    mech, prm, pairs, plan = follower_plan(synth_1r1t_dir)
    poses = swept_poses(mech, plan.carve)
    assert poses % SWEPT_POSES == 0
    pts = np.concatenate(plan.carve.points)
    rel = relative_poses(mech, np.arange(poses + 1) / poses)
    steps = [
        np.linalg.norm(
            (rel[a + 1, :3, :3] - rel[a, :3, :3]) @ pts.T
            + (rel[a + 1, :3, 3] - rel[a, :3, 3])[:, None],
            axis=0,
        ).max()
        for a in range(poses)
    ]
    assert max(steps) <= SWEPT_STEP_MM
    # 90 angles are too few here: the follower moves farther than the step between them
    assert poses > SWEPT_POSES

    swept = SweptBody(mech, plan.carve, poses)
    zmin, zmax = hub_z_range(pairs, prm)
    links = [
        spoke_points(ps, i, z, prm)
        for ps in pairs
        for i in range(0, len(ps.c1), 6)
        for z in (float(ps.c1[i, 2]), zmin + 2.0, zmax - 2.0)
    ]
    first = first_poses(swept)
    assert len(first) == SWEPT_POSES
    for which in (None, first):
        hits, cut = link_sweep(swept, links, which)
        want_cut, want_hits = [], []
        for p in links:
            fill = _spoke_fill(p[:2], p[2:4], p[4:8], 1.5)
            h = swept.inside(fill) if which is None else swept.inside(fill)[which]
            want_hits.append(int(h.sum()))
            want_cut.append(bool(h.any(axis=0).reshape(-1, 9).all(axis=1).any()))
        assert cut == want_cut and hits == want_hits
        assert 0 < sum(cut) < len(cut)  # both answers occur
    # the first poses alone miss material that passes between them
    fill = np.concatenate([_spoke_fill(p[:2], p[2:4], p[4:8], 1.5) for p in links])
    seen_all = swept.inside(fill).any(axis=0)
    seen_first = swept.inside(fill, first).any(axis=0)
    assert not (seen_first & ~seen_all).any()
    assert (seen_all & ~seen_first).sum() > 0.01 * seen_all.sum()
    # what choose_links reports whole is whole at every pose
    chosen, report = choose_links(mech, pairs, plan.carve, prm, swept=swept)
    whole = [
        spoke_points(pairs[k], i, z, prm)
        for (kind, k, i, z), lk in zip(
            chosen, [lk for r in report for lk in r["spokes"]], strict=True
        )
        if kind == "spoke" and not lk["cut_through_by_sweep"]
    ]
    assert whole and not any(link_sweep(swept, whole)[1])


def test_3r_connectors_go_round_the_ball_posts_opening():
    # two plates' anchors on either side of −z, below a 3R pivot: the straight connector
    # between them passes under the pivot, through the cone the ball post sweeps
    from synth.geometry.parts import around_post_cone, opening_half_angle_deg, plate_anchor

    half = opening_half_angle_deg(25.0)
    a = plate_anchor(np.array([40.0, 0.0, -40.0]), np.array([0.0, 0.0, 1.0]), "3R")
    b = plate_anchor(np.array([-30.0, 10.0, -45.0]), np.array([0.0, 0.0, 1.0]), "3R")
    # the 3R anchor lies on the core's ray from the pivot (same angle off −z)
    assert np.allclose(a, 0.3 * np.array([40.0, 0.0, -40.0]))
    line = np.array([[40.0, 0.0, -40.0], a, b, [-30.0, 10.0, -45.0]])

    def off_minus_z(p: np.ndarray) -> np.ndarray:
        return np.degrees(np.arccos(-p[:, 2] / np.linalg.norm(p, axis=1)))

    straight = a + np.linspace(0, 1, 9)[:, None] * (b - a)
    assert off_minus_z(straight).min() < half  # the straight route is in the opening
    bent = around_post_cone(line, half, 5.0, inner_mm=6.4)
    assert np.allclose(bent[0], line[0]) and np.allclose(bent[-1], line[-1])
    rho = np.linalg.norm(bent, axis=1)
    lim = half + np.degrees(np.arctan2(5.0, rho))
    assert (off_minus_z(bent)[1:-1] >= lim[1:-1] - 1e-9).all()
    # points are turned about the pivot, not moved in or out
    assert np.allclose(
        rho[1:-1],
        np.linalg.norm(
            np.concatenate(
                [line[k] + np.arange(1, 9)[:, None] / 8 * (line[k + 1] - line[k]) for k in range(3)]
            )[:-1],
            axis=1,
        ),
    )


def test_compose_keeps_disjoint_bodies_and_their_nesting():
    """`parts.compose` puts disjoint bodies side by side without a boolean: the same
    bodies, volume and triangles as their union, with a body inside another's cavity (boxes
    overlapping) kept; `export.clean` uses it when it drops a zero-volume shell."""
    import manifold3d as m3

    from synth.geometry import export
    from synth.geometry.parts import compose

    shell = m3.Manifold.sphere(10.0, 48) - m3.Manifold.sphere(8.0, 48)
    core = m3.Manifold.sphere(5.0, 48)
    side = m3.Manifold.cube((2.0, 2.0, 2.0)).translate((20.0, 0.0, 0.0))
    union = m3.Manifold.batch_boolean([shell, core, side], m3.OpType.Add)
    both = compose(union.decompose())
    assert both.status() == m3.Error.NoError
    assert len(both.decompose()) == 3
    assert both.volume() == pytest.approx(union.volume(), rel=1e-6)
    assert both.num_tri() == union.num_tri()
    mesh = export.to_trimesh(both)
    assert mesh.is_watertight and mesh.volume == pytest.approx(union.volume(), rel=1e-5)
    assert compose([]).is_empty() and compose([core]).volume() == pytest.approx(core.volume())
    # a sliver shell (zero volume) beside them is dropped, the rest composed
    sliver = m3.Manifold.cube((1.0, 1.0, 1e-7)).translate((-30.0, 0.0, 0.0))
    cleaned, n = export.clean(compose([*union.decompose(), sliver]))
    assert n == 1 and len(cleaned.decompose()) == 3


def test_a_3r_counterweight_puts_the_centre_of_mass_on_the_pivot():
    """`balance_follower_3r` (`mpcmech geometry --balance` on a 3R): a follower whose mass
    lies off to one side of its ball (a 30 mm block 50 mm out, on the socket's shell) gets
    a ball on an arm opposite it, refined on the built solid until the centre of mass is
    within 0.05 mm of the pivot; the arm starts in the shell, so the solid stays one body.
    A follower whose weight would have to go into the post's opening (a cone round −z) is
    left unbalanced, with the reason."""
    import manifold3d as m3

    from synth.geometry.parts import (
        GeometryParams,
        balance_follower_3r,
        counterweight_pieces,
        hull,
        socket_shell_radius_mm,
        thick_polyline,
        union,
        volume_centroid,
    )

    prm = GeometryParams()
    rs = socket_shell_radius_mm(prm)
    shell = m3.Manifold.sphere(rs, 48)
    socket = m3.Manifold.sphere(prm.joint_ball_d_mm / 2 + prm.clearance_mm, 48)
    start = rs - 1.0

    def follower(block_at: np.ndarray) -> m3.Manifold:
        """The shell round the socket, a rod out to a 30 mm block, less the socket."""
        block = m3.Manifold.cube((30.0, 30.0, 30.0), center=True).translate(tuple(block_at))
        rod = hull(thick_polyline(np.array([np.zeros(3), block_at]), 3.0)[0])
        return union([shell, rod, block]) - socket

    heavy = np.array([50.0, 5.0, 10.0])
    base = follower(heavy)

    def with_weight(w: np.ndarray, radius: float) -> m3.Manifold:
        pieces = [hull(p) for p in counterweight_pieces(w, radius, start)]
        return union([follower(heavy), *pieces]) - socket

    _, com0 = volume_centroid(base)
    assert np.linalg.norm(com0) > 40.0
    weight, rep = balance_follower_3r(with_weight, base, start, 30.0)
    assert weight is not None and rep["balanced"], rep
    w, radius = weight
    solid = with_weight(w, radius)
    _, com = volume_centroid(solid)
    assert np.linalg.norm(com) <= 0.05 and rep["com_off_pivot_mm"] <= 0.05
    assert rep["com_off_pivot_before_mm"] == pytest.approx(np.linalg.norm(com0), abs=1e-6)
    assert np.dot(w, com0) < 0  # opposite the mass it balances
    assert 8.0 <= radius <= 20.0 and len(solid.decompose()) == 1
    # mass above the pivot would send the weight down the post's opening: refused
    high = follower(np.array([5.0, 0.0, 60.0]))
    none, rep_high = balance_follower_3r(with_weight, high, start, 30.0)
    assert none is None and not rep_high["balanced"] and "opening" in rep_high["reason"]


def test_a_chamfered_band_section_leans_its_rims_45_degrees(synth_1r1t_dir):
    """`--band-chamfer`: the band's section keeps its deep corners and its contact face
    through c1, and cuts the face's two rims at 45°: six corners, the face narrower by
    twice the chamfer, the cut faces' normals 45° from n1 and from b (the rectangle's
    side faces lie along b, which on a 3R points nearly through the pivot)."""
    from synth.geometry.sweeps import driver_frames, driver_section_points

    ps = pair_samples(load_mechanism(synth_1r1t_dir), 90)[0]
    rect = driver_section_points(ps, slice(None), 4.0, 0.0, 6.0)
    cham = driver_section_points(ps, slice(None), 4.0, 0.0, 6.0, 1.5)
    assert rect.shape[1:] == (4, 3) and cham.shape[1:] == (6, 3)
    assert np.allclose(cham[:, :2], rect[:, :2])  # the deep corners
    n, b = driver_frames(ps)
    rel = cham - ps.c1[:, None, :]
    u, v = np.einsum("mpk,mk->mp", rel, n), np.einsum("mpk,mk->mp", rel, b)
    face = np.abs(u) < 1e-9  # corners on the contact face (through c1)
    assert (face.sum(axis=1) == 2).all()
    assert np.allclose(np.abs(v[face]), 1.5)  # 6 mm wide, 1.5 mm off each rim
    # each cut runs from (0, ±(w/2 − c)) to (−c, ±w/2): 45° to both n1 and b
    for a, z in ((2, 3), (5, 4)):
        du, dv = u[:, a] - u[:, z], v[:, a] - v[:, z]
        assert np.allclose(np.abs(du), 1.5) and np.allclose(np.abs(dv), 1.5)
