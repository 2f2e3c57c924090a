"""MuJoCo physics check (sim/): real runs on a real (reduced-budget) 1R1T synthesis."""

from __future__ import annotations

import copy
import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from sim.collision import (
    _half_ellipse_sd,
    build_collision,
    clearance_backlash,
    envelope_gap,
    ridge_params,
    tile_points,
)
from sim.model import MM, build_model
from sim.run import ORIENTATION_LIMIT_DEG, Plant, RunSettings, run_check, run_checks
from synth.geometry.forking import fork_context
from synth.mechanism_io import follower_poses, load_mechanism


@pytest.fixture(scope="session")
def mech_dir(synth_1r1t_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 1R1T example synthesized at the CI budget (tests/conftest.py), copied so this
    module's outputs stay its own; the check judges the file as it is."""
    out = tmp_path_factory.mktemp("sim") / "1r1t"
    shutil.copytree(synth_1r1t_dir, out)
    return out


@pytest.fixture(scope="session")
def cli_run(mech_dir: Path) -> tuple[int, dict, str]:
    """`mpcmech sim OUT --periods 1` in one gravity direction, as a user runs it."""
    proc = subprocess.run(
        [sys.executable, "-c", "from mpcmech.cli import main; main()", "sim", str(mech_dir),
         "--periods", "1", "--gravity", "0,0,-9.81", "--json"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    line = proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else "{}"
    return proc.returncode, json.loads(line), proc.stderr


def test_half_ellipse_distance_matches_brute_force() -> None:
    a, b = 2.0, 1.6
    rng = np.random.default_rng(1)
    u, v = rng.uniform(-3, 1, 5000), rng.uniform(-2.5, 2.5, 5000)
    th = np.linspace(-np.pi / 2, np.pi / 2, 40001)
    bound = np.r_[
        np.c_[-a + a * np.cos(th), b * np.sin(th)],
        np.c_[np.full(4001, -a), np.linspace(-b, b, 4001)],
    ]
    d = np.sqrt(((np.c_[u, v][:, None] - bound[None]) ** 2).sum(-1)).min(1)
    inside = (((u + a) / a) ** 2 + (v / b) ** 2 < 1) & (u > -a)
    assert np.abs(np.where(inside, -d, d) - _half_ellipse_sd(u, v, a, b)).max() < 1e-3


def test_collision_geometry_sits_at_the_clearance(mech_dir: Path) -> None:
    """Frames and offsets: at each tile's own pose the ridge crest is exactly `clearance`
    from the tile (analytic and MuJoCo's own distance), and capsules stay on the crest."""
    mech = load_mechanism(mech_dir)
    params = ridge_params(mech)
    geo = build_collision(mech, params)
    assert abs(params.clearance_mm - 0.2) < 1e-12
    # capsule crest line on the analytic ridge crest: chord error well under 0.05 mm
    for c in geo.capsules[::7]:
        assert np.linalg.norm(c.p1 - c.p0) <= geo.settings.max_piece_mm + 1e-9
    built = build_model(mech, mech_dir, carve=False, measure=False)
    plant = Plant(built, (0.0, 0.0, 0.0))
    m, d = built.model, plant.data
    caps = np.nonzero(built.geom_side == 1)[0]
    tile_geoms = np.nonzero(built.geom_side == 0)[0]  # same order as geo.tiles
    tiles0 = [g for g, t in zip(tile_geoms, geo.tiles, strict=True) if t.samples[0] == 0]
    assert len(tiles0) == len(geo.pairs)
    fromto = np.zeros(6)
    for g in tiles0:
        k = built.geom_pair[g]
        # the first capsule of each pair starts at sample 0, where tile and crest meet
        c0 = next(c for c in caps if built.geom_pair[c] == k)
        dist = mujoco.mj_geomDistance(m, d, int(g), int(c0), 0.01, fromto)
        assert abs(dist / MM - 0.2) < 0.02, (k, dist / MM)
    # analytic check: a tile's centre (between samples, on the fitted plane) is never
    # more than 0.03 mm below the carved wall: min over poses ≤ value at its own pose ≈ 0
    own = [t for t in geo.tiles if t.samples[0] == 0]
    pts = np.concatenate([tile_points(t, 1, 1) for t in own])
    gap = envelope_gap(mech, params, pts, poses=720)
    assert np.all(gap <= 0.03), gap


def test_mjcf_contract(cli_run: tuple[int, dict, str], mech_dir: Path) -> None:
    xml = (mech_dir / "sim" / "mechanism.xml").read_text()
    model = mujoco.MjModel.from_xml_string(xml)
    for body in ("support", "driver", "follower"):
        model.body(body)
    for joint in ("driver", "follower_hinge", "follower_slide"):
        model.joint(joint)
    act = model.actuator("servo")
    assert model.actuator_trnid[act.id, 0] == model.joint("driver").id
    assert np.allclose(model.actuator_forcerange[act.id], [-4.1, 4.1])
    assert model.actuator_forcelimited[act.id]
    mech = load_mechanism(mech_dir)
    assert np.allclose(model.body("driver").pos, np.asarray(mech["driver"]["axis_point"]) * MM)
    # only driver–follower pairs can collide
    fid, did = model.body("follower").id, model.body("driver").id
    for g in range(model.ngeom):
        if model.geom_contype[g] or model.geom_conaffinity[g]:
            assert model.geom_bodyid[g] in (fid, did)
            if model.geom_bodyid[g] == did:
                assert model.geom_contype[g] == 1 and model.geom_conaffinity[g] == 0
            else:
                assert model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 1


def test_cli_report(cli_run: tuple[int, dict, str], mech_dir: Path) -> None:
    rc, summary, err = cli_run
    for key in ("pass", "max_orientation_error_deg", "max_translation_error_mm", "jam",
                "periods", "gravity", "real_time_factor", "runs"):  # fmt: skip
        assert key in summary, key
    assert summary["periods"] == 1 and len(summary["runs"]) == 1
    assert summary["runs"][0]["gravity"] == [0.0, 0.0, -9.81]
    for png in ("trajectory.png", "error.png", "torque.png"):
        assert (mech_dir / "sim" / png).stat().st_size > 1000
    errors = summary["collision_geometry"]["errors"]
    assert errors["capsules"]["p95_abs_mm"] <= 0.05
    # the follower model: auto keeps the capsules unless their runs are not the print's
    fm = summary["follower_model"]
    assert fm["asked"] == "auto"
    assert (fm["used"] == "printed follower") == (fm["capsule_runs_replaced"] is not None)
    # the designed contacts' push angles against this run's friction cone (0.3)
    lock = summary["friction_lock"]
    k = len(load_mechanism(mech_dir)["pairs"])
    assert lock["friction"] == 0.3 and len(lock["inside_friction_cone_fraction"]) == k
    assert all(0.0 <= b <= 90.0 for b in lock["push_angle_deg"]["min"])
    jam = summary["runs"][0]["jam_detail"]
    if jam is not None and not jam.get("diverged"):
        assert len(jam["push_angle_deg"]) == k
        assert any(f.startswith("jam at") and "push" in f for f in summary["runs"][0]["failures"])
        if jam["contacts"]:
            assert any("pressed hardest at" in f for f in summary["runs"][0]["failures"])
        # what holds it there, named in the same line
        if jam["hold"]["kind"] != "no contact":
            assert any("(sim.jam_hold)" in f for f in summary["runs"][0]["failures"])
    # the exit code follows the verdict, and a failure is named in one line
    assert rc == (0 if summary["pass"] else 3), err
    if rc == 3:
        assert err.startswith("mpcmech: sim: ") and err.count("\n") == 1


@pytest.mark.xfail(
    strict=True,
    reason="the follower's ridges carve away designed driver contacts (mechanism.json"
    " metrics.carved) and 0.2 mm clearance allows degrees of play (docs/sim.md, 'Findings')",
)
def test_1r1t_meets_acceptance(cli_run: tuple[int, dict, str]) -> None:
    _, summary, _ = cli_run
    run = summary["runs"][0]
    assert not run["jam"]
    assert run["max_orientation_error_deg"] <= ORIENTATION_LIMIT_DEG["1R1T"]
    assert run["max_translation_error_mm"] <= 0.5
    assert run["periods_completed"] >= 1.0


def test_fewer_than_n_plus_one_pairs_fails(mech_dir: Path) -> None:
    """Keep N = 2 of the pairs of a 1R1T (needs N+1 = 3): not in form closure. Even with
    the designed (uncarved, so more supportive) contact surfaces, the check must fail
    and say at which driver angle."""
    mech = load_mechanism(mech_dir)
    broken = copy.deepcopy(mech)
    broken["pairs"] = broken["pairs"][:2]
    assert clearance_backlash(broken, 0.2)["max_slide_mm"] > 100  # unbounded
    built = build_model(broken, None, carve=False, measure=False)
    res = run_check(built, (0.0, 0.0, -9.81), RunSettings(periods=1))
    assert not res["pass"]
    assert any("driver angle" in f for f in res["failures"])


def test_driver_runs_free_and_a_lost_follower_is_named(mech_dir: Path) -> None:
    """Controls for the detectors: with contacts switched off the servo turns the driver
    through the whole period without a (false) jam, and the follower, which then slides
    down under gravity, is reported as free with 0 pairs in contact."""
    mech = load_mechanism(mech_dir)
    built = build_model(mech, None, carve=False, measure=False)
    built.model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    res = run_check(built, (0.0, 0.0, -9.81), RunSettings(periods=1))
    assert not res["jam"]
    assert res["periods_completed"] >= 1.0
    assert res["max_abs_torque_nm"] < 0.5 * built.servo.stall_torque_nm
    assert not res["pass"]
    assert any("follower free (contacts lost)" in f and "0 of" in f for f in res["failures"])


def test_a_run_where_mujoco_runs_out_of_room_fails(mech_dir: Path) -> None:
    """A model compiled with too little arena memory for its contacts (130 KB; this one
    needs about 110 KB before its first contact): MuJoCo stops with an engine error when
    the contacts do not fit. The run must fail with a message that says where, not raise
    a traceback nor report a motion."""
    mech = load_mechanism(mech_dir)
    built = build_model(mech, None, carve=False, measure=False)
    tight = built.xml.replace("<option ", '<size memory="130K"/>\n  <option ', 1)
    model = mujoco.MjModel.from_xml_string(tight)
    res = run_check(dataclasses.replace(built, model=model, xml=tight), (0.0, 0.0, -9.81),
                    RunSettings(periods=1))  # fmt: skip
    assert not res["pass"]
    assert "out of memory" in res["solver_warnings"]["error"]
    assert any(f.startswith("MuJoCo stopped at driver angle") for f in res["failures"])
    ok = run_check(built, (0.0, 0.0, -9.81), RunSettings(periods=1))
    assert ok["solver_warnings"] is None
    assert not any(f.startswith("MuJoCo") for f in ok["failures"])


def test_gravity_runs_in_parallel_are_the_runs_one_after_another(mech_dir: Path) -> None:
    """`run_checks` forks a process per run (the model inherited, not pickled): the runs
    it yields, in the given order, are the very runs `run_check` makes here (MuJoCo is
    deterministic)."""
    mech = load_mechanism(mech_dir)
    built = build_model(mech, None, carve=False, measure=False)
    gravities = [(0.0, 0.0, -9.81), (9.81, 0.0, 0.0)]
    settings = RunSettings(periods=1)
    assert fork_context() is not None or sys.platform != "linux"
    together = list(run_checks(built, gravities, settings))
    for g, r in zip(gravities, together, strict=True):
        alone = run_check(built, g, settings)
        assert r["gravity"] == list(g)
        np.testing.assert_array_equal(r["_arrays"]["qpos"], alone["_arrays"]["qpos"])
        assert r["failures"] == alone["failures"]


def test_target_at_same_driver_angle(mech_dir: Path) -> None:
    """The runner compares with M2(φ/2π): a plant held at the target pose reads 0 error."""
    mech = load_mechanism(mech_dir)
    built = build_model(mech, None, carve=False, measure=False)
    plant = Plant(built, (0.0, 0.0, 0.0))
    m2 = follower_poses(mech, np.array([0.0]))[0]
    assert np.allclose(plant.follower_pose(), m2, atol=1e-9)


@pytest.mark.parametrize(
    "args, needle",
    [(["/nonexistent/out"], "cannot read"), (["{out}", "--gravity", "1,2"], "--gravity")],
)
def test_cli_bad_input(mech_dir: Path, args: list[str], needle: str) -> None:
    args = [a.replace("{out}", str(mech_dir)) for a in args]
    proc = subprocess.run(
        [sys.executable, "-c", "from mpcmech.cli import main; main()", "sim", *args],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 2
    assert proc.stderr.startswith("mpcmech: ") and needle in proc.stderr
    assert proc.stderr.count("\n") == 1


@pytest.fixture(scope="module")
def built_from_parts(geometry_1r1t):
    """The CI's 1R1T model with its contact geometry fitted to the printed parts."""
    import sim.model as sm
    from synth.mechanism_io import load_mechanism

    out, _ = geometry_1r1t
    mech = load_mechanism(out)
    return out, mech, sm.build_model(mech, out)


def test_driver_pieces_from_the_printed_part_keep_the_clearance(
    geometry_1r1t, built_from_parts, monkeypatch
):
    """With OUT/parts/*.stl the contact geometry is fitted to the printed parts: driver
    pieces cut from the printed driver, capsules kept inside the printed follower. With
    both parts at their target poses (where the printed parts keep their clearance),
    MuJoCo then finds no driver–follower penetration deeper than 0.05 mm at any of 360
    driver angles; the same model without the fit does (the check can fail)."""
    import sim.model as sm

    out, mech, built = built_from_parts
    pieces = built.geometry.driver_patches
    assert pieces is not None and not built.geometry.tiles
    assert pieces.stats["pieces"] > 100
    phantom = built.geometry.errors["phantom_at_targets"]
    assert phantom["angles"] == 360
    assert phantom["max_depth_mm"] <= 0.05, phantom
    assert built.geometry.errors["capsule_fit"]["shrunk"] > 0

    # unfitted: every piece taken as it comes, capsules of the full crest radius
    import sim.part_pieces as dp

    monkeypatch.setattr(dp.PartTest, "fits", lambda self, *a: True)
    monkeypatch.setattr(sm, "fit_capsules", lambda caps, mesh: (caps, None))
    unfit = sm.build_model(mech, out)
    phantom = unfit.geometry.errors["phantom_at_targets"]
    # the printed parts keep their gap there: phantoms stay phantoms with the print known
    assert phantom["max_depth_mm"] > 0.05, phantom
    assert phantom["print_own_overlap"]["contacts_checked"] > 0

    # where the printed parts themselves overlap (here: the target moved 0.5 mm along
    # the slide, into the groove walls), the model's penetration is the print's own
    import synth.mechanism_io as mio

    def pushed(m, t, motion=None):
        out = real_poses(m, t, motion)
        out[:, 2, 3] += 0.5
        return out

    real_poses = mio.follower_poses
    monkeypatch.setattr(mio, "follower_poses", pushed)
    monkeypatch.setattr(sm, "follower_poses", pushed)
    printed = (sm.load_driver_mesh(out, mech), sm.load_part_mesh(out, mech, "follower"))
    bare = sm.phantom_contacts(mech, built.model)
    own = sm.phantom_contacts(mech, built.model, printed=printed)
    assert bare["max_depth_mm"] > 0.2, bare
    assert own["print_own_overlap"]["contacts_in_print_overlap"] > 0
    assert own["max_depth_mm"] <= 0.05, own


@pytest.fixture(scope="module")
def run_kept(built_from_parts):
    """One period at 30 rpm of the parts-fitted 1R1T model, gravity along +x, and the
    printed parts loaded for `sim.print_overlap` (shared by the print-overlap tests)."""
    from sim.print_overlap import printed_parts
    from sim.run import RunSettings, run_check

    out, mech, built = built_from_parts
    run = run_check(built, (9.81, 0.0, 0.0), RunSettings(periods=1, rpm=30.0))
    return run, printed_parts(mech, out)


def test_printed_parts_at_the_simulated_poses(built_from_parts, run_kept) -> None:
    """sim.print_overlap: the printed follower at the poses MuJoCo gives it, against the
    printed driver at the simulated angles. On a real run (one period at 30 rpm, gravity
    along +x) the model keeps the follower out of the print's material (soft contacts: a
    little overlap, under the check's 0.5 mm³); the same run with the follower moved 1 mm
    is found overlapping by more, at the driver angle of a recorded sample.

    Which run keeps to the print depends on the model, for this fixture is not
    carve-aware (its carved contacts hold the follower over 0.40 of the period) and its
    follower turns degrees in its play: the −z run jams (at 171.9° with the printed
    parts' masses, the capsules 1.8 mm³ into the printed driver from 160.0° on) — the
    case `mpcmech sim` runs again with the printed follower. With the 30 g / 50 g mass
    estimates (to 2026-12-23) +x kept to 0.13 mm³; with the print's masses +x reached
    0.66 mm³ and +y kept to 0.096–0.35 mm³; with the contact impedance rising from 0 at
    first touch (solimp (0, 0.95), 2026-12-24) +y reaches 0.715 mm³ at 150° (its error
    3.19° against 2.48°, the capsules' crests leaving the flanks free) and +x keeps to
    0.303 mm³."""
    from sim.cli import left_the_print, not_the_print
    from sim.print_overlap import OVERLAP_LIMIT_MM3, print_overlap

    out, mech, built = built_from_parts
    run, parts = run_kept
    rep = print_overlap(mech, out, [run])
    assert rep is not None
    r = rep["runs"][0]
    assert r["samples"] == len(run["_arrays"]["phi"]) > 300
    assert r["volumes_computed"] == min(r["samples_crossing"], rep["max_volumes"])
    assert r["first_over_limit_at_driver_angle_deg"] is None
    assert r["max_mm3"] <= OVERLAP_LIMIT_MM3, r
    # `mpcmech sim` (--follower-model auto) keeps this run: the capsules kept to the print
    assert not left_the_print(rep)

    moved = dict(run, _arrays=dict(run["_arrays"]))
    pose = np.array(run["_arrays"]["sim_pose"])
    pose[:, 0, 3] += 1.0
    moved["_arrays"]["sim_pose"] = pose
    bad_rep = print_overlap(mech, out, [moved], parts=parts)
    # ... and runs a moved one again with the printed follower
    assert left_the_print(bad_rep) and left_the_print({"runs": [r, *bad_rep["runs"]]})
    assert not_the_print(bad_rep, None) == "left the printed parts"
    # the CLI loads the parts once and poses them run by run: the same report
    assert print_overlap(mech, out, [run], parts=parts) == rep
    bad = bad_rep["runs"][0]
    assert bad["max_mm3"] > OVERLAP_LIMIT_MM3 and bad["computed_over_limit"] > 0
    angles = np.degrees(run["_arrays"]["phi"])
    assert np.min(np.abs(angles - bad["max_at_driver_angle_deg"])) < 1e-9
    # from the first sample on the moved follower is in the driver: found there
    assert bad["first_over_limit_at_driver_angle_deg"] == angles[0]

    # moved only from the middle of the run on: the first sample over the limit is found
    # among the crossing samples (not only the evenly spread measured ones)
    half = len(pose) // 2
    late = np.array(run["_arrays"]["sim_pose"])
    late[half:, 0, 3] += 1.0
    moved["_arrays"]["sim_pose"] = late
    r_late = print_overlap(mech, out, [moved], max_volumes=8, parts=parts)["runs"][0]
    first = r_late["first_over_limit_at_driver_angle_deg"]
    assert first is not None and first >= angles[half] - 1e-9
    assert r_late["first_over_limit_mm3"] > OVERLAP_LIMIT_MM3
    # with the model at hand: the model, in the configuration the run recorded there, is
    # not in the driver where the moved printed follower is — no contact explains it
    r_late = print_overlap(mech, out, [moved], max_volumes=8, parts=parts, built=built)
    r_late = r_late["runs"][0]
    assert r_late["first_over_limit_at_driver_angle_deg"] == first
    assert r_late["over_limit_by_soft_contacts"] == 0
    assert r_late["first_over_limit_beyond_contacts_mm3"] == r_late["first_over_limit_mm3"]


def test_print_overlap_the_soft_contacts_explain(built_from_parts, run_kept) -> None:
    """sim.print_overlap with the model: where the model's own geoms overlap as deeply as
    the printed parts do, the overlap is the soft contacts' penetration, not material the
    model lacks. A recorded configuration of a real run with the follower turned about its
    hinge until the printed parts overlap by more than the limit, model and print posed
    alike: MuJoCo's contacts there explain every piece (allowed any depth), and with the
    allowed depth below the deepest piece's, that piece counts again — the sample is over
    the limit by what remains. On a 1R1T built like this fixture (/work/exp/ci1r1t,
    2026-12-24): at −2.0° the printed parts overlap by 0.77 mm³ in four pieces, the
    deepest 0.229 mm (the model's contacts 0.221 mm there), 0.60 mm³ of it in that piece,
    deeper than the 0.2 mm clearance."""
    from sim.print_overlap import OVERLAP_LIMIT_MM3, print_overlap
    from sim.run import Plant

    out, mech, built = built_from_parts
    run, parts = run_kept
    a = run["_arrays"]
    i = len(a["phi"]) // 3
    plant = Plant(built)
    hinge = int(built.model.jnt_qposadr[built.model.joint("follower_hinge").id])

    def turned(deg: float) -> dict:
        q = np.array(a["qpos"][i])
        q[hinge] += np.radians(deg)
        plant.set_configuration(q)
        one = {k: v[i : i + 1] for k, v in a.items()}
        one["qpos"], one["sim_pose"] = q[None], plant.follower_pose()[None]
        return dict(run, _arrays=one)

    for deg in np.arange(0.2, 4.01, 0.2):
        hits = [
            (r, print_overlap(mech, out, [r], parts=parts)["runs"][0])
            for r in (turned(deg), turned(-deg))
        ]
        hits = [h for h in hits if h[1]["max_mm3"] > OVERLAP_LIMIT_MM3]
        if hits:
            break
    assert hits, "turning the follower 4° about its hinge did not reach the limit"
    r, bare = hits[0]
    assert bare["first_over_limit_at_driver_angle_deg"] is not None  # without the model
    plant.set_configuration(r["_arrays"]["qpos"][0])
    assert plant.contacts_mm()[1].max() > 0.05  # the model penetrates too
    soft = print_overlap(mech, out, [r], parts=parts, built=built, soft_depth_limit_mm=1.0)
    s = soft["runs"][0]
    assert s["over_limit_by_soft_contacts"] == 1
    assert s["first_over_limit_at_driver_angle_deg"] is None
    depth = s["soft_contact_max_depth_mm"]
    assert 0.05 < depth < 1.0
    strict = print_overlap(
        mech, out, [r], parts=parts, built=built, soft_depth_limit_mm=0.9 * depth
    )
    t = strict["runs"][0]
    assert t["soft_contact_max_depth_mm"] is None or t["soft_contact_max_depth_mm"] < depth
    beyond = t["first_over_limit_beyond_contacts_mm3"]
    if beyond is None:  # what the shallower pieces leave is under the limit
        assert t["over_limit_by_soft_contacts"] == 1
    else:
        assert OVERLAP_LIMIT_MM3 < beyond <= t["first_over_limit_mm3"]


def test_printed_follower_pieces(geometry_1r1t) -> None:
    """`build_model(follower_pieces=True)` (`mpcmech sim --printed-follower`): the
    follower modelled by convex pieces of parts/follower.stl where the driver comes near,
    instead of the crest capsules. At the target poses no phantom material (≤ 0.05 mm);
    on a real run the printed parts at the simulated poses stay under the overlap limit."""
    import sim.model as sm
    from sim.part_pieces import PartTest, missing_material
    from sim.print_overlap import OVERLAP_LIMIT_MM3, print_overlap
    from sim.run import RunSettings, run_check
    from synth.mechanism_io import load_mechanism

    out, _ = geometry_1r1t
    mech = load_mechanism(out)
    built = sm.build_model(mech, out, follower_pieces=True)
    fp = built.geometry.follower_patches
    assert fp is not None and fp.stats["pieces"] > 100
    names = [built.model.geom(g).name for g in range(built.model.ngeom)]
    assert not any(n.startswith("ridge") and "_p" not in n for n in names)  # no capsules
    assert built.geometry.errors["phantom_at_targets"]["max_depth_mm"] <= 0.05
    # every corner of every piece lies inside its printed part or within the fit's
    # tolerance of it (exact: ray parity, then the distance to the part's surface); the
    # tolerance-eroded hull test alone let thin blades through (on this fixture 82 driver
    # and 14 follower pieces with a corner up to 0.16 mm out, 2026-12-23)
    drv, fol = sm.load_driver_mesh(out, mech), sm.load_part_mesh(out, mech, "follower")
    for mesh, pieces in ((drv, built.geometry.driver_patches), (fol, fp)):
        test = PartTest(mesh, pieces.settings.tol_mm)
        out_of_part = 0
        for pc in pieces.patches:
            gap = np.linalg.norm(pc.vertices[:, None] - pc.front[None], axis=2).min(axis=1)
            out_of_part += sum(not test.near_or_inside(q) for q in pc.vertices[gap > 1e-9])
        assert out_of_part == 0, (len(pieces.patches), out_of_part)
    # the driver pieces cover the printed driver wherever the whole printed follower
    # comes near, not only its ridges (with the ridges' sweep alone 44 of 540 samples
    # were left bare on the demo's 1R1T); and the measure sees bare driver surface
    missing = built.geometry.errors["missing_at_targets"]
    assert missing["near"] > 100 and missing["uncovered"] == 0, missing
    kept = built.geometry.driver_patches.patches[::2]
    assert missing_material(mech, drv, fol, kept)["uncovered"] > 0.1 * missing["near"]
    # gravity along +x, driven on through any jam (this fixture is not carve-aware and not
    # in form closure once carved; it jammed at 217.3° once the connectors were routed,
    # 2026-12-22, and did not on 2026-12-24's machine): the printed parts at every simulated
    # pose, the stalled ones too, stay under the limit (0.0017 mm³ then) — a jam of the
    # printed shapes, not of phantom material
    run = run_check(built, (9.81, 0.0, 0.0), RunSettings(periods=1, rpm=40.0, stop_on_jam=False))
    r = print_overlap(mech, out, [run])["runs"][0]
    assert r["samples"] > 300 and r["max_mm3"] <= OVERLAP_LIMIT_MM3, r
    # what presses where the parts go deepest into each other (a jam records the same
    # list): the strongest contacts, each with its force, place, depth and geoms (a
    # designed pair's or a printed piece that is none's)
    plant = Plant(built, (9.81, 0.0, 0.0))
    arrays = run["_arrays"]
    deepest = int(np.argmax(arrays["penetration_mm"]))
    assert arrays["penetration_mm"][deepest] > 0.0
    plant.set_configuration(arrays["qpos"][deepest])
    contacts = plant.strongest_contacts()
    forces = [c["normal_force_n"] for c in contacts]
    assert forces and forces == sorted(forces, reverse=True) and min(forces) >= 0.0
    for c in contacts:
        assert len(c["position_mm"]) == 3 and len(c["geoms"]) == 2
        # MuJoCo's contact normal, and its push angle about the follower's joint
        assert abs(np.linalg.norm(c["normal"]) - 1.0) < 1e-3
        assert 0.0 <= c["push_angle_deg"] <= 90.0
        assert all(p is None or 0 <= p < len(mech["pairs"]) for p in c["pairs"])
    pos, _ = plant.contacts_mm()
    assert any(np.allclose(contacts[0]["position_mm"], p, atol=1e-3) for p in pos)
    # whether those contacts alone can hold the follower (sim.jam_hold, checked against
    # hand-solved contacts in test_jam_hold.py): on this hinge + slide the same verdict
    # and the same least friction from the record a jam writes
    hold = plant.what_holds()
    assert hold["kind"] in ("clamp", "wedge", "friction lock", "overload"), hold
    assert hold["contacts"] >= 1 and hold["normal_force_n"] > 0.0
    assert hold["lock_friction"] is None or hold["lock_friction"] >= 0.0
    if hold["kind"] != "overload":
        assert hold["lock_friction"] <= 0.3
        assert abs(sum(hold["holding_share"].values()) - 1.0) < 0.02
        k = len(mech["pairs"])
        assert all(key == "printed" or 0 <= int(key) < k for key in hold["holding_share"])
    jam = run["jam_detail"]
    if jam is not None and not jam.get("diverged"):
        assert jam["contacts"] and jam["contacts"][0]["normal_force_n"] >= 0.0


def test_error_is_compared_with_the_printed_play_at_the_same_driver_angle(tmp_path: Path):
    """sim.report.against_printed_play: the printed play of check.json (per angle, None
    where not held) against a run's error at its driver angles, interpolated around the
    period; an error above it at 95° and nowhere else is found there. `mpcmech sim`'s
    auto follower model replaces such capsule runs when they go more than 0.1° beyond
    (sim.cli.not_the_print), not when they stay within or go less far."""
    from sim.cli import BEYOND_PLAY_LIMIT_DEG, not_the_print
    from sim.report import against_printed_play, check_results

    play = [2.0] * 36
    play[20] = None  # not held at 200°: any error is within
    (tmp_path / "check.json").write_text(
        json.dumps({"results": {"printed_play": {"rotation_deg_per_angle": play}}})
    )
    phi = np.radians(np.arange(0.0, 720.0, 0.5))  # two periods
    err = np.full(phi.size, 1.0)
    err[(np.degrees(phi) % 360 >= 95) & (np.degrees(phi) % 360 < 96)] = 2.5
    err[np.isclose(np.degrees(phi) % 360, 200.0)] = 50.0
    run = {"gravity": [0, 0, -9.81], "_arrays": {"phi": phi, "orientation_error_deg": err}}
    res = against_printed_play(check_results(tmp_path / "check.json"), [run])
    (r,) = res["runs"]
    assert r["first_beyond_at_driver_angle_deg"] == 95.0
    assert r["max_beyond_printed_play_deg"] == pytest.approx(0.5)
    assert r["fraction_within_printed_play"] == pytest.approx(1 - 4 / phi.size)
    assert check_results(tmp_path / "missing.json") is None
    assert against_printed_play(None, [run]) is None
    # 0.5° beyond: replaced, and the reason says how far; 0.05° beyond or within: kept
    why = not_the_print(None, res)
    assert why is not None and "0.50° beyond" in why
    lim = BEYOND_PLAY_LIMIT_DEG
    for peak, kept in ((2.0 + 0.5 * lim, True), (1.9, True), (2.0 + 1.1 * lim, False)):
        err2 = np.where(err == 2.5, peak, err)
        run2 = {**run, "_arrays": {"phi": phi, "orientation_error_deg": err2}}
        res2 = against_printed_play(check_results(tmp_path / "check.json"), [run2])
        assert (not_the_print(None, res2) is None) == kept, peak
    # no check.json: only the overlap decides
    assert not_the_print(None, None) is None


def test_a_printed_driver_in_two_bodies_is_reported(tmp_path: Path) -> None:
    """sim.report.undriven_driver on what `mpcmech check`'s integrity measures (written
    to check.json and read back): a driver in two bodies with most of it off the servo's
    flange is reported with the fraction; one body, or results from before the driven
    body was recorded, are not."""
    import manifold3d as m3

    from sim.report import check_results, undriven_driver
    from synth.geometry import checks, export

    flange = m3.Manifold.cube((4.0, 4.0, 4.0), True)  # 64 mm³ round the flange point
    cup = m3.Manifold.cube((10.0, 10.0, 10.0), True).translate((20.0, 0.0, 0.0))

    def checked(man: m3.Manifold, driven_at: np.ndarray | None) -> dict:
        rep = checks.Report()
        checks.integrity("driver", export.to_trimesh(man), rep, driven_at=driven_at)
        f = tmp_path / "check.json"
        f.write_text(json.dumps({"results": rep.results}))
        return check_results(f)

    r = undriven_driver(checked(flange + cup, np.zeros(3)))
    assert r is not None and r["bodies"] == 2
    assert r["not_driven_mm3"] == pytest.approx(1000.0)
    assert r["not_driven_fraction"] == pytest.approx(1000.0 / 1064.0)
    assert undriven_driver(checked(flange, np.zeros(3))) is None  # one body
    assert undriven_driver(checked(flange + cup, None)) is None  # no flange point recorded
    assert undriven_driver(check_results(tmp_path / "missing.json")) is None


def test_default_gravities_load_a_1r_follower_three_ways() -> None:
    """Gravity along the 1R hinge (z) loads only the hinge, so the default runs for a 1R
    must not spend two of their three directions on ±z; 1R1T (the slide is on z) and 3R
    keep upright and upside down."""
    import numpy as np

    from sim.cli import default_gravities

    g = np.array(default_gravities("1R"))
    assert len(g) == 3
    across = g[:, :2]  # the part of each direction that turns or pushes the follower
    assert (np.linalg.norm(across, axis=1) > 0).sum() == 2
    assert abs(np.linalg.det(across[1:])) > 0  # two different sides
    for cls in ("1R1T", "3R"):
        z = np.array(default_gravities(cls))[:, 2]
        assert (z < 0).any() and (z > 0).any()


def test_swept_part_points_are_the_cells_of_every_posed_vertex(synth_1r1t_dir: Path) -> None:
    """`sim.part_pieces.swept_part_points` (one boolean grid over the swept bounds): the
    cell of every vertex of the subdivided part at every pose, each once, in (i, j, k)
    order, and the slack from the largest step between consecutive poses."""
    import trimesh

    from sim.part_pieces import swept_part_points
    from synth.mechanism_io import relative_poses

    mech = load_mechanism(synth_1r1t_dir)
    part = trimesh.creation.icosphere(subdivisions=2, radius=6.0)
    part.apply_translation([3.0, -2.0, 10.0])
    pts, slack = swept_part_points(mech, part, poses=24, edge_mm=1.0, voxel_mm=0.5)
    v, _ = trimesh.remesh.subdivide_to_size(part.vertices, part.faces, 1.0)
    g = relative_poses(mech, np.arange(24) / 24)
    w = np.einsum("tab,jb->tja", g[:, :3, :3], v) + g[:, None, :3, 3]
    cells = np.unique(np.floor(w.reshape(-1, 3) / 0.5).astype(np.int64), axis=0)
    assert len(cells) > 1000
    assert np.array_equal(pts, (cells + 0.5) * 0.5)
    step = np.linalg.norm(np.diff(w, axis=0, append=w[:1]), axis=2).max()
    assert slack == pytest.approx(1.0 / np.sqrt(3.0) + 0.25 * np.sqrt(3.0) + 0.5 * step)


@pytest.mark.parametrize("with_hull", [True, False])
def test_a_piece_corner_out_of_the_part_is_refused(with_hull: bool) -> None:
    """`PartTest.back_corners_fit` on a 10 mm box: a piece on the bottom face whose back
    corners stay inside fits; carried 0.2 mm out of the top face it does not; 0.02 mm out
    (under the 0.03 mm tolerance) it does. With and without the piece's hull (qhull
    refuses flat pieces; then every back point is tested)."""
    import trimesh
    from scipy.spatial import ConvexHull

    from sim.part_pieces import PartTest

    test = PartTest(trimesh.creation.box((10.0, 10.0, 10.0)), 0.03)
    front = np.array([[0.0, 0.0, -5.0], [1.0, 0.0, -5.0], [0.0, 1.0, -5.0]])
    inward = np.tile([0.0, 0.0, 1.0], (3, 1))
    for depth_mm, fits in ((0.5, True), (10.2, False), (10.02, True)):
        depth = np.array([0.5, 0.5, depth_mm])
        hull = ConvexHull(np.vstack([front, front + depth[:, None] * inward]))
        got = test.back_corners_fit(front, inward, depth, hull if with_hull else None)
        assert got is fits, (depth_mm, got)


def test_moving_parts_weigh_what_the_print_weighs(built_from_parts, mech_dir: Path) -> None:
    """The driver and follower bodies carry the printed parts' mass, centre of mass and
    inertia (parts/*.stl at the print density), not a guess (the demo's 1R1T: follower
    10.1 g, driver 126 g in PLA, where the estimates said 30 g and 50 g). Without parts
    (synthesis only) the estimate is used and the summary says so."""
    import trimesh

    import sim.model as sm

    out, mech, built = built_from_parts
    rho = sm.PhysicsParams().density_kg_m3 * 1e-9  # kg/mm³
    model = built.model
    for name in ("driver", "follower"):
        mesh = trimesh.load(out / "parts" / f"{name}.stl", force="mesh")
        body = model.body(name)
        mass = mesh.volume * rho
        assert body.mass[0] == pytest.approx(mass, rel=1e-5)
        assert np.allclose(body.ipos, mesh.center_mass * MM, atol=1e-7)  # m
        moments = np.linalg.eigvalsh(mesh.moment_inertia * rho * MM * MM)
        assert np.allclose(np.sort(body.inertia), moments, rtol=1e-4)
        assert built.inertials[name].source.startswith(f"parts/{name}.stl")
    summary = sm.model_summary(built)["inertials"]
    assert summary["follower"]["mass_kg"] == pytest.approx(model.body("follower").mass[0])
    # half the density, half the mass
    half = sm.PhysicsParams(density_kg_m3=620.0)
    light = sm.printed_inertials(out, mech, half)
    assert light["follower"].mass_kg == pytest.approx(0.5 * built.inertials["follower"].mass_kg)

    bare = load_mechanism(mech_dir)
    est = sm.build_model(bare, None, measure=False)
    assert est.inertials["follower"].source.startswith("estimate")
    assert est.model.body("follower").mass[0] == pytest.approx(0.03)
