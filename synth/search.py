"""The search for K conjugate curve pairs in dynamic form closure (paper §5.2.3).

For d_x from small to large and, at each d_x, K = N+1, N+2, …:

1. *Candidate pools*: per band, solve Eq. 24 (+ C_closure, z-band, E_vary) from many
   random seeds (`synth.candidates`). The solves are independent, so they run in a
   process pool. For 1R and 1R1T the whole problem is invariant under a shift along
   the joint axis (the motion is a rotation about z and a translation along z), so one
   pool solved in a reference band serves every band, shifted.
2. *Combination*: choose one candidate per band so that dist(t) < −ε for all samples.
   Exhaustive when the pools are small, otherwise a genetic algorithm (tournament
   selection, uniform crossover, per-band mutation, elitism) polished by coordinate
   descent, with score E_maxDist + ½(1 − E_valiTime) on a subsample of t and a final
   check at all N samples.
3. *Carve awareness* (opt-in, `carve_aware_settings`): the printed driver is carved by
   the follower's motion, and a designed contact that a ridge sweeps through at another
   time is carved away (`synth.undercut`), and so is one that the band's plate (the
   slab that fills the ridge loop) sweeps through. The combination score counts only
   the contacts a candidate's own ridge and plate leave; if the chosen combination's
   carved closure misses the targets, an iterated local search re-chooses band by band
   with the other bands' ridges and plates too. A result meets the targets only if the
   contacts the carve leaves keep the follower in form closure.

The first (d_x, K) that meets the targets is the result: the most compact driver
distance first, then the fewest pairs at that distance.

Determinism: every solve's random stream is derived from (seed, d_x, band, index) (and,
carve-aware, each combination step's from (seed, d_x, K)), and results are ordered by
index, so a run is reproducible for any worker count.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field, replace

import numpy as np

from synth.candidates import Candidate, CandidateSettings, assess, solve_candidate
from synth.closure import EPSILON, closure_metrics, hull_signed_distance, projected_normals
from synth.conjugate import PairKinematics
from synth.mechanism_io import PairSamples, driver_poses_about, samples_of
from synth.motion import Motion
from synth.play import (
    ORIENTATION_LIMIT_DEG,
    TRANSLATION_LIMIT_MM,
    joint_normals,
    play_of_alive,
)
from synth.reach import contact_reach, reach_closure
from synth.undercut import (
    CLEARANCE_MM,
    RIDGE_ACROSS_MM,
    RIDGE_ALONG_MM,
    TOLERANCE_MM,
    Plate,
    band_plate,
    carved_closure_of,
    closure_of_alive,
    crests_buried,
    depth_in_ridge,
    own_band_alive,
    pose_substeps,
    poses_apply,
    probe,
    refine_poses,
    ring_web,
)

Progress = Callable[[str], None]


@dataclass(frozen=True)
class SearchSettings:
    """Budgets and ranges of the search. Lengths in paper units (× unit_mm = mm)."""

    samples: int = 360
    epsilon: float = EPSILON
    k_max: int | None = None  # default N + 4
    # smallest K tried (default N + 1). Each K's pools are the same whatever K started
    # (they depend on d_x only) and the carve-aware search draws a stream per (d_x, K),
    # so a carve-aware run from k_min gives the full run's result at every K it tries.
    k_min: int | None = None
    dx_values: tuple[float, ...] = (5.0, 6.0, 7.0, 8.0, 9.0)
    band_height: float | None = None  # default per class
    band_gap: float | None = None  # default per class
    pool_size: int | None = None  # accepted candidates wanted per band (default per class)
    max_attempts: int = 24  # solves per band at most
    probe_attempts: int = 12  # after this many solves, < 2 candidates ends the band
    ga_population: int = 64
    ga_generations: int = 40
    ga_samples: int = 90
    seed: int = 0
    workers: int = 0  # 0: all cores
    unit_mm: float = 5.0
    candidate: CandidateSettings = field(default_factory=CandidateSettings)
    # Carve-aware search (see carve_aware_settings): the combination search scores the
    # closure of the contacts the carve leaves, and a mechanism meets the targets only if
    # those alone keep it in form closure.
    carve_aware: bool = False
    # carve-aware pools: drop a candidate whose ridge buries more of its own crest than
    # this fraction of the period (1.0: keep all; the combination counts the buried
    # contacts lost either way). Measured 2026-12-22 on rocker_slide at 10 mm/unit: of 16
    # feasible candidates with loops of π/2-π units 0-40 % buried, of π-2π 0-19 %.
    max_crest_buried: float = 1.0
    # carve-aware: once a combination is in carved closure, re-choose band by band for the
    # least play at the clearance (`play_refine`), relative to the physics check's targets
    # (`play_targets`: rad, mm; None: the class's, 1° (3R 2°) and the 1R1T's 0.5 mm). Off
    # by default: it changes which pairs are chosen.
    polish_play: bool = False
    play_targets: tuple[float, float] | None = None
    # samples the polish scores (evenly spaced of N; at most N): the combination search's
    # ga_samples miss short peaks of the play (measured on rocker_slide: the worst
    # translation sample fell between two of 90)
    play_samples: int = 90
    # carve-aware: a contact counts only if its band material can be joined to the hub
    # through the space the follower's sweep leaves (synth/reach.py): per candidate with its
    # own band's sweep in the pools, with every band's in the measured result. Off by
    # default: it changes which pairs are chosen (and costs about 1 s per candidate at
    # 15 mm/unit).
    reach_aware: bool = False


def carve_aware_settings(settings: SearchSettings) -> SearchSettings:
    """The carve-aware profile (`mpcmech synth --carve-aware`).

    A designed driver contact that a follower ridge sweeps through at another time is
    carved away (synth/undercut.py). With the paper's loop lengths our c2 loops crumple
    into hairpins whose other branch does that; loops a quarter as long (L in [π/2, π])
    and pools of 16–20 candidates let the search find combinations whose carved closure
    holds: measured 2026-12-15, 1R1T K = 6 at d_x = 30 mm, carved E_valiTime 1.000
    (paper defaults: 0.353); 1R K = 2 with no contact lost. Not the default because the
    short 1R1T loops come out about 1 mm wide, narrower than the printed ridge, and the
    printed parts then fail their checks (README, "Status and known limits").
    """
    return replace(
        settings,
        carve_aware=True,
        max_attempts=max(settings.max_attempts, 40),
        candidate=replace(settings.candidate, length_min=0.5 * math.pi, length_max=1.0 * math.pi),
    )


@dataclass
class PairSolution:
    """One chosen pair in its band, measured at all samples."""

    candidate: Candidate
    band: tuple[float, float]


@dataclass
class SearchResult:
    """Outcome of the search; `pairs` is empty only if no candidate was found."""

    ok: bool
    cls: str
    K: int
    d_x: float  # paper units
    pairs: list[PairSolution]
    dist: np.ndarray
    e_vali_time: float
    e_max_dist: float
    max_abs_n_dot_t1: float
    seconds: float
    reason: str = ""
    log: list[dict] = field(default_factory=list)
    # metrics.carved of the chosen pairs (synth/undercut.py), when the search measured it.
    carved: dict | None = None


def default_band_height(cls: str) -> float:
    # 1R/1R1T bands need vertical room: with parallel axes the normal pushes only
    # through the contact's vertical motion (DESIGN.md notes), so their bands are tall.
    # 3R bands are thin and close to the pivot plane: off that plane a conjugate normal
    # ⊥ p (Eq. 30) needs the contact to stay near the line of centres, and the
    # candidate success rate drops from ~90% at |z| ≤ 0.8 to ~0 at |z| ≥ 1.5 units.
    return {"1R": 2.4, "1R1T": 2.4, "3R": 0.45}[cls]


def default_pool_size(cls: str, carve_aware: bool = False) -> int:
    # A 1R follower is in form closure (dist = −1) as soon as bands of both torque signs
    # are present, so its pool only needs a few of each to choose the smoothest; 1R1T and
    # 3R closure depends on the combination and needs diverse pools.
    # The carve-aware search needs more: it picks, per band, candidates whose contacts
    # the carve leaves where the other bands' contacts are lost.
    if carve_aware:
        return {"1R": 16, "1R1T": 20, "3R": 20}[cls]
    return {"1R": 4, "1R1T": 8, "3R": 10}[cls]


def default_band_gap(cls: str) -> float:
    return {"1R": 0.4, "1R1T": 0.4, "3R": 0.15}[cls]


def band_layout(
    k: int, height: float, gap: float, ordered: bool = True
) -> list[tuple[float, float]]:
    """K disjoint equal-length z-bands (Eq. 31), sorted by z (else nearest z = 0 first).

    The bands are the K slots nearest z = 0 of a fixed grid (centres 0, +pitch, −pitch,
    +2·pitch, …), so the bands of K are among those of K + 1 and their candidate pools
    are reused when the search increases K.
    """
    pitch = height + gap
    centres = [0.0]
    j = 1
    while len(centres) < k:
        centres.append(j * pitch)
        if len(centres) < k:
            centres.append(-j * pitch)
        j += 1
    if ordered:
        centres = sorted(centres)
    return [(c - 0.5 * height, c + 0.5 * height) for c in centres]


# --- worker side -------------------------------------------------------------------
# A process-pool worker builds the kinematics once per (d_x) and keeps it for all the
# solves it is sent; this cache is per process and keyed by everything it depends on.
_WORKER_CACHE: dict[tuple, PairKinematics] = {}


def _kinematics(motion: Motion, d_x: float, n: int, unit_mm: float) -> PairKinematics:
    key = (id(motion), motion.name, d_x, n, unit_mm)
    kin = _WORKER_CACHE.get(key)
    if kin is None:
        if len(_WORKER_CACHE) > 8:
            _WORKER_CACHE.clear()
        kin = PairKinematics(motion.sample(np.arange(n) / n), d_x, n, unit_mm)
        _WORKER_CACHE[key] = kin
    return kin


# Push types a pool asks for in turn, (torque sign, axial sign): form closure of a
# 1R or 1R1T follower needs bands of both torque signs.
WANTED_TYPES: dict[str, list[tuple[int, int] | None]] = {
    "1R": [(1, 0), (-1, 0)],
    # 1R1T: asking for all four (torque, axial) quadrants cut the solve success rate
    # from ~50% to ~20% (measured); asking for the torque sign only keeps it.
    "1R1T": [(1, 0), (-1, 0)],
    "3R": [None],
}


def _solve_task(args: tuple) -> Candidate:
    motion, d_x, band, settings, seed_seq, avoid, n_final, want = args
    kin = _kinematics(motion, d_x, settings.n_opt_samples, settings.unit_mm)
    rng = np.random.default_rng(seed_seq)
    cand = solve_candidate(kin, motion.cls, band, settings, rng, avoid=avoid, want=want)
    kin_f = _kinematics(motion, d_x, n_final, settings.unit_mm)
    return assess(kin_f, cand.x, cand.spec, motion.cls, settings, cand.status, cand.seed_kind)


def _shift(c: Candidate, dz: float) -> Candidate:
    x = c.x.copy()
    x[2:24:3] += dz
    spec = replace(c.spec, band=(c.spec.band[0] + dz, c.spec.band[1] + dz))
    return replace(c, x=x, spec=spec)


class _Pools:
    """Generates candidate pools with a shared executor."""

    def __init__(
        self,
        motion: Motion,
        settings: SearchSettings,
        executor: ProcessPoolExecutor | None,
        progress: Progress,
    ) -> None:
        self.motion = motion
        self.s = settings
        self.ex = executor
        self.progress = progress
        self.cache: dict[tuple, list[Candidate]] = {}

    def _map(self, tasks: list[tuple]) -> list[Candidate]:
        if self.ex is None:
            return [_solve_task(t) for t in tasks]
        return list(self.ex.map(_solve_task, tasks))

    def pool(self, d_x: float, band: tuple[float, float], band_key: int) -> list[Candidate]:
        key = (d_x, band)
        if key in self.cache:
            return self.cache[key]
        s = self.s
        cs = replace(s.candidate, unit_mm=s.unit_mm)
        accepted: list[Candidate] = []
        attempts = 0
        # A fixed wave size: E_vary avoids the candidates of earlier waves, so the wave
        # composition must not depend on the worker count (reproducible results).
        wave = 4
        while attempts < s.max_attempts and not self._enough(accepted):
            if attempts >= s.probe_attempts and len(accepted) < 2:
                # This band hardly admits conjugate pairs at this d_x: give up early
                # and let the search move on rather than spend the whole budget here.
                break
            n = min(wave, s.max_attempts - attempts)
            avoid = [c.x for c in accepted]
            tasks = []
            for j in range(attempts, attempts + n):
                seq = np.random.SeedSequence([s.seed, int(round(d_x * 1000)), band_key, j])
                types = WANTED_TYPES[self.motion.cls]
                tasks.append(
                    (self.motion, d_x, band, cs, seq, avoid, s.samples, types[j % len(types)])
                )
            results = self._map(tasks)
            attempts += n
            ok = [c for c in results if c.feasible]
            if s.carve_aware and s.max_crest_buried < 1.0:
                # a loop that runs back beside itself closer than its ridge reaches
                # buries its own crest (synth.undercut.crest_cover_depth): the
                # combination scores those contacts lost; a loop buried over more than
                # `max_crest_buried` of the period only takes a pool slot
                kin = _kinematics(self.motion, d_x, s.samples, s.unit_mm)
                ok = [
                    c for c in ok if _crest_buried(kin, c, s.unit_mm).mean() <= s.max_crest_buried
                ]
            accepted.extend(ok)
            self.progress(
                f"d_x={d_x * s.unit_mm:.1f} mm band {band_key}: {len(accepted)} candidates "
                f"from {attempts} solves"
            )
        self.cache[key] = accepted
        return accepted

    def _enough(self, accepted: list[Candidate]) -> bool:
        types = WANTED_TYPES[self.motion.cls]
        size = self.s.pool_size or default_pool_size(self.motion.cls, self.s.carve_aware)
        if len(accepted) < size:
            return False
        if types == [None]:
            return True
        need = max(1, size // (2 * len(types)))
        for want in types:
            n = sum(
                c.spec.torque_sign == want[0] and (not want[1] or c.spec.axial_sign == want[1])
                for c in accepted
            )
            if n < need:
                return False
        return True


def _projected(motion: Motion, kin: PairKinematics, c: Candidate, unit_mm: float) -> np.ndarray:
    geo = kin.geometry(c.x, c.spec)
    return projected_normals(motion.cls, geo.p[0] * unit_mm, geo.n[0])


def _samples(kin: PairKinematics, c: Candidate, unit_mm: float) -> PairSamples:
    """One candidate sampled like `mechanism_io.pair_samples` (mm)."""
    return samples_of(
        kin, c.x, c.spec, unit_mm, (c.spec.band[0] * unit_mm, c.spec.band[1] * unit_mm)
    )


def driver_to_follower(kin: PairKinematics, unit_mm: float) -> np.ndarray:
    """(N,4,4) driver frame → follower frame at the samples: M2⁻¹ D, mm."""
    d = driver_poses_about((kin.d_x * unit_mm, 0.0, 0.0), kin.t)
    return np.linalg.inv(kin.motion.poses()) @ d


def _crest_buried(kin: PairKinematics, c: Candidate, unit_mm: float) -> np.ndarray:
    """(N,) which crest samples of the candidate its own printed ridge buries."""
    return crests_buried([_samples(kin, c, unit_mm)])[0]


def _alive(
    kin: PairKinematics,
    c: Candidate,
    unit_mm: float,
    g: np.ndarray,
    ring: bool,
    reach: bool = False,
) -> np.ndarray:
    """(N,) which of the candidate's designed driver contacts its own ridge and plate leave
    (`ring`: ring-web plates, `synth.undercut.ring_web`); `reach`: and whose band
    material its own band's sweep does not close in (`synth.reach`)."""
    ps = _samples(kin, c, unit_mm)
    alive = own_band_alive(ps.c1, ps.n1, ps.c2, ps.n2, ps.t2, g, ring=ring)
    if reach:
        alive &= contact_reach([ps], g, ring).reached[0]
    return alive


def _combo_dist(
    g_pools: list[np.ndarray],
    combos: np.ndarray,
    idx: np.ndarray | None,
    a_pools: list[np.ndarray] | None = None,
) -> np.ndarray:
    """dist(t) for combos (C, K) of pool indices; g_pools[k]: (M_k, N, D); a_pools[k]:
    (M_k, N) bool, the contacts the carve leaves (None: all designed contacts)."""
    parts, alive = [], []
    for k, gp in enumerate(g_pools):
        sel = gp[combos[:, k]]
        if idx is not None:
            sel = sel[:, idx]
        parts.append(sel)
        if a_pools is not None:
            a = a_pools[k][combos[:, k]]
            alive.append(a[:, idx] if idx is not None else a)
    g = np.stack(parts, axis=2)  # (C, N, K, D)
    if a_pools is not None:
        return closure_of_alive(g, np.stack(alive, axis=2))
    return hull_signed_distance(g, exact_outside=False)


def _score(dist: np.ndarray, eps: float) -> np.ndarray:
    return dist.max(axis=1) + 0.5 * (1.0 - np.mean(dist < -eps, axis=1))


def combination_search(
    g_pools: list[np.ndarray],
    energies: list[np.ndarray],
    settings: SearchSettings,
    rng: np.random.Generator,
    a_pools: list[np.ndarray] | None = None,
) -> tuple[np.ndarray, float]:
    """Best combination (K,) of pool indices and its subsampled score (with a_pools: the
    closure of the contacts the carve leaves)."""
    sizes = np.array([len(g) for g in g_pools])
    n = g_pools[0].shape[1]
    idx = even_samples(n, settings.ga_samples) if n > settings.ga_samples else None
    eps = settings.epsilon
    total = int(np.prod(sizes.astype(float)))

    # Energy tiebreak: among equally good closures prefer smoother, better-conjugate pairs.
    def tiebreak(c: np.ndarray) -> np.ndarray:
        return 1e-4 * sum(energies[k][c[:, k]] for k in range(len(g_pools)))

    if total <= 4096:
        grids = np.meshgrid(*[np.arange(m) for m in sizes], indexing="ij")
        combos = np.stack([g.reshape(-1) for g in grids], axis=1)
        best_s, best_c = np.inf, combos[0]
        for i in range(0, len(combos), 512):
            c = combos[i : i + 512]
            sc = _score(_combo_dist(g_pools, c, idx, a_pools), eps) + tiebreak(c)
            j = int(np.argmin(sc))
            if sc[j] < best_s:
                best_s, best_c = float(sc[j]), c[j]
        return best_c, best_s

    k = len(g_pools)
    # Larger K: a much larger space; scale the budget with it.
    pop_n = settings.ga_population * max(1, k - 3)
    pop = np.stack([rng.integers(0, m, pop_n) for m in sizes], axis=1)
    seen: dict[bytes, float] = {}

    def evaluate(c: np.ndarray) -> np.ndarray:
        out = np.empty(len(c))
        todo = []
        for i, ci in enumerate(c):
            key = ci.tobytes()
            if key in seen:
                out[i] = seen[key]
            else:
                todo.append(i)
        if todo:
            sc = _score(_combo_dist(g_pools, c[todo], idx, a_pools), eps) + tiebreak(c[todo])
            for i, v in zip(todo, sc, strict=True):
                out[i] = v
                seen[c[i].tobytes()] = float(v)
        return out

    fit = evaluate(pop)
    stall, best = 0, float(fit.min())
    for _ in range(settings.ga_generations):
        order = np.argsort(fit)
        elite = pop[order[:4]]
        # Tournament selection of parents.
        a = rng.integers(0, len(pop), (len(pop), 2))
        b = rng.integers(0, len(pop), (len(pop), 2))
        pa = np.where(fit[a[:, 0]] < fit[a[:, 1]], a[:, 0], a[:, 1])
        pb = np.where(fit[b[:, 0]] < fit[b[:, 1]], b[:, 0], b[:, 1])
        mask = rng.random((len(pop), k)) < 0.5
        child = np.where(mask, pop[pa], pop[pb])
        mut = rng.random((len(pop), k)) < 1.0 / k
        child = np.where(mut, rng.integers(0, 1 << 30, (len(pop), k)) % sizes, child)
        child[:4] = elite
        pop = child
        fit = evaluate(pop)
        if fit.min() < best - 1e-6:
            best, stall = float(fit.min()), 0
        else:
            stall += 1
            if stall >= 10:
                break
    # Coordinate descent from the best: try every candidate in each band in turn.
    i = int(np.argmin(fit))
    return coordinate_descent(pop[i].copy(), float(fit[i]), sizes, evaluate)


def even_samples(n: int, m: int) -> np.ndarray:
    """m sample indices evenly spaced over a period of n samples (m ≤ n)."""
    return np.linspace(0, n, m, endpoint=False).astype(int)


def coordinate_descent(
    cur: np.ndarray,
    cur_s: float,
    sizes: Sequence[int],
    evaluate: Callable[[np.ndarray], np.ndarray],
    max_sweeps: int | None = None,
) -> tuple[np.ndarray, float]:
    """Re-choose one band at a time (all its candidates, the others fixed, in one batch)
    while the score improves; at most max_sweeps sweeps over the bands (None: no limit)."""
    sweeps = 0
    improved = True
    while improved and (max_sweeps is None or sweeps < max_sweeps):
        improved = False
        sweeps += 1
        for kk in range(len(sizes)):
            trial = np.repeat(cur[None], sizes[kk], axis=0)
            trial[:, kk] = np.arange(sizes[kk])
            sc = evaluate(trial)
            j = int(np.argmin(sc))
            if sc[j] < cur_s - 1e-9:
                cur, cur_s, improved = trial[j].copy(), float(sc[j]), True
    return cur, cur_s


class _CrossCarve:
    """Which contacts of one candidate another candidate's ridge or plate sweeps through.

    mask(a, b): (n_j,) bool over the scoring samples j, True where no pose of the period
    puts contact c1_j of candidate a inside the ridge or plate of candidate b (a ≠ b:
    other bands; a's own band is in the search's own-band masks). Computed on demand and
    cached, as a combination search touches few of the M² band-pair products.
    """

    def __init__(
        self,
        samples: list[list[PairSamples]],
        g_df: np.ndarray,
        idx: np.ndarray,
        tol_mm: float = TOLERANCE_MM,
        ring: bool = True,
    ) -> None:
        self.samples, self.idx, self.tol, self.ring = samples, idx, tol_mm, ring
        # poses close enough that no probe steps over a plate between two (undercut.py)
        every = np.concatenate([probe(ps.c1[idx], ps.n1[idx]) for band in samples for ps in band])
        g_df = refine_poses(g_df, pose_substeps(g_df, every))
        self.g = g_df
        self.cache: dict[tuple[int, int, int, int], np.ndarray] = {}
        self.plates: dict[tuple[int, int], Plate] = {}
        # cheap rejection: a point inside the section ellipse of crest sample m is within
        # √((2a)² + b²) of c2_m, so within that of the crest's bounding sphere
        c = CLEARANCE_MM
        reach = float(np.hypot(2.0 * RIDGE_ALONG_MM + c, RIDGE_ACROSS_MM + c)) + 1e-3
        self.sphere = [
            [
                (
                    ps.c2.mean(axis=0),
                    float(np.linalg.norm(ps.c2 - ps.c2.mean(axis=0), axis=1).max()) + reach,
                )
                for ps in band
            ]
            for band in samples
        ]
        self.z: dict[tuple[int, int], np.ndarray] = {}
        self.zz: dict[tuple[int, int], np.ndarray] = {}

    def _z(self, k: int, m: int) -> np.ndarray:
        # (N_τ, n_j, 3): the scoring contacts of (k, m) in the follower frame at every τ
        key = (k, m)
        if key not in self.z:
            ps = self.samples[k][m]
            c1 = probe(ps.c1[self.idx], ps.n1[self.idx])
            z = poses_apply(self.g, c1)
            self.z[key] = z
            self.zz[key] = np.sum(z * z, axis=-1)
        return self.z[key]

    def _near(self, k: int, m: int, centre: np.ndarray, radius: float) -> np.ndarray:
        # (N_τ, n_j): |z − centre| ≤ radius as |z|² − 2 z·centre + |centre|² ≤ radius²,
        # with |z|² cached: a matrix-vector product per test, where the norm of z − centre
        # took 40 of the carve-aware 1R1T search's 230 s
        z = self._z(k, m)
        return self.zz[(k, m)] - 2.0 * (z @ centre) <= radius * radius - float(centre @ centre)

    def _plate(self, k: int, m: int) -> Plate:
        if (k, m) not in self.plates:
            self.plates[(k, m)] = band_plate(self.samples[k][m], grow=CLEARANCE_MM, ring=self.ring)
        return self.plates[(k, m)]

    def mask(self, k: int, m: int, k2: int, m2: int) -> np.ndarray:
        key = (k, m, k2, m2)
        out = self.cache.get(key)
        if out is None:
            z = self._z(k, m)
            depth = np.full(z.shape[:-1], -np.inf)
            centre, radius = self.sphere[k2][m2]
            near = self._near(k, m, centre, radius)  # (N_τ, n_j)
            if near.any():
                depth[near] = depth_in_ridge(
                    z[near], self.samples[k2][m2], RIDGE_ALONG_MM, RIDGE_ACROSS_MM, CLEARANCE_MM
                )
            plate = self._plate(k2, m2)
            near = self._near(k, m, np.asarray(plate.outline.core, float), plate.radius)
            if near.any():
                depth[near] = np.maximum(depth[near], plate.depth(z[near]))
            out = depth.max(axis=0) <= self.tol
            self.cache[key] = out
        return out

    def alive(self, combo: np.ndarray, a_pools: list[np.ndarray]) -> np.ndarray:
        """(n_j, K): the contacts of `combo` that its own band (a_pools, all N samples)
        and every other band's ridge and plate leave, at the scoring samples."""
        k = len(combo)
        cols = []
        for kk in range(k):
            a = a_pools[kk][combo[kk]][self.idx].copy()
            for k2 in range(k):
                if k2 != kk:
                    a &= self.mask(kk, int(combo[kk]), k2, int(combo[k2]))
            cols.append(a)
        return np.stack(cols, axis=1)


def carve_refine(
    combo: np.ndarray,
    g_pools: list[np.ndarray],
    a_pools: list[np.ndarray],
    cross: _CrossCarve,
    eps: float,
    rng: np.random.Generator,
    max_sweeps: int = 6,
    kicks: int = 24,
) -> tuple[np.ndarray, float]:
    """Coordinate descent on the closure of the contacts that survive every band.

    The combination search scores each candidate's own-band losses only (its masks are
    per candidate). Ridges and plates of other bands also sweep through contacts where
    the bands are close (3R: bands 0.75 mm apart), so this pass re-chooses one band at a
    time with the cross-band losses of the current choice of the others."""
    idx = cross.idx
    k = len(g_pools)
    sizes = [len(g) for g in g_pools]

    def scores(cs: np.ndarray) -> np.ndarray:  # combos (C, K) → (C,)
        g = np.stack([g_pools[kk][cs[:, kk]][:, idx] for kk in range(k)], axis=2)
        alive = np.stack([cross.alive(c, a_pools) for c in cs])  # (C, n_j, K)
        return _score(closure_of_alive(g, alive), eps)

    def descend(cur: np.ndarray) -> tuple[np.ndarray, float]:
        return coordinate_descent(cur, float(scores(cur[None])[0]), sizes, scores, max_sweeps)

    # Iterated local search: the descent stops in local optima (one band's best choice
    # depends on its neighbours'), so kick two bands at random and descend again.
    cur, cur_s = descend(combo.copy())
    for _ in range(kicks):
        if cur_s <= -eps - 1e-3:
            break
        trial = cur.copy()
        for kk in rng.choice(k, size=min(2, k), replace=False):
            trial[kk] = rng.integers(sizes[kk])
        t, t_s = descend(trial)
        if t_s < cur_s - 1e-9:
            cur, cur_s = t, t_s
    return cur, cur_s


# play_refine's score per scoring sample out of carved closure: above any play / target
OPEN_PENALTY = 1e6


def play_refine(
    cls: str,
    combo: np.ndarray,
    g_pools: list[np.ndarray],
    a_pools: list[np.ndarray],
    j_pools: list[np.ndarray],
    cross: _CrossCarve,
    eps: float,
    clearance_mm: float,
    targets: tuple[float, float],
    max_sweeps: int = 4,
) -> tuple[np.ndarray, float, float]:
    """Coordinate descent, from a combination in carved closure, on its play at the
    clearance (synth/play.py) with the contacts the carve leaves: the largest over the
    scoring samples of max(rotation / targets[0], translation / targets[1]), plus 1 % of
    its mean (so that ties still move towards less play). The score is lexicographic in
    the number of scoring samples out of carved closure (each adds OPEN_PENALTY), then
    that play over the samples in closure: from a start in closure at every scoring
    sample a trial that leaves it is never taken, and from a start out of closure at
    some (a search that did not reach it) no trial loses a closed sample and one that
    closes another is taken; out of closure at all of them scores inf. The caller
    measures the result at all N. j_pools[k]: (M_k, N, D) the candidates' joint normals
    (`joint_normals`). Returns (combo, its score before, its score after)."""
    idx = cross.idx
    k = len(g_pools)
    sizes = [len(g) for g in g_pools]
    rot_t, tra_t = targets

    def scores(cs: np.ndarray) -> np.ndarray:
        g = np.stack([g_pools[kk][cs[:, kk]][:, idx] for kk in range(k)], axis=2)
        a = np.stack([j_pools[kk][cs[:, kk]][:, idx] for kk in range(k)], axis=2)
        alive = np.stack([cross.alive(c, a_pools) for c in cs])  # (C, n_j, K)
        closed = closure_of_alive(g, alive) < -eps  # (C, n_j)
        rot, tra = play_of_alive(cls, a, alive, clearance_mm)
        rel = np.where(closed, np.maximum(rot / rot_t, tra / tra_t), 0.0)  # (C, n_j)
        n_closed = closed.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            sc = (
                OPEN_PENALTY * (closed.shape[1] - n_closed)
                + rel.max(axis=1)
                + 0.01 * rel.sum(axis=1) / n_closed
            )
        return np.where((n_closed > 0) & np.isfinite(sc), sc, np.inf)

    start = float(scores(combo[None])[0])
    best, best_s = coordinate_descent(combo.copy(), start, sizes, scores, max_sweeps)
    return best, start, best_s


def play_targets(cls: str) -> tuple[float, float]:
    """The physics check's limits for `cls` as the polish's scale: (rad, mm)."""
    return math.radians(ORIENTATION_LIMIT_DEG[cls]), TRANSLATION_LIMIT_MM


def polish_play(
    cls: str,
    combo: np.ndarray,
    g_pools: list[np.ndarray],
    a_pools: list[np.ndarray],
    j_pools: list[np.ndarray],
    make_cross: Callable[..., _CrossCarve],
    cross: _CrossCarve,
    measure: Callable[[np.ndarray], tuple],
    settings: SearchSettings,
    attempts: int = 3,
    start_rank: tuple[float, float] | None = None,
) -> tuple[np.ndarray, tuple | None, dict]:
    """`play_refine` from `combo` at `settings.play_samples` scoring samples; its result is
    measured at all N (`measure(combo)` → (chosen, dist (N,), E_valiTime, E_maxDist,
    carved (with "alive" [K][N]), rank)) and kept only if designed closure holds and the
    carved closure is no worse than the start's: in carved closure (rank ≥ (1, ε)) when
    the start is (`start_rank` None or in closure), else with at least its E_valiTime
    (`start_rank`, a search that did not reach carved closure). Where it leaves closure
    between the scoring samples, those samples are scored too and the polish starts again
    from `combo` (at most `attempts` times). Returns (the combination, its measure or None
    if none was kept, the record for the search log)."""
    eps = settings.epsilon
    closed_start = start_rank is None or start_rank >= (1.0, eps)

    def kept(m3: tuple) -> bool:
        if not (m3[2] == 1.0 and m3[3] <= -eps):
            return False
        return m3[5] >= (1.0, eps) if closed_start else m3[5][0] >= start_rank[0]

    n = settings.samples
    k = len(combo)
    idx = even_samples(n, min(settings.play_samples, n))
    targets = settings.play_targets or play_targets(cls)
    before = after = math.nan
    moved = False
    for _ in range(attempts):
        if not np.array_equal(cross.idx, idx):
            cross = make_cross(idx=idx)
        combo3, b, after = play_refine(
            cls, combo, g_pools, a_pools, j_pools, cross, eps, CLEARANCE_MM, targets
        )
        before = b if math.isnan(before) else before
        moved = not np.array_equal(combo3, combo)
        if not moved:
            break
        m3 = measure(combo3)
        if kept(m3):
            info = {"before": before, "after": after, "kept": True, "moved": True}
            return combo3, m3, info | {"samples": len(idx)}
        # out of closure between the scoring samples: score those too and polish again
        g3 = np.stack([g_pools[kk][combo3[kk]] for kk in range(k)], axis=1)  # (N, K, D)
        alive3 = np.asarray(carved_alive(m3[4]), bool).T  # (N, K)
        bad = np.flatnonzero((m3[1] >= -eps) | (closure_of_alive(g3, alive3) >= -eps))
        idx = np.union1d(idx, bad)
    info = {"before": before, "after": after, "kept": False, "moved": moved}
    return combo, None, info | {"samples": len(idx)}


def polish_summary(info: dict) -> str:
    """One line for a polish record: its worst play / target before and after (and the
    scoring samples out of carved closure, where the start had some)."""

    def part(score: float) -> str:
        if not math.isfinite(score):
            return "inf"
        n_open, play = divmod(score, OPEN_PENALTY)
        return f"{play:.2f}" + (f" ({int(n_open)} samples open)" if n_open else "")

    return (
        f"worst play / target {part(info['before'])} → {part(info['after'])} at the scoring samples"
    )


def carved_alive(carved: dict) -> list:
    """[K][N] the contacts that count in `carved` (metrics.carved): those the carve leaves,
    and, when the search was reach-aware, whose band material can be joined to the hub."""
    return (carved.get("reach") or carved)["alive"]


def closure_rank(carved: dict) -> tuple[float, float]:
    """(E_valiTime, −E_maxDist) of the contacts that count in `carved` (`carved_alive`)."""
    c = carved.get("reach") or carved
    return c["E_valiTime"], -c["E_maxDist"]


def synthesize(
    motion: Motion, settings: SearchSettings, progress: Progress | None = None
) -> SearchResult:
    """Run the K / d_x search; returns the first mechanism that meets the targets,
    or the best one found (ok=False) with the reason."""
    progress = progress or (lambda _msg: None)
    t0 = time.monotonic()
    cls = motion.cls
    n_dof = motion.dof
    k_min = max(settings.k_min or n_dof + 1, n_dof + 1)
    k_max = settings.k_max or max(n_dof + 4, k_min)
    height = settings.band_height or default_band_height(cls)
    gap = settings.band_gap if settings.band_gap is not None else default_band_gap(cls)
    shift_invariant = cls in ("1R", "1R1T")
    workers = settings.workers or os.cpu_count() or 1
    best: SearchResult | None = None
    best_rank: tuple[float, float] = (-1.0, -math.inf)
    rng = np.random.default_rng(settings.seed)
    log: list[dict] = []
    executor = ProcessPoolExecutor(max_workers=workers) if workers > 1 else None
    try:
        pools = _Pools(motion, settings, executor, progress)
        # d_x from small to large; at each d_x, K from N+1 upward. Pools depend on d_x
        # only (and are reused as K grows), so this order builds one set of pools per
        # d_x tried, where K-outer would build them for every d_x at every K that fails.
        alive_cache: dict[bytes, np.ndarray] = {}
        for d_x in settings.dx_values:
            kin = _kinematics(motion, d_x, settings.samples, settings.unit_mm)
            g_df = driver_to_follower(kin, settings.unit_mm)

            def alive_of(
                c: Candidate, kin: PairKinematics = kin, g_df: np.ndarray = g_df, d_x: float = d_x
            ):
                # For 1R/1R1T a z-shifted copy has the same undercut: key on x − shift.
                x = c.x.copy()
                if shift_invariant:
                    x[2:24:3] -= 0.5 * (c.spec.band[0] + c.spec.band[1])
                key = np.round(x, 9).tobytes() + repr(d_x).encode()
                if key not in alive_cache:
                    alive_cache[key] = _alive(
                        kin, c, settings.unit_mm, g_df, ring_web(cls), settings.reach_aware
                    )
                return alive_cache[key]

            for k in range(k_min, k_max + 1):
                cand_pools: list[list[Candidate]] = []
                if shift_invariant:
                    ref = (-0.5 * height, 0.5 * height)
                    base = pools.pool(d_x, ref, 0)
                    for band in band_layout(k, height, gap):
                        dz = 0.5 * (band[0] + band[1])
                        cand_pools.append([_shift(c, dz) for c in base])
                else:
                    # Slots nearest the pivot plane first; a slot whose band admits no
                    # candidate at this d_x is skipped in favour of the next one out.
                    found: list[tuple[tuple[float, float], list[Candidate]]] = []
                    for j, band in enumerate(band_layout(2 * k + 1, height, gap, ordered=False)):
                        if len(found) == k:
                            break
                        pool = pools.pool(d_x, band, j)
                        if pool:
                            found.append((band, pool))
                    found.sort(key=lambda bp: bp[0][0])
                    cand_pools = [p for _, p in found]
                if len(cand_pools) < k or any(len(p) == 0 for p in cand_pools):
                    log.append(
                        {
                            "K": k,
                            "d_x_mm": d_x * settings.unit_mm,
                            "result": "not enough bands with candidates",
                        }
                    )
                    continue
                g_pools = [
                    np.stack([_projected(motion, kin, c, settings.unit_mm) for c in p])
                    for p in cand_pools
                ]
                e_pools = [np.array([c.energy for c in p]) for p in cand_pools]
                a_pools = (
                    [np.stack([alive_of(c) for c in p]) for p in cand_pools]
                    if settings.carve_aware
                    else None
                )
                if settings.carve_aware:
                    # a stream per (d_x, K): a step's choice does not depend on earlier
                    # steps, so a run limited to one d_x reproduces the full search there
                    # (the default keeps one stream: its published results stay the same)
                    rng = np.random.default_rng([settings.seed, int(round(d_x * 1000)), k])
                combo, _score_v = combination_search(g_pools, e_pools, settings, rng, a_pools)

                def measure(
                    combo: np.ndarray,
                    kin: PairKinematics = kin,
                    g_df: np.ndarray = g_df,
                    cand_pools: list[list[Candidate]] = cand_pools,
                    g_pools: list[np.ndarray] = g_pools,
                ):
                    chosen = [cand_pools[kk][combo[kk]] for kk in range(len(combo))]
                    g = np.stack([g_pools[kk][combo[kk]] for kk in range(len(combo))], axis=1)
                    dist = hull_signed_distance(g)  # (N,) over the designed contacts
                    vt, md = closure_metrics(dist, settings.epsilon)
                    carved = None
                    rank = (vt, -md)
                    if settings.carve_aware:
                        ps = [_samples(kin, c, settings.unit_mm) for c in chosen]
                        carved = carved_closure_of(cls, ps, g_df, epsilon=settings.epsilon)
                        if settings.reach_aware:
                            carved["reach"] = reach_closure(cls, ps, g_df, carved, settings.epsilon)
                        rank = closure_rank(carved)
                    return chosen, dist, vt, md, carved, rank

                chosen, dist, vt, md, carved, rank = measure(combo)
                refined = False
                cross: _CrossCarve | None = None

                def make_cross(
                    kin: PairKinematics = kin,
                    g_df: np.ndarray = g_df,
                    cand_pools: list[list[Candidate]] = cand_pools,
                    idx: np.ndarray | None = None,
                ) -> _CrossCarve:
                    return _CrossCarve(
                        [[_samples(kin, c, settings.unit_mm) for c in p] for p in cand_pools],
                        g_df,
                        even_samples(settings.samples, settings.ga_samples) if idx is None else idx,
                        ring=ring_web(cls),
                    )

                if carved is not None and k > 1 and rank < (1.0, settings.epsilon):
                    # other bands' ridges: re-choose band by band with cross-band losses
                    cross = make_cross()
                    combo2, _ = carve_refine(combo, g_pools, a_pools, cross, settings.epsilon, rng)
                    if not np.array_equal(combo2, combo):
                        m2 = measure(combo2)
                        if m2[5] > rank:
                            chosen, dist, vt, md, carved, rank = m2
                            combo, refined = combo2, True
                ndt = max(c.max_abs_n_dot_t1 for c in chosen)
                ok = vt == 1.0 and md <= -settings.epsilon
                play_polish = None
                # in designed closure; if the carve leaves it out of closure, the polish
                # takes no combination with less carved closure (`polish_play`)
                if settings.polish_play and carved is not None and ok:
                    t_polish = time.monotonic()
                    if cross is None:  # at the polish's own samples: built once
                        n_play = min(settings.play_samples, settings.samples)
                        cross = make_cross(idx=even_samples(settings.samples, n_play))
                    j_pools = [
                        np.stack([joint_normals(cls, ps.p, ps.n) for ps in band])
                        for band in cross.samples
                    ]
                    combo3, m3, play_polish = polish_play(
                        cls,
                        combo,
                        g_pools,
                        a_pools,
                        j_pools,
                        make_cross,
                        cross,
                        measure,
                        settings,
                        start_rank=rank,
                    )
                    if play_polish["kept"]:
                        chosen, dist, vt, md, carved, rank = m3
                        combo = combo3
                        ndt = max(c.max_abs_n_dot_t1 for c in chosen)
                    play_polish["seconds"] = time.monotonic() - t_polish
                    progress(
                        f"K={k} d_x={d_x * settings.unit_mm:.1f} mm: play polish, "
                        + polish_summary(play_polish)
                        + (
                            ""
                            if play_polish["kept"]
                            else " (no other combination)"
                            if not play_polish["moved"]
                            else " (not kept: it loses closure at other samples)"
                        )
                    )
                entry = {
                    "K": k,
                    "d_x_mm": d_x * settings.unit_mm,
                    "E_valiTime": vt,
                    "E_maxDist": md,
                    "pool_sizes": [len(p) for p in cand_pools],
                }
                if carved is not None:
                    cvt, cmd = carved["E_valiTime"], carved["E_maxDist"]
                    rvt, rmd = closure_rank(carved)
                    ok = ok and rvt == 1.0 and -rmd <= -settings.epsilon
                    entry.update(
                        {"carved_E_valiTime": cvt, "carved_E_maxDist": cmd, "refined": refined}
                    )
                    if "reach" in carved:
                        entry.update({"reach_E_valiTime": rvt, "reach_E_maxDist": -rmd})
                if play_polish is not None:
                    entry["play_polish"] = play_polish
                log.append(entry)
                progress(
                    f"K={k} d_x={d_x * settings.unit_mm:.1f} mm: "
                    f"E_valiTime={vt:.3f} E_maxDist={md:.3f}"
                    + (
                        f", with the contacts the carve leaves {carved['E_valiTime']:.3f} / "
                        f"{carved['E_maxDist']:.3f}"
                        if carved
                        else ""
                    )
                    + (
                        ", and that the sweep does not close in "
                        f"{carved['reach']['E_valiTime']:.3f} / {carved['reach']['E_maxDist']:.3f}"
                        if carved and "reach" in carved
                        else ""
                    )
                )
                res = SearchResult(
                    ok=ok,
                    cls=cls,
                    K=k,
                    d_x=d_x,
                    pairs=[PairSolution(c, c.spec.band) for c in chosen],
                    dist=dist,
                    e_vali_time=vt,
                    e_max_dist=md,
                    max_abs_n_dot_t1=ndt,
                    seconds=time.monotonic() - t0,
                    log=log,
                    carved=carved,
                )
                if ok:
                    return res
                if best is None or rank > best_rank:
                    best, best_rank = res, rank
    finally:
        if executor is not None:
            executor.shutdown(cancel_futures=True)
    if best is None:
        return SearchResult(
            ok=False,
            cls=cls,
            K=0,
            d_x=settings.dx_values[0],
            pairs=[],
            dist=np.zeros(settings.samples),
            e_vali_time=0.0,
            e_max_dist=math.inf,
            max_abs_n_dot_t1=math.inf,
            seconds=time.monotonic() - t0,
            reason="no feasible candidate pair in some band",
            log=log,
        )
    reasons = []
    if best.e_vali_time < 1.0:
        reasons.append(f"E_valiTime = {best.e_vali_time:.3f} < 1")
    if best.e_max_dist > -settings.epsilon:
        reasons.append(f"E_maxDist = {best.e_max_dist:.3f} > -{settings.epsilon}")
    if best.carved is not None:
        cvt, cmd = best.carved["E_valiTime"], best.carved["E_maxDist"]
        if cvt < 1.0 or cmd > -settings.epsilon:
            reasons.append(
                f"with the contacts the carve leaves E_valiTime = {cvt:.3f}, E_maxDist = {cmd:.3f}"
            )
        reach = best.carved.get("reach")
        if reach is not None:
            rvt, rmd = reach["E_valiTime"], reach["E_maxDist"]
            if rvt < 1.0 or rmd > -settings.epsilon:
                reasons.append(
                    "with those whose band material a link can reach (--reach-aware) "
                    f"E_valiTime = {rvt:.3f}, E_maxDist = {rmd:.3f}"
                )
    dx_max = max(settings.dx_values) * settings.unit_mm
    best.reason = "; ".join(reasons) + f" (best of {k_min} ≤ K ≤ {k_max}, d_x ≤ {dx_max:g} mm)"
    best.seconds = time.monotonic() - t0
    return best
