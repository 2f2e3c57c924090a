"""Play at a clearance (synth.play): exact on hand-made contact sets, and checked against
an independent linear programme."""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import linprog

from synth.play import joint_normals, play_at


def test_1r_two_opposed_contacts_play_is_clearance_over_arm() -> None:
    r, c = 12.0, 0.2
    p = np.array([[r, 0, 0], [-r, 0, 0]], float)
    n = np.array([[0, 1, 0], [0, 1, 0]], float)  # torque arms +r and −r about z
    rot, _ = play_at("1R", joint_normals("1R", p, n), c)
    assert math.isclose(rot, c / r, rel_tol=1e-12)
    # one-sided contacts do not hold the follower
    assert play_at("1R", joint_normals("1R", p[:1], n[:1]), c)[0] == math.inf


def test_3r_six_axis_contacts_play_is_the_cube_diagonal() -> None:
    r, c = 10.0, 0.2
    a = np.concatenate([np.eye(3), -np.eye(3)]) * r  # generalized normals p × n
    rot, _ = play_at("3R", a, c)
    assert math.isclose(rot, math.sqrt(3) * c / r, rel_tol=1e-9)
    assert play_at("3R", a[:5], c)[0] == math.inf  # one direction left open


def test_1r1t_play_matches_a_linear_programme() -> None:
    rng = np.random.default_rng(3)
    c = 0.2
    compared = 0
    for _ in range(20):
        # five contacts whose normals positively span the (v_z, ω_z) plane
        ang = np.sort(rng.uniform(0, 2 * np.pi, 5))
        if np.max(np.diff(np.concatenate([ang, [ang[0] + 2 * np.pi]]))) >= np.pi:
            continue
        a = np.stack([np.cos(ang), 8.0 * np.sin(ang)], axis=1)  # (n_z, τ_z in mm)
        rot, slide = play_at("1R1T", a, c)
        best = []
        for u in ([0, 1], [0, -1], [1, 0], [-1, 0]):
            free = [(None, None)] * 2
            res = linprog(-np.array(u, float), A_ub=-a, b_ub=np.full(5, c), bounds=free)
            assert res.status == 0
            best.append(-res.fun)
        assert math.isclose(rot, max(best[:2]), rel_tol=1e-6)
        assert math.isclose(slide, max(best[2:]), rel_tol=1e-6)
        compared += 1
    assert compared >= 10  # the draws that span the plane were compared, not skipped


def test_arm_bound_in_synthesis_bounds_the_play(tmp_path) -> None:
    # a real synthesis with a least torque arm of 3 mm: every contact's arm holds it,
    # and the play at 0.2 mm with all contacts is at most 0.2 / 3 rad (3.8°); without
    # the bound the same search gives arms down to 0.13 mm (play up to 85°)
    from dataclasses import replace

    from conftest import synthesize_example

    from synth.mechanism_io import load_mechanism, pair_samples
    from synth.play import clearance_play
    from synth.search import SearchSettings

    s = SearchSettings(dx_values=(5.0,), workers=2, seed=0)
    s = replace(s, candidate=replace(s.candidate, arm_min_mm=3.0))
    result = synthesize_example("fig11_nonuniform_1r", s, tmp_path)
    assert result.ok, result.reason
    mech = load_mechanism(tmp_path)
    assert mech["metrics"]["arm_min_mm"] == 3.0
    for ps in pair_samples(mech, 360):
        assert np.abs(np.cross(ps.p, ps.n)[:, 2]).min() >= 3.0 * 0.98
    k = len(mech["pairs"])
    play = clearance_play(mech, 0.2, np.ones((k, 360), bool))
    assert play["bounded_fraction"] == 1.0
    assert play["rotation_deg"]["max"] <= math.degrees(0.2 / (3.0 * 0.98))


def test_synth_rejects_bad_arm_and_loop_length_with_one_line(tmp_path, capsys) -> None:
    from pathlib import Path

    import pytest

    from mpcmech.cli import main

    motion = str(Path(__file__).resolve().parents[1] / "examples" / "fig11_nonuniform_1r.yaml")
    for args, field in (
        (["--arm-min-mm", "-1"], "--arm-min-mm"),
        (["--gamma0-deg", "0"], "--gamma0-deg"),
        (["--radius-min-mm", "-2"], "--radius-min-mm"),
        (["--gamma0-deg", "90"], "--gamma0-deg"),
        (["--loop-length", "3,2"], "--loop-length"),
        (["--loop-length", "pi"], "--loop-length"),
    ):
        with pytest.raises(SystemExit) as exc:
            main(["synth", motion, "-o", str(tmp_path / "x"), *args])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and field in err[0]
        assert not (tmp_path / "x" / "mechanism.json").exists()
