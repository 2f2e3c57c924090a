"""Synthesis on real runs: contact-table consistency, closure metrics, honest failure."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from synth.closure import closure_metrics, hull_signed_distance, projected_normals
from synth.mechanism_io import follower_poses, load_mechanism, pair_samples
from synth.motion import load_motion
from synth.restarts import restart_record

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
# The CI-budget synthesis is shared (tests/conftest.py); the full searches run in
# benchmarks/bench_synth.py.


@pytest.fixture(scope="module")
def mech_1r1t(synth_1r1t_dir: Path) -> dict:
    """The 1R1T example synthesized at the CI budget (tests/conftest.py)."""
    return load_mechanism(synth_1r1t_dir)


def test_reduced_budget_run_reaches_dynamic_form_closure(mech_1r1t: dict) -> None:
    m = mech_1r1t["metrics"]
    assert mech_1r1t["status"] == "ok", mech_1r1t["reason"]
    assert m["E_valiTime"] == 1.0
    assert m["E_maxDist"] <= -m["epsilon"]
    assert m["K"] >= 3  # N + 1 for a 2-DOF joint
    assert m["max_abs_n_dot_t1"] <= 0.05


def test_contact_table_is_self_consistent(mech_1r1t: dict) -> None:
    s = mech_1r1t["samples"]
    p, n, c1, c2 = (np.asarray(s[k]) for k in ("p", "n", "c1", "c2"))
    poses = np.asarray(s["follower_pose"])
    phi = np.asarray(s["driver_angle_rad"])
    d_x = mech_1r1t["driver"]["axis_point"][0]
    scale = np.abs(p).max()
    via_follower = np.einsum("nij,knj->kni", poses[:, :3, :3], c2) + poses[:, :3, 3]
    rz = np.zeros((len(phi), 3, 3))
    rz[:, 0, 0], rz[:, 0, 1], rz[:, 1, 0], rz[:, 1, 1] = (
        np.cos(phi),
        -np.sin(phi),
        np.sin(phi),
        np.cos(phi),
    )
    rz[:, 2, 2] = 1
    via_driver = np.einsum("nij,knj->kni", rz, c1) + np.array([d_x, 0, 0])
    assert np.abs(via_follower - p).max() <= 1e-6 * scale
    assert np.abs(via_driver - p).max() <= 1e-6 * scale
    assert np.allclose(np.linalg.norm(n, axis=-1), 1.0, atol=1e-9)
    t2 = np.asarray(s["T2_unit"])
    assert np.abs(np.sum(n * t2, axis=-1)).max() < 1e-9
    # Relative-velocity condition n·v12 = 0 through n ⊥ T1 (reported, bounded).
    t1 = np.asarray(s["T1_unit"])
    assert np.abs(np.sum(n * t1, axis=-1)).max() == pytest.approx(
        mech_1r1t["metrics"]["max_abs_n_dot_t1"]
    )


def test_follower_pose_is_the_target_at_every_keyframe(mech_1r1t: dict) -> None:
    motion = load_motion(EXAMPLES / "rocker_slide_1r1t.yaml")
    poses = follower_poses(mech_1r1t, motion.t_knots)
    ang = np.degrees(np.arctan2(poses[:, 1, 0], poses[:, 0, 0]))
    assert np.abs(ang - np.degrees(motion.angle_rad)).max() <= 0.1
    assert np.abs(poses[:, 2, 3] - motion.translation_mm).max() <= 1e-6
    stored = np.asarray(mech_1r1t["samples"]["follower_pose"])
    assert np.allclose(stored, motion.poses(np.asarray(mech_1r1t["samples"]["t"])))


def test_stored_metrics_match_a_recomputation_from_the_samples(mech_1r1t: dict) -> None:
    s = mech_1r1t["samples"]
    p = np.transpose(np.asarray(s["p"]), (1, 0, 2))
    n = np.transpose(np.asarray(s["n"]), (1, 0, 2))
    dist = hull_signed_distance(projected_normals("1R1T", p, n))
    assert np.allclose(dist, s["dist"])
    vt, md = closure_metrics(dist)
    assert vt == mech_1r1t["metrics"]["E_valiTime"] and md == pytest.approx(
        mech_1r1t["metrics"]["E_maxDist"]
    )
    # The pairs re-sampled from their control points reproduce the table.
    again = pair_samples(mech_1r1t, len(s["t"]))
    assert np.allclose(np.stack([a.c2 for a in again]), s["c2"], atol=1e-9)
    assert np.allclose(np.stack([a.n for a in again]), s["n"], atol=1e-9)


def test_curves_stay_in_disjoint_z_bands(mech_1r1t: dict) -> None:
    c2 = np.asarray(mech_1r1t["samples"]["c2"])
    bands = [pair["z_band"] for pair in mech_1r1t["pairs"]]
    for k, (lo, hi) in enumerate(bands):
        assert lo - 1e-6 <= c2[k, :, 2].min() and c2[k, :, 2].max() <= hi + 1e-6
    for below, above in zip(bands, bands[1:], strict=False):
        assert below[1] < above[0]


def _synth_fig11(out: Path, *args: str, timeout: float) -> subprocess.CompletedProcess[str]:
    """`mpcmech synth examples/fig11_nonuniform_1r.yaml -o OUT ARGS` in a new process."""
    return subprocess.run(
        [
            sys.executable,
            "-c",
            "from mpcmech.cli import main; main()",
            "synth",
            str(EXAMPLES / "fig11_nonuniform_1r.yaml"),
            "-o",
            str(out),
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


# One solve per band cannot give a 1R follower bands of both torque signs.
STARVED = ("--k-max", "2", "--max-attempts", "1", "--pool-size", "1", "--dx-mm", "30")
STARVED += ("--workers", "1", "--quiet")


def test_no_mechanism_exits_3_and_writes_the_best_one(tmp_path: Path) -> None:
    out = tmp_path / "fail"
    res = _synth_fig11(out, *STARVED, timeout=600)
    assert res.returncode == 3, res.stderr
    assert "no mechanism met the targets" in res.stderr
    data = json.loads((out / "mechanism.json").read_text())
    assert data["status"] == "failed" and data["reason"]
    assert data["metrics"]["E_maxDist"] is None or data["metrics"]["E_maxDist"] > -0.02


def test_restarts_with_no_mechanism_keep_the_nearest_and_exit_3(tmp_path: Path) -> None:
    # the same starved search at two seeds: neither meets the targets, so the one kept is
    # the one with the most closure, and synth still fails
    out = tmp_path / "fail"
    res = _synth_fig11(out, *STARVED, "--restarts", "2", timeout=600)
    assert res.returncode == 3, res.stderr
    data = json.loads((out / "mechanism.json").read_text())
    seeds = data["metrics"]["restarts"]["seeds"]
    assert [r["status"] for r in seeds] == ["failed", "failed"]
    kept = next(r for r in seeds if r["seed"] == data["metrics"]["seed"])
    assert kept["closure"] == max(r["closure"] for r in seeds)
    assert restart_record(data)["closure"] == pytest.approx(kept["closure"])


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--k-min", "1"], "--k-min: must be at least N+1 = 2"),
        (["--k-max", "1"], "--k-max: must be at least N+1 = 2"),
        (["--k-min", "5", "--k-max", "3"], "--k-min: 5 is larger than --k-max 3"),
        (["--max-crest-buried", "0.1"], "--max-crest-buried: needs --carve-aware"),
        (["--reach-aware"], "--reach-aware: needs --carve-aware"),
        (["--c1-radius-max-mm", "-1"], "--c1-radius-max-mm: must not be negative"),
        (["--restarts", "0"], "--restarts: must be at least 1"),
        (
            ["--carve-aware", "--max-crest-buried", "1.5"],
            "--max-crest-buried: must be a fraction in [0, 1]",
        ),
    ],
)
def test_search_option_bad_input_is_one_line_exit_2(
    tmp_path: Path, args: list, needle: str
) -> None:
    res = _synth_fig11(tmp_path / "o", *args, timeout=120)
    lines = [x for x in res.stderr.splitlines() if x.strip()]
    assert res.returncode == 2 and len(lines) == 1 and needle in lines[0], res.stderr
    assert not (tmp_path / "o").exists()


def test_a_contact_inside_the_friction_cone_is_warned_about(tmp_path: Path) -> None:
    # at the paper's γ0 = 10° the 1R search sits at its bound, 11.5°: inside the friction
    # cone of printed PLA (16.7° at μ 0.3), which `mpcmech synth` must say
    out = tmp_path / "fig11"
    res = _synth_fig11(out, "--dx-mm", "25", "--workers", "2", timeout=600)
    assert res.returncode == 0, res.stderr
    lock = json.loads((out / "mechanism.json").read_text())["metrics"]["friction_lock"]
    assert lock["friction"] == 0.3
    assert max(lock["inside_friction_cone_fraction"]) > 0.0
    assert min(lock["push_angle_deg"]["min"]) < lock["friction_angle_deg"]
    assert "pushes inside the friction cone (16.7° at μ 0.3)" in res.stderr


def test_restarts_keep_the_seed_with_the_least_play(tmp_path: Path) -> None:
    # Two seeds of the 1R search: the file written is the seed `--restarts` chose, every
    # seed's record is kept, and no other seed that met the targets has less play.
    out = tmp_path / "fig11"
    res = _synth_fig11(out, "--dx-mm", "25", "--restarts", "2", "--workers", "2", timeout=900)
    assert res.returncode == 0, res.stderr
    data = json.loads((out / "mechanism.json").read_text())
    rs = data["metrics"]["restarts"]
    assert [r["seed"] for r in rs["seeds"]] == [0, 1]
    assert rs["chosen_seed"] == data["metrics"]["seed"]
    chosen = next(r for r in rs["seeds"] if r["seed"] == rs["chosen_seed"])
    # the record is the written mechanism's own play, recomputed from it
    rec = restart_record(data)
    assert rec["play_score"] == pytest.approx(chosen["play_score"])
    assert rec["K"] == chosen["K"] and rec["status"] == "ok"
    rot = data["metrics"]["play_at_0.2mm"]["rotation_deg"]["max"]
    assert rec["play_score"] == pytest.approx(rot / 1.0)
    # (an ok seed's play can be unbounded: without --carve-aware ok asks only for the
    # designed closure, and the carve may leave the follower free somewhere)
    assert chosen["play_score"] is not None
    for r in rs["seeds"]:
        if r["status"] == "ok" and r["play_score"] is not None:
            assert chosen["play_score"] <= r["play_score"]
    # the seeds gave different mechanisms (else the choice would be empty)
    assert len({round(r["play_score"] or -1.0, 6) for r in rs["seeds"]}) == 2
    assert rs["seconds_total"] >= data["metrics"]["seconds"]


def test_c1_radius_bound_is_the_distance_from_the_driver_axis() -> None:
    # The bound's constraint columns are (|c1_xy| - R) / R at every sample, on the real
    # kinematics of the 3R example (d_x = 35 mm) and a seed curve of its search: the
    # columns the solver sees are the driver-frame radii the geometry will carve.
    import math

    from synth.candidates import CandidateSettings, seed_curve
    from synth.conjugate import N_CTRL_THETA, PairKinematics, PairSpec, energies

    motion = load_motion(EXAMPLES / "figure_eight_3r.yaml")
    kin = PairKinematics(motion.sample(np.arange(120) / 120), 7.0, 120, 5.0)
    st = CandidateSettings()
    rng = np.random.default_rng(3)
    cp, axis = seed_curve(rng, kin, "3R", (-0.225, 0.225), st, "wpath")
    spec = PairSpec(band=(-0.225, 0.225), axis=tuple(axis))
    x = np.concatenate([cp.reshape(-1), np.zeros(N_CTRL_THETA)])  # c1 does not need θ
    geo = kin.geometry(x, spec)
    plain = energies(geo, spec, "3R", math.radians(10), 5.0, 0.1)
    bound = energies(geo, spec, "3R", math.radians(10), 5.0, 0.1, c1_radius_max_mm=20.0)
    extra = bound.closure_c[0, plain.closure_c.shape[1] :]
    r_mm = 5.0 * np.hypot(geo.c1[0, :, 0], geo.c1[0, :, 1])
    assert extra.shape == (120,)
    assert np.allclose(extra, (r_mm - 20.0) / 20.0)
    # and it is the distance of the world contact from the axis through (d_x, 0)
    p_mm = 5.0 * geo.p[0]
    assert np.allclose(r_mm, np.hypot(p_mm[:, 0] - 35.0, p_mm[:, 1]))
