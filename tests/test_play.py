"""Play at a clearance (synth.play): exact on hand-made contact sets, and checked against
an independent linear programme."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import linprog

from synth.play import joint_normals, play_at, play_of_alive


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


def test_vectorized_play_matches_the_linear_programme_with_lost_contacts() -> None:
    # play_of_alive (the search's polish runs it on every combination it tries) against
    # an LP per sample, with random contacts lost; a set that does not positively span
    # the plane is unbounded (inf), which the LP confirms
    rng = np.random.default_rng(5)
    c = 0.2
    a = np.stack([rng.normal(size=(200, 6)), 10 * rng.normal(size=(200, 6))], axis=-1)
    alive = rng.random((200, 6)) < 0.7
    rot, slide = play_of_alive("1R1T", a, alive, c)
    bounded = 0
    for i in range(200):
        live = a[i][alive[i]]
        best, ok = [], True
        for u in ([0, 1], [0, -1], [1, 0], [-1, 0]):
            res = linprog(
                -np.array(u, float),
                A_ub=-live if len(live) else None,
                b_ub=np.full(len(live), c) if len(live) else None,
                bounds=[(-1e4, 1e4)] * 2,
            )
            best.append(-res.fun)
            ok &= -res.fun < 1e3  # the box, not a contact, stopped it: unbounded
        if ok:
            bounded += 1
            assert math.isclose(rot[i], max(best[:2]), rel_tol=1e-6, abs_tol=1e-9)
            assert math.isclose(slide[i], max(best[2:]), rel_tol=1e-6, abs_tol=1e-9)
            assert (rot[i], slide[i]) == pytest.approx(play_at("1R1T", live, c))
        else:
            assert rot[i] == math.inf and slide[i] == math.inf
            assert play_at("1R1T", live, c)[0] == math.inf
    assert 20 <= bounded <= 180  # both kinds were drawn
    # 1R: c / the smaller of the largest arm each way
    s = rng.normal(size=(50, 4)) * 5
    live = rng.random((50, 4)) < 0.8
    rot1, _ = play_of_alive("1R", s[..., None], live, c)
    for i in range(50):
        want = play_at("1R", s[i][live[i]][:, None], c)[0]
        assert rot1[i] == pytest.approx(want)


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

    from mpcmech.cli import main

    motion = str(Path(__file__).resolve().parents[1] / "examples" / "fig11_nonuniform_1r.yaml")
    for args, field in (
        (["--arm-min-mm", "-1"], "--arm-min-mm"),
        (["--gamma0-deg", "0"], "--gamma0-deg"),
        (["--radius-min-mm", "-2"], "--radius-min-mm"),
        (["--gamma0-deg", "90"], "--gamma0-deg"),
        (["--loop-length", "3,2"], "--loop-length"),
        (["--loop-length", "pi"], "--loop-length"),
        (["--arm-target-mm", "-3"], "--arm-target-mm"),
        (["--arm-target-mm", "12", "--arm-weight", "0"], "--arm-weight"),
        (["--band-height", "0"], "--band-height"),
        (["--polish-play"], "--polish-play"),  # needs --carve-aware
        (["--play-samples", "180"], "--play-samples"),  # needs --polish-play
        (["--carve-aware", "--polish-play", "--play-samples", "999"], "--play-samples"),
    ):
        with pytest.raises(SystemExit) as exc:
            main(["synth", motion, "-o", str(tmp_path / "x"), *args])
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and field in err[0]
        assert not (tmp_path / "x" / "mechanism.json").exists()
    # the arm is about the follower's axis: a 3R has none
    motion_3r = str(Path(motion).with_name("figure_eight_3r.yaml"))
    with pytest.raises(SystemExit) as exc:
        main(["synth", motion_3r, "-o", str(tmp_path / "x"), "--arm-target-mm", "12"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--arm-target-mm" in err[0] and "3R" in err[0]


def _random_1r1t_pools(
    rng: np.random.Generator, k: int, m: int, n: int
) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """k bands × m candidates of random 1R1T contacts over n samples: joint normals
    (m, n, 2), which survive the carve (m, n), and the unit normals for closure."""
    j_pools, a_pools = [], []
    for kk in range(k):
        # band kk pushes around the direction kk·90° of the (n_z, arm / 10 mm) plane;
        # each candidate its own length and wobble
        ang = (
            kk * np.pi / 2
            + rng.normal(scale=0.5, size=(m, 1))
            + 0.4 * np.sin(np.linspace(0, 2 * np.pi, n)[None] * rng.integers(1, 4, (m, 1)))
        )
        size = rng.uniform(0.3, 1.0, (m, 1))
        j_pools.append(np.stack([size * np.cos(ang), 10 * size * np.sin(ang)], -1))
        a_pools.append(rng.random((m, n)) < 0.97)
    g_pools = [jp / np.linalg.norm(jp, axis=-1, keepdims=True) for jp in j_pools]
    return j_pools, a_pools, g_pools


def _assert_no_single_band_change_is_better(score, best, m: int, after: float) -> None:
    """A coordinate-descent optimum: no candidate swapped into one band scores lower."""
    for kk in range(len(best)):
        for j in range(m):
            trial = best.copy()
            trial[kk] = j
            assert score(trial) >= after - 1e-9


class _OwnBandOnly:
    """The cross-band masks of a search at scoring samples idx; here no other band cuts."""

    def __init__(self, idx: np.ndarray) -> None:
        self.idx = idx

    def alive(self, combo, a_pools):
        return np.stack([a_pools[kk][combo[kk]][self.idx] for kk in range(len(combo))], axis=1)


def test_vectorized_3r_play_matches_linear_programmes_and_qhull() -> None:
    # play_of_alive for the 3R (the polish scores every combination with it): the largest
    # |ω| over P is at a vertex; an LP in 26 directions u gives a lower bound max u·ω that
    # is within 1/cos(the largest angle to the nearest u) of it, and the qhull vertices of
    # play_at give it exactly; unbounded sets are inf in all three
    rng = np.random.default_rng(9)
    c = 0.2
    a = rng.normal(size=(120, 8, 3)) * 12.0
    alive = rng.random((120, 8)) < 0.8
    rot, zero = play_of_alive("3R", a, alive, c)
    dirs = np.array([d for d in np.ndindex(3, 3, 3) if d != (1, 1, 1)], float) - 1.0
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    bounded = 0
    for i in range(120):
        live = a[i][alive[i]]
        want = play_at("3R", live, c)[0]
        if not np.isfinite(want):
            assert rot[i] == math.inf
            continue
        bounded += 1
        assert rot[i] == pytest.approx(want, rel=1e-9) and zero[i] == 0.0
        lp = max(
            -linprog(-u, A_ub=-live, b_ub=np.full(len(live), c), bounds=[(None, None)] * 3).fun
            for u in dirs
        )
        assert lp <= rot[i] * (1 + 1e-9) and rot[i] <= lp / math.cos(math.radians(35.3))
    assert 20 <= bounded <= 110  # both kinds were drawn


def test_play_polish_lowers_the_play_and_never_leaves_closure() -> None:
    # play_refine on pools of random 1R1T contacts (4 bands × 5 candidates, 40 samples,
    # some contacts lost): its result is in closure at every scoring sample, its score is
    # the worst play / target recomputed per sample with play_at, it is better than the
    # start, no single-band change of it is better (a coordinate-descent optimum), and
    # here it is the brute-force optimum over all 625 combinations
    from itertools import product

    from synth.closure import hull_signed_distance
    from synth.search import play_refine

    k, m, n, c = 4, 5, 40, 0.2
    targets = (math.radians(1.0), 0.5)
    j_pools, a_pools, g_pools = _random_1r1t_pools(np.random.default_rng(11), k, m, n)
    cross = _OwnBandOnly(np.arange(n))

    def score(combo) -> float:
        alive = cross.alive(combo, a_pools)
        a = np.stack([j_pools[kk][combo[kk]] for kk in range(k)], axis=1)  # (n, K, 2)
        per = []
        for i in range(n):
            live = a[i][alive[i]]
            unit = live / np.linalg.norm(live, axis=1, keepdims=True)
            if len(live) == 0 or hull_signed_distance(unit[None])[0] >= -0.02:
                return math.inf  # out of form closure (ε = 0.02) at this sample
            rot, tra = play_at("1R1T", live, c)
            per.append(max(rot / targets[0], tra / targets[1]))
        per = np.array(per)
        return float(per.max() + 0.01 * per.mean())

    combos = [np.array(cb) for cb in product(range(m), repeat=k)]
    scores = np.array([score(cb) for cb in combos])
    finite = np.isfinite(scores)
    assert 2 <= finite.sum() < len(combos)  # some combinations are out of closure
    start = combos[int(np.flatnonzero(finite)[np.argmax(scores[finite])])]  # the worst closed
    best, before, after = play_refine(
        "1R1T", start, g_pools, a_pools, j_pools, cross, 0.02, c, targets
    )
    assert before == pytest.approx(score(start)) and after == pytest.approx(score(best))
    assert after < before
    _assert_no_single_band_change_is_better(score, best, m, after)
    assert after == pytest.approx(scores[finite].min())


def test_play_polish_from_a_start_out_of_closure_never_loses_a_closed_sample() -> None:
    # a search that did not reach carved closure (the 3R's): from a start open at some
    # scoring samples, play_refine keeps every trial's open-sample count at most the
    # start's, closes samples where it can, and ends where no single-band change has fewer
    # open samples, or as many and less play over the closed ones
    from itertools import product

    from synth.closure import hull_signed_distance
    from synth.search import OPEN_PENALTY, play_refine, play_targets

    k, m, n, c = 4, 5, 40, 0.2
    targets = play_targets("1R1T")
    j_pools, a_pools, g_pools = _random_1r1t_pools(np.random.default_rng(11), k, m, n)
    cross = _OwnBandOnly(np.arange(n))

    def open_and_play(combo) -> tuple[int, float]:
        alive = cross.alive(combo, a_pools)
        a = np.stack([j_pools[kk][combo[kk]] for kk in range(k)], axis=1)
        per, n_open = [], 0
        for i in range(n):
            live = a[i][alive[i]]
            unit = live / np.maximum(np.linalg.norm(live, axis=1, keepdims=True), 1e-12)
            if len(live) == 0 or hull_signed_distance(unit[None])[0] >= -0.02:
                n_open += 1
                continue
            rot, tra = play_at("1R1T", live, c)
            per.append(max(rot / targets[0], tra / targets[1]))
        play = max(per) + 0.01 * np.mean(per) if per else math.inf
        return n_open, play

    combos = [np.array(cb) for cb in product(range(m), repeat=k)]
    stats = [open_and_play(cb) for cb in combos]
    partly = [i for i, (o, p) in enumerate(stats) if 0 < o < n and math.isfinite(p)]
    assert len(partly) > 10
    start = combos[max(partly, key=lambda i: stats[i])]  # the most open samples, most play
    best, before, after = play_refine(
        "1R1T", start, g_pools, a_pools, j_pools, cross, 0.02, c, targets
    )
    o0, p0 = open_and_play(start)
    o1, p1 = open_and_play(best)
    assert before == pytest.approx(OPEN_PENALTY * o0 + p0)
    assert after == pytest.approx(OPEN_PENALTY * o1 + p1)
    assert o1 < o0  # it closed samples
    for kk in range(k):
        for j in range(m):
            trial = best.copy()
            trial[kk] = j
            ot, pt = open_and_play(trial)
            assert ot > o1 or (ot == o1 and pt >= p1 - 1e-9)


def test_play_polish_on_3r_pools_lowers_the_play_within_closure() -> None:
    # the 3R's polish (its play a 3-D polytope): 5 bands × 5 candidates pushing the ball
    # about the axes of a tetrahedron and one more, 30 samples; from the worst combination
    # in closure it ends in closure, with less play, where no single-band change is better
    from itertools import product

    from synth.closure import hull_signed_distance
    from synth.search import play_refine, play_targets

    rng = np.random.default_rng(4)
    k, m, n, c = 5, 5, 30, 0.2
    axes = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1], [1, 0, 0]], float)
    t = np.linspace(0, 2 * np.pi, n)[None, :, None]
    j_pools, a_pools = [], []
    for kk in range(k):
        d = axes[kk] / np.linalg.norm(axes[kk]) + rng.normal(scale=0.35, size=(m, 1, 3))
        d = d + 0.3 * np.sin(t * rng.integers(1, 4, (m, 1, 1)) + rng.uniform(0, 6, (m, 1, 3)))
        j_pools.append(d * rng.uniform(6.0, 20.0, (m, 1, 1)))  # arms in mm
        a_pools.append(rng.random((m, n)) < 0.97)
    g_pools = [jp / np.linalg.norm(jp, axis=-1, keepdims=True) for jp in j_pools]
    cross = _OwnBandOnly(np.arange(n))
    targets = play_targets("3R")

    def score(combo) -> float:
        alive = cross.alive(combo, a_pools)
        a = np.stack([j_pools[kk][combo[kk]] for kk in range(k)], axis=1)  # (n, K, 3)
        per = []
        for i in range(n):
            live = a[i][alive[i]]
            unit = live / np.linalg.norm(live, axis=1, keepdims=True)
            if len(live) < 4 or hull_signed_distance(unit[None])[0] >= -0.02:
                return math.inf
            per.append(play_at("3R", live, c)[0] / targets[0])
        per = np.array(per)
        return float(per.max() + 0.01 * per.mean())

    scores = np.array([score(np.array(cb)) for cb in product(range(m), repeat=k)])
    finite = np.flatnonzero(np.isfinite(scores))
    assert 2 <= len(finite) < len(scores)
    start = np.array(list(product(range(m), repeat=k))[finite[np.argmax(scores[finite])]])
    best, before, after = play_refine(
        "3R", start, g_pools, a_pools, j_pools, cross, 0.02, c, targets
    )
    assert before == pytest.approx(score(start)) and after == pytest.approx(score(best))
    assert after < before
    _assert_no_single_band_change_is_better(score, best, m, after)


def test_play_polish_scores_the_samples_where_its_result_left_closure() -> None:
    # polish_play on random 1R1T pools (4 bands × 5 candidates, N = 60) scored at 8
    # samples: the first descent's result leaves closure between them; the polish then adds
    # the samples where it does and starts again. Seed 7: that second try is in closure at
    # all N and kept; seed 0: no try is, and the start comes back unchanged.
    from dataclasses import replace

    from synth.search import SearchSettings, even_samples, play_refine, play_targets, polish_play
    from synth.undercut import closure_of_alive

    n, k, m, eps = 60, 4, 5, 0.02
    full = _OwnBandOnly(np.arange(n))
    settings = replace(SearchSettings(), samples=n, play_samples=8)
    sub = _OwnBandOnly(even_samples(n, 8))
    for seed, expect_kept in ((7, True), (0, False)):
        j_pools, a_pools, g_pools = _random_1r1t_pools(np.random.default_rng(seed), k, m, n)

        def measure(c, g_pools=g_pools, a_pools=a_pools):
            g = np.stack([g_pools[kk][c[kk]] for kk in range(k)], axis=1)
            alive = full.alive(c, a_pools)
            dist = closure_of_alive(g, np.ones_like(alive))
            carved = closure_of_alive(g, alive)
            return (
                None,
                dist,
                float((dist < -eps).mean()),
                float(dist.max()),
                {"alive": alive.T.tolist()},
                (float((carved < -eps).mean()), -float(carved.max())),
            )

        def closed(mm) -> bool:
            return mm[2] == 1.0 and mm[3] <= -eps and mm[5] >= (1.0, eps)

        pick = np.random.default_rng(seed + 1000)
        start = next(
            c for c in (pick.integers(m, size=k) for _ in range(300)) if closed(measure(c))
        )
        first, _, _ = play_refine(
            "1R1T", start, g_pools, a_pools, j_pools, sub, eps, 0.2, play_targets("1R1T")
        )
        assert not np.array_equal(first, start) and not closed(measure(first))

        built: list[int] = []

        def make_cross(idx, built=built):
            built.append(len(idx))
            return _OwnBandOnly(idx)

        combo, m3, info = polish_play(
            "1R1T", start, g_pools, a_pools, j_pools, make_cross, sub, measure, settings
        )
        assert built and built[0] > 8  # scored again with the samples it had missed
        assert info["kept"] is expect_kept and info["samples"] > 8
        if expect_kept:
            assert closed(m3) and closed(measure(combo)) and not np.array_equal(combo, start)
            assert info["after"] < info["before"]
        else:
            assert m3 is None and np.array_equal(combo, start)


def test_arm_target_lengthens_the_arms_of_real_solves() -> None:
    # the energy term of `--arm-target-mm`: the same seeds solved with and without it on
    # fig11 (carve-aware loops at 10 mm/unit, γ0 25°); with it every solve is feasible
    # and the median signed torque arm over the period grows (measured 2026-12-23: about
    # 1.5-3 mm without, 6-8 mm with a 12 mm target at weight 20)
    from dataclasses import replace
    from pathlib import Path

    from synth.candidates import arm_shortfall, solve_candidate
    from synth.motion import load_motion
    from synth.search import SearchSettings, _kinematics, carve_aware_settings

    root = Path(__file__).resolve().parents[1]
    motion = load_motion(root / "examples" / "fig11_nonuniform_1r.yaml")
    s = carve_aware_settings(SearchSettings(unit_mm=10.0))
    base = replace(
        s.candidate, unit_mm=10.0, length_min=np.pi, length_max=4 * np.pi, gamma0=np.radians(25)
    )
    kin = _kinematics(motion, 6.0, base.n_opt_samples, 10.0)

    def median_arm(cs, seed: int, want: tuple[int, int]) -> float | None:
        """The solve's median signed arm (mm), None where it ended infeasible."""
        c = solve_candidate(kin, "1R", (-1.2, 1.2), cs, np.random.default_rng(seed), want=want)
        if not c.feasible:
            return None
        geo = kin.geometry(c.x, c.spec)
        tau = (geo.p[0, :, 0] * geo.n[0, :, 1] - geo.p[0, :, 1] * geo.n[0, :, 0]) * 10.0
        short = arm_shortfall(geo, c.spec.torque_sign, 1.2)[0]
        reached = c.spec.torque_sign * tau >= 12.0
        # the term is zero exactly where every sample reaches the target
        assert (short == 0.0) == bool(reached.all())
        return float(np.median(c.spec.torque_sign * tau))

    pulled = replace(base, arm_target_mm=12.0, arm_weight=20.0)
    compared = 0
    for seed in (1, 2, 3):
        for want in ((-1, 0), (1, 0)):
            without, with_target = median_arm(base, seed, want), median_arm(pulled, seed, want)
            # the term costs no feasibility
            assert with_target is not None, (seed, want)
            # the plain solve's own feasibility is SLSQP's luck: on the 2026-12-24 machine
            # seed 1 (−1, 0) ran out of evaluations 1.7e-6 outside its constraints (it was
            # feasible on the one before); compare where both are
            if without is not None:
                compared += 1
                assert with_target > without + 2.0, (seed, want, without, with_target)
    assert compared >= 4
