"""Friction lock (synth.friction): push angles on hand-made contacts, the jam message's
numbers on a real mechanism, and the γ0 bound on a real synthesis."""

from __future__ import annotations

import math

import numpy as np

from synth.friction import force_gain, friction_angle_deg, lock_summary, push_angle_deg


def _unit(v: list[float]) -> np.ndarray:
    a = np.asarray(v, float)
    return a / np.linalg.norm(a)


def test_push_angle_per_joint_on_hand_made_contacts() -> None:
    p = np.array([10.0, 0.0, 3.0])  # 10 mm out on x, 3 mm up the axis
    b = math.radians(12.0)
    # normal 12° off the radial (x) towards the tangent (y), no axial part
    n = np.array([-math.cos(b), math.sin(b), 0.0])
    assert math.isclose(push_angle_deg("1R", p, n), 12.0, abs_tol=1e-9)
    assert math.isclose(push_angle_deg("1R1T", p, n), 12.0, abs_tol=1e-9)
    # an axial tilt does not help a hinge (its axis takes it), but slides a 1R1T
    n2 = _unit([-math.cos(b), math.sin(b), 1.0])
    nt = math.sin(b) / math.sqrt(2.0)
    assert math.isclose(push_angle_deg("1R", p, n2), math.degrees(math.asin(nt)), abs_tol=1e-9)
    assert math.isclose(
        push_angle_deg("1R1T", p, n2),
        math.degrees(math.asin(math.sqrt(nt**2 + 0.5))),
        abs_tol=1e-9,
    )
    # 3R: the angle between the normal's line and the line to the pivot, either sense
    q = np.array([0.0, 8.0, 0.0])
    m = np.array([0.0, -math.cos(b), math.sin(b)])
    assert math.isclose(push_angle_deg("3R", q, m), 12.0, abs_tol=1e-9)
    assert math.isclose(push_angle_deg("3R", q, -m), 12.0, abs_tol=1e-9)
    # a normal through the axis can only load the joint
    assert push_angle_deg("1R", p, np.array([-1.0, 0.0, 0.0])) == 0.0
    assert math.isclose(friction_angle_deg(0.3), 16.699, abs_tol=1e-3)


def test_force_gain_grows_to_the_cone() -> None:
    # a push along the motion needs the load's force; without friction 1 / sin β; at
    # the cone's edge it is unbounded and inside it no force drives
    g = force_gain(np.array([90.0, 30.0, 17.0, 16.0]), 0.3)
    assert math.isclose(g[0], 1.0, rel_tol=1e-12)
    phi = math.atan(0.3)
    assert math.isclose(g[1], math.cos(phi) / math.sin(math.radians(30.0) - phi))
    assert g[2] > 50.0 and math.isinf(g[3])
    assert math.isclose(force_gain(np.array(30.0), 0.0), 2.0, rel_tol=1e-12)


def test_lock_summary_counts_the_period_inside_the_cone() -> None:
    t = np.linspace(0, 2 * math.pi, 8, endpoint=False)
    p = np.stack([10 * np.cos(t), 10 * np.sin(t), np.zeros_like(t)], axis=-1)
    radial, tangent = -p / 10, np.stack([-np.sin(t), np.cos(t), 0 * t], axis=-1)
    beta = np.radians(np.array([5, 5, 5, 5, 30, 30, 30, 30.0]))[:, None]
    n0 = np.cos(beta) * radial + np.sin(beta) * tangent  # inside at half the period
    n1 = np.cos(np.radians(40)) * radial + np.sin(np.radians(40)) * tangent  # never
    s = lock_summary("1R", np.stack([p, p]), np.stack([n0, n1]), 0.3)
    assert s["inside_friction_cone_fraction"] == [0.5, 0.0]
    phi = friction_angle_deg(0.3)
    assert np.allclose(s["least_margin_deg"], [5.0 - phi, 40.0 - phi])
    assert s["all_inside_fraction"] == 0.0
    assert math.isclose(s["push_angle_deg"]["min"][0], 5.0, abs_tol=1e-9)
    assert math.isclose(s["push_angle_deg"]["median"][1], 40.0, abs_tol=1e-9)


def test_gamma0_and_radius_bound_a_real_synthesis(tmp_path) -> None:
    # at the paper's γ0 = 10° the 1R search sits at its bound (push angles down to
    # 11.5°, inside the 16.7° friction cone at μ 0.3); with γ0 = 20° every contact
    # pushes at ≥ 20° (the solver's margin is 1.5°, its samples are the file's)
    from dataclasses import replace

    from conftest import synthesize_example

    from synth.mechanism_io import load_mechanism
    from synth.search import SearchSettings

    s = SearchSettings(dx_values=(5.0,), workers=2, seed=0)
    s = replace(s, candidate=replace(s.candidate, gamma0=math.radians(20.0), radius_min_mm=3.0))
    result = synthesize_example("fig11_nonuniform_1r", s, tmp_path)
    assert result.ok, result.reason
    mech = load_mechanism(tmp_path)
    m = mech["metrics"]
    assert math.isclose(m["gamma0_deg"], 20.0)
    p = np.asarray(mech["samples"]["p"])
    n = np.asarray(mech["samples"]["n"])
    beta = push_angle_deg("1R", p, n)
    assert beta.min() >= 20.0
    # and every contact stays 3 mm off the hinge axis, where the printed pin stands
    assert m["radius_min_mm"] == 3.0
    assert np.hypot(p[..., 0], p[..., 1]).min() >= 3.0
    fl = m["friction_lock"]
    assert fl["inside_friction_cone_fraction"] == [0.0] * len(p)
    assert np.allclose(fl["push_angle_deg"]["min"], beta.min(axis=1))


def test_jam_note_gives_the_push_angles_at_the_jam(synth_1r1t_dir) -> None:
    from sim.run import _lock_note
    from synth.mechanism_io import load_mechanism, pair_samples

    mech = load_mechanism(synth_1r1t_dir)
    ps = pair_samples(mech, 360)
    for angle in (0.0, 197.0, 359.8, 720.0 + 45.0):
        jam = {"driver_angle_deg": angle}
        note = _lock_note(mech, jam, 0.3)
        i = int(round(angle)) % 360
        want = [float(push_angle_deg("1R1T", s.p[i], s.n[i])) for s in ps]
        assert np.allclose(jam["push_angle_deg"], want)
        assert math.isclose(jam["friction_angle_deg"], friction_angle_deg(0.3))
        inside = [b < friction_angle_deg(0.3) for b in want]
        assert ("a friction lock" in note) == all(inside)
        assert ("inside the friction cone" in note) == any(inside)
        assert f"{want[0]:.1f}°" in note
    # with no friction no contact can lock; with a cone between the push angles some
    # can wedge; with a cone wider than all of them it is a lock
    lo, hi = min(want), max(want)
    assert hi - lo > 1.0
    jam = {"driver_angle_deg": 765.0}
    assert "inside the friction cone" not in _lock_note(mech, jam, 0.0)
    note = _lock_note(mech, jam, math.tan(math.radians(0.5 * (lo + hi))))
    assert "it can wedge" in note and "a friction lock" not in note
    assert "a friction lock" in _lock_note(mech, jam, math.tan(math.radians(hi + 1.0)))
