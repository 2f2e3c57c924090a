"""Carve survival of the designed contacts: does a follower ridge sweep through c1?

The printed driver is carved by the follower's motion (paper §5.3). A designed driver
contact point c1_k(t_j) survives the carve only if, at every other time τ of the period,
the follower stays clear of it. Point conjugation (Eq. 1–3) only makes the two curves
touch at t_j, and the induced normal curvature condition (Eq. 4) speaks of the immediate
neighbourhood; neither says anything about τ far from t_j. Where a ridge sweeps through
a designed contact, the carve removes it: that contact is not on the printed driver at
t_j, and form closure at t_j must come from the contacts that are left.

The carve removes the follower grown by the clearance c, so the printed driver surface at
the designed touch lies c behind c1_j, at the probe q_j = c1_j − c·n1_j. The contact keeps
its designed gap (c, up to the tolerance) only if no other pose of the grown follower
reaches q_j: testing c1_j against the follower itself, as until 2026-12-18, was lenient by
about the clearance — a plate grazing c1_j side-on at 0.1 mm, or a ridge passing 0.2 mm
behind it, carved the contact and the band behind it away (fig11 at 20 mm/unit: 18 % of
the contacts counted engaged had no driver within 3 mm in the printed part). The probe is
expressed in the follower frame at time τ,

    Z_j(τ) = M2(τ)⁻¹ D(τ) q_j,

and compared with each band of the follower grown by c: its ridge, a half-ellipse section swept
along c2, centre c2 + a·n2, semi-axes a on n2 (into the follower) and b across
(t2 × n2), at the nearest crest sample (the whole ellipse counts as follower; where
that sample lies on a fold, also every section whose slab holds the point, its crest-side
half: `fold_samples`), and its
plate, the slab `mpcmech geometry` joins the ridge loop with (`sweeps.plate_outline`,
`PLATE_THICKNESS_MM` thick): a ring web `PLATE_WEB_MM` wide inside the ridge and a hub of
`PLATE_HUB_MM` radius at its core. Counting the ridges alone missed a third of the carved
contacts on round loops: where the loop is wide, the plate's face sweeps through the
driver's contacts of other times (hence the ring, not a filled plate). The ribs that join
hub and ring are placed by geometry where no engaged contact passes
(`synth.geometry.parts.choose_ribs`), so they are not counted here.

A contact also needs its crest on the printed follower: where a loop folds or runs back
beside itself closer than its ridge reaches (a hairpin narrower than the ridge), one
branch's ridge buries the other's crest c2 (`crest_cover_depth`), and no follower surface
passes through c2 there. Such a contact is counted lost too (since 2026-12-22; before,
the carve-aware search kept hairpin loops whose crests the geometry check then found
inside the follower). Lengths in millimetres.
"""

from __future__ import annotations

import hashlib
import json
from itertools import chain
from typing import Any

import numpy as np
from matplotlib.path import Path
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from synth.closure import hull_signed_distance, projected_normals
from synth.geometry.sweeps import PlateOutline, PlateWeb, plate_outline
from synth.mechanism_io import PairSamples, pair_samples, relative_poses

# The follower ridge section and plate geometry builds (synth.geometry.parts.GeometryParams).
RIDGE_ALONG_MM = 2.4
RIDGE_ACROSS_MM = 1.4
PLATE_THICKNESS_MM = 2.4
CLEARANCE_MM = 0.2  # geometry's default carve clearance (GeometryParams.clearance_mm)
PLATE_WEB_MM = 2.0
PLATE_HUB_MM = 3.5
TOLERANCE_MM = 0.05  # deeper than this inside a ridge or plate counts as carved away
# Largest step, in the follower frame, of a probe between two poses the model tests (mm).
# At the synthesis' N = 360 samples a probe on a large driver moves several millimetres
# per sample (fig11 at 40 mm/unit, d_x 200 mm: up to 3.5 mm), more than a grown plate is
# thick (2.8 mm): probes passed through plates between samples, and contacts counted kept
# had the printed carve's hole around them (2026-12-22, sixth session: 210 of 1125 engaged
# c1 off the driver). The poses between samples are interpolated (`refine_poses`).
CARVE_STEP_MM = 0.25
# The model's version, in the fingerprint of a stored `metrics.carved`: bump it with any
# change here, or in the plate outline it takes from `sweeps.plate_outline`, that can
# change `carved_closure`'s result for the same mechanism, so that the check measures a
# block written by an older model again instead of reusing it.
CARVE_MODEL = "2026-12-22.7"
_FAR_MM = 3.0  # depth_in_ridge: −inf this far beyond the section's reach
_BOUNDARY_STEP_MM = 0.05  # outline resampling for the distance to the plate's rim


class Plate:
    """A band's plate as a point-membership test (follower frame, mm)."""

    def __init__(self, outline: PlateOutline, thickness_mm: float = PLATE_THICKNESS_MM):
        self.outline = outline
        self.half = 0.5 * thickness_mm
        self.paths = [Path(p) for p in outline.polygons]
        pts = []
        for p in outline.polygons:
            q = np.vstack([p, p[:1]])
            seg = np.diff(q, axis=0)
            steps = np.maximum(1, np.ceil(np.linalg.norm(seg, axis=1) / _BOUNDARY_STEP_MM))
            for a, d, m in zip(q[:-1], seg, steps.astype(int), strict=True):
                pts.append(a + np.outer(np.arange(m) / m, d))
        # A loop too small for a plate inside its ridge (short loops at 5 mm/unit) has
        # an empty outline: then the plate holds no point.
        self.rim = cKDTree(np.concatenate(pts)) if pts else None
        allp = np.concatenate(outline.polygons) if pts else np.zeros((1, 2))
        # bounding sphere, for a cheap rejection
        self.radius = float(np.hypot(np.linalg.norm(allp, axis=1).max(), self.half))

    def depth(self, z: np.ndarray) -> np.ndarray:
        """How deep points z (..., 3) lie inside the plate (distance to its nearer face or
        rim, mm); −inf outside."""
        shape = z.shape[:-1]
        z = z.reshape(-1, 3)
        o = self.outline
        rel = z - o.core
        u = rel @ o.normal
        out = np.full(len(z), -np.inf)
        cand = np.flatnonzero(np.abs(u) < self.half)
        if cand.size and self.rim is not None:
            xy = np.stack([rel[cand] @ o.e1, rel[cand] @ o.e2], -1)
            odd = np.zeros(len(cand), dtype=bool)
            for path in self.paths:
                odd ^= path.contains_points(xy)
            if odd.any():
                i = cand[odd]
                d_rim = self.rim.query(xy[odd])[0]
                out[i] = np.minimum(self.half - np.abs(u[i]), d_rim)
        return out.reshape(shape)


def ring_web(cls: str) -> bool:
    """Whether `mpcmech geometry` opens the plates of a `cls` mechanism into ring webs
    (1R, 1R1T). 3R keeps filled plates: on figure_eight_3r the ring's hub and ribs cut a
    789 mm³ band piece off the driver under the spherical motion (21 driver bodies against
    5 with filled plates, 2026-12-18)."""
    return cls in ("1R", "1R1T")


def band_plate(
    ps: PairSamples, along_mm: float = RIDGE_ALONG_MM, grow: float = 0.0, ring: bool = True
) -> Plate:
    """The plate `mpcmech geometry` joins band `ps`'s ridge loop with (`ring`: ring and
    hub, the ribs placed where no engaged contact passes; else filled), grown by `grow`."""
    web = PlateWeb(PLATE_WEB_MM, PLATE_HUB_MM) if ring else PlateWeb()
    keep = (0.5 * PLATE_THICKNESS_MM, RIDGE_ACROSS_MM)
    return Plate(
        plate_outline(ps, along_mm, grow, web=web, crest_keepout_mm=keep),
        PLATE_THICKNESS_MM + 2 * grow,
    )


def poses_apply(g: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(M, P, 3): points (P,3) under each rigid transform g (M,4,4). A batched matmul:
    9× faster here than the equivalent einsum, which does not dispatch 3 × 3 blocks to
    BLAS (720 poses × 2160 points: 0.03 s against 0.31 s)."""
    return np.matmul(points, g[:, :3, :3].transpose(0, 2, 1)) + g[:, None, :3, 3]


def pose_substeps(g: np.ndarray, points: np.ndarray, step_mm: float = CARVE_STEP_MM) -> int:
    """Poses per sample interval that keep every driver-frame point's step in the follower
    frame within `step_mm`: g (N,4,4) driver frame → follower frame at t_i = i/N over the
    period, points (P,3) mm."""
    z = poses_apply(g, points)
    step = float(np.linalg.norm(np.roll(z, -1, axis=0) - z, axis=-1).max())
    return max(1, int(np.ceil(step / step_mm)))


def refine_poses(g: np.ndarray, substeps: int) -> np.ndarray:
    """(N·s, 4, 4): the periodic pose samples g (N,4,4) with s − 1 poses between each two,
    rotation by slerp and translation linear. A point at r mm from the relative rotation
    axis leaves the true path by at most r·Δθ²/8 (0.008 mm at 200 mm and Δθ = 1°)."""
    if substeps <= 1:
        return g
    n = len(g)
    rot = Rotation.from_matrix(g[:, :3, :3])
    nxt = Rotation.from_matrix(np.roll(g[:, :3, :3], -1, axis=0))
    rv = (rot.inv() * nxt).as_rotvec()  # (N,3): each interval's rotation
    f = np.arange(substeps) / substeps
    out = np.tile(np.eye(4), (n * substeps, 1, 1))
    step = Rotation.from_rotvec((f[None, :, None] * rv[:, None, :]).reshape(-1, 3))
    base = Rotation.from_matrix(np.repeat(g[:, :3, :3], substeps, axis=0))
    out[:, :3, :3] = (base * step).as_matrix()
    t0, t1 = g[:, :3, 3], np.roll(g[:, :3, 3], -1, axis=0)
    out[:, :3, 3] = (t0[:, None] + f[None, :, None] * (t1 - t0)[:, None]).reshape(-1, 3)
    return out


def probe(c1: np.ndarray, n1: np.ndarray, clearance_mm: float = CLEARANCE_MM) -> np.ndarray:
    """Where the carved driver surface lies behind the designed contacts c1 (…,3): c1 − c·n1
    (n1 points into the follower)."""
    return c1 - clearance_mm * n1


def depth_in_ridge(
    z: np.ndarray, crest: PairSamples, along_mm: float, across_mm: float, grow: float = 0.0
) -> np.ndarray:
    """How deep the follower-frame points z (..., 3) are inside the ridge on `crest`, grown
    by `grow` (the section ellipse's semi-axes a + grow, b + grow about the same centre), mm.

    Distance along n2 to the nearer boundary of the section ellipse at the nearest crest
    sample; −inf where the point is beside the section (|w| ≥ b + grow), and where it lies
    more than `_FAR_MM` beyond the whole section's reach from the crest's bounding box
    (there the measure is < −`_FAR_MM`; it is only ever compared with the tolerance).
    Where the nearest sample lies on a fold (`fold_samples`: the loop runs back within
    reach of itself), another branch's section can hold the point while the nearest does
    not, so there every section whose slab holds the point counts (`crest_cover_depth`).
    """
    shape = z.shape[:-1]
    z = z.reshape(-1, 3)
    a, b = along_mm + grow, across_mm + grow
    # A point with depth > −F has its nearest crest sample within 2a + b + F: the others
    # skip the nearest-sample query (figure_eight_3r: 70 % of the probes; carve_depth 4.9 → 2.4 s).
    reach = 2.0 * a + b + _FAR_MM
    lo, hi = crest.c2.min(axis=0) - reach, crest.c2.max(axis=0) + reach
    sel = np.flatnonzero(((z >= lo) & (z <= hi)).all(axis=1))
    depth = np.full(len(z), -np.inf)
    if sel.size:
        zs = z[sel]
        _, m = cKDTree(crest.c2).query(zs)
        d = zs - crest.c2[m]
        n2 = crest.n2[m]
        b2 = np.cross(crest.t2[m], n2)
        u = np.sum(d * n2, axis=1)
        w = np.sum(d * b2, axis=1)
        half = a * np.sqrt(np.clip(1.0 - (w / b) ** 2, 0.0, None))
        dep = np.where(np.abs(w) < b, half - np.abs(u - along_mm), -np.inf)
        on_fold = fold_samples(crest.c2, 2.0 * _section_reach(along_mm, across_mm, grow))[m]
        if on_fold.any():
            cover = crest_cover_depth(
                zs[on_fold], crest, along_mm, across_mm, grow=grow, front_only=True
            )
            dep[on_fold] = np.maximum(dep[on_fold], cover)
        depth[sel] = dep
    return depth.reshape(shape)


def _section_reach(along_mm: float, across_mm: float, grow: float = 0.0) -> float:
    """How far from its crest sample a point of the grown section ellipse can lie (mm):
    the ellipse's centre is a along n2, its semi-axes a + grow and b + grow."""
    return float(np.hypot(2.0 * along_mm + grow, across_mm + grow))


# A fold: the loop comes back within reach of a sample along an arc this much longer than
# the straight way (a circle's half turn: π/2 = 1.57; a quarter turn: 1.11)
_FOLD_ARC_RATIO = 1.3
_FOLD_ARC_MM = 1.0


def _loop_arc(c2: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Of the closed curve c2 (N,3): each sample's step to the next (N,), its arc length
    from sample 0 (N,), and the loop's length (mm)."""
    seg = np.linalg.norm(np.roll(c2, -1, axis=0) - c2, axis=1)
    return seg, np.concatenate([[0.0], np.cumsum(seg)[:-1]]), float(seg.sum())


def fold_samples(c2: np.ndarray, reach_mm: float) -> np.ndarray:
    """(N,) bool: the samples of the closed curve c2 (N,3) that another part of the curve
    comes back near — within `reach_mm`, along an arc more than `_FOLD_ARC_RATIO` times
    the straight distance plus `_FOLD_ARC_MM` (a hairpin, or the far side of a small
    loop). There the nearest crest sample to a point need not be the section that holds
    it (on t9b's 1R1T, pair 4, a branch 110 samples along the loop cut 29 engaged
    contacts the nearest-section measure kept, 2026-12-22)."""
    _, arc, length = _loop_arc(c2)
    tree = cKDTree(c2)
    near = tree.sparse_distance_matrix(tree, reach_mm, output_type="ndarray")
    i, j, dist = near["i"], near["j"], near["v"]
    gap = np.abs(arc[i] - arc[j])
    gap = np.minimum(gap, length - gap)
    out = np.zeros(len(c2), bool)
    out[i[gap > _FOLD_ARC_RATIO * dist + _FOLD_ARC_MM]] = True
    return out


# Sections this near the crest sample along the curve (mm) are its own neighbourhood, not
# a fold: `crest_cover_depth` skips them.
_CREST_NEIGHBOUR_MM = 0.25


def crest_cover_depth(
    z: np.ndarray,
    crest: PairSamples,
    along_mm: float = RIDGE_ALONG_MM,
    across_mm: float = RIDGE_ACROSS_MM,
    own: bool = False,
    grow: float = 0.0,
    front_only: bool = False,
) -> np.ndarray:
    """(M,) how deep the follower-frame points z (M,3) lie inside the ridge on `crest` as
    printed (`grow` 0) or grown by `grow` as `depth_in_ridge` grows it, mm; −inf where no
    section reaches them. `front_only`: only the half of each section ellipse on the crest's
    side of its centre (the printed ridge; behind its base the follower is web or plate,
    which the caller counts, or nothing).

    Unlike `depth_in_ridge` (nearest section only, which a crest sample itself always is),
    every section counts whose plane slab — half the sample spacing either side — holds
    the point. `own`: z are the crest's own samples c2, and each skips the sections
    within `_CREST_NEIGHBOUR_MM` of it along the curve. A crest sample covered this way
    is inside the printed follower: where the loop folds or runs back beside itself
    closer than the ridge is wide (a hairpin), the ridge of one branch buries the crest
    of the other, and the contact designed there does not exist on the part."""
    a, b = along_mm, across_mm
    ag, bg = a + grow, b + grow
    c2 = crest.c2
    seg, arc, length = _loop_arc(c2)
    half = 0.5 * np.maximum(seg, np.roll(seg, 1)) + 1e-3  # slab half-thickness per section
    b2 = np.cross(crest.t2, crest.n2)
    depth = np.full(len(z), -np.inf)
    # a point inside a section lies within sqrt((2a + grow)² + (b + grow)²) of its crest sample
    pairs = cKDTree(z).query_ball_tree(cKDTree(c2), r=_section_reach(a, b, grow) + 1e-6)
    jj = np.repeat(np.arange(len(z)), [len(q) for q in pairs])
    ii = np.fromiter(chain.from_iterable(pairs), dtype=int, count=len(jj))
    if not len(jj):
        return depth
    d = z[jj] - c2[ii]
    keep = np.abs(np.sum(d * crest.t2[ii], axis=1)) <= half[ii]
    if own:
        gap = np.abs(arc[jj] - arc[ii])
        keep &= np.minimum(gap, length - gap) > _CREST_NEIGHBOUR_MM
    jj, ii, d = jj[keep], ii[keep], d[keep]
    u = np.sum(d * crest.n2[ii], axis=1)
    w = np.sum(d * b2[ii], axis=1)
    inside = (np.abs(w) < bg) & ((u <= a) if front_only else True)
    dep = np.where(
        inside, ag * np.sqrt(np.clip(1.0 - (w / bg) ** 2, 0.0, None)) - np.abs(u - a), -np.inf
    )
    np.maximum.at(depth, jj, dep)
    return depth


def crests_buried(
    ps: list[PairSamples],
    along_mm: float = RIDGE_ALONG_MM,
    across_mm: float = RIDGE_ACROSS_MM,
    tol_mm: float = TOLERANCE_MM,
) -> np.ndarray:
    """(K, N) bool: crest samples c2 that some band's printed ridge buries deeper than
    `tol_mm` (`crest_cover_depth`; their own band's neighbourhood excepted)."""
    out = np.zeros((len(ps), len(ps[0].c2)), bool)
    for k, p in enumerate(ps):
        for kk, q in enumerate(ps):
            out[k] |= crest_cover_depth(p.c2, q, along_mm, across_mm, own=kk == k) > tol_mm
    return out


def depth_in_band(
    z: np.ndarray,
    crest: PairSamples,
    plate: Plate,
    along_mm: float,
    across_mm: float,
    grow: float = 0.0,
) -> np.ndarray:
    """How deep points z (..., 3) lie inside band `crest`'s ridge grown by `grow` or its
    plate (grown by the caller), mm."""
    return np.maximum(depth_in_ridge(z, crest, along_mm, across_mm, grow), plate.depth(z))


def own_band_alive(
    c1: np.ndarray,
    n1: np.ndarray,
    c2: np.ndarray,
    n2: np.ndarray,
    t2: np.ndarray,
    driver_to_follower: np.ndarray,
    along_mm: float = RIDGE_ALONG_MM,
    across_mm: float = RIDGE_ACROSS_MM,
    tol_mm: float = TOLERANCE_MM,
    clearance_mm: float = CLEARANCE_MM,
    ring: bool = True,
) -> np.ndarray:
    """(N,) bool: which designed driver contacts c1_j of one pair its own ridge and plate
    leave (their probes, `probe`, against the band grown by the clearance), and whose
    crest c2_j the ridge does not bury where the loop runs back beside itself
    (`crest_cover_depth`).

    c1, n1 (N,3) driver frame, c2/n2/t2 (N,3) follower frame, mm, at t_j = j/N;
    driver_to_follower (N,4,4) = (D⁻¹ M2)⁻¹ at the same t. The search uses this per
    candidate (for 1R/1R1T the other pairs' ridges lie in other z-bands)."""
    n = len(c1)
    crest = PairSamples(
        t=np.arange(n) / n,
        c2=c2,
        n2=n2,
        t2=t2,
        c1=c1,
        n1=n1,
        t1=t2,
        p=c2,
        n=n2,
        z_band=(0.0, 0.0),
    )
    c = clearance_mm
    q = probe(c1, n1, c)
    s = pose_substeps(driver_to_follower, q)
    g = refine_poses(driver_to_follower, s)
    plate = band_plate(crest, along_mm, c, ring)
    depth = _probe_depth(g, q, crest, plate, along_mm, across_mm, c, own_every=s)
    buried = crests_buried([crest], along_mm, across_mm, tol_mm)[0]
    return (depth <= tol_mm) & ~buried


def carve_depth(
    mech: dict[str, Any],
    n_samples: int = 360,
    along_mm: float = RIDGE_ALONG_MM,
    across_mm: float = RIDGE_ACROSS_MM,
    ps: list[PairSamples] | None = None,
    clearance_mm: float = CLEARANCE_MM,
) -> np.ndarray:
    """(K_driver, K_ridge, N): deepest, over the period, that the probe of driver contact j
    of pair k (`probe`) lies inside the ridge or plate of pair k' grown by the clearance —
    how far the carve cuts behind the designed driver surface (mm; the designed touch
    τ = t_j itself excluded). The period is tested at poses no probe moves more than
    `CARVE_STEP_MM` between (`pose_substeps`).
    `ps`: the pairs already sampled at n_samples, if the caller has them."""
    ps = ps if ps is not None else pair_samples(mech, n_samples)
    t = np.arange(n_samples) / n_samples
    g = np.linalg.inv(relative_poses(mech, t))  # driver frame → follower frame, [τ]
    return carve_depth_of(ps, g, along_mm, across_mm, clearance_mm, ring_web(mech["class"]))


def carve_depth_of(
    ps: list[PairSamples],
    g: np.ndarray,
    along_mm: float,
    across_mm: float,
    clearance_mm: float = CLEARANCE_MM,
    ring: bool = True,
) -> np.ndarray:
    """`carve_depth` on sampled pairs; g (N,4,4): driver frame → follower frame at t_i;
    `ring`: ring-web plates (`ring_web`); the poses between the samples interpolated
    (`refine_poses`) so that no probe steps more than `CARVE_STEP_MM`."""
    n_samples = len(g)
    c = clearance_mm
    out = np.full((len(ps), len(ps), n_samples), -np.inf)
    plates = [band_plate(p, along_mm, c, ring) for p in ps]
    probes = [probe(p.c1, p.n1, c) for p in ps]
    s = pose_substeps(g, np.concatenate(probes))
    gf = refine_poses(g, s)
    for k, q in enumerate(probes):
        for kk, rid in enumerate(ps):
            out[k, kk] = _probe_depth(
                gf, q, rid, plates[kk], along_mm, across_mm, c, own_every=s if kk == k else 0
            )
    return out


def _probe_depth(
    g: np.ndarray,
    q: np.ndarray,
    crest: PairSamples,
    plate: Plate,
    along_mm: float,
    across_mm: float,
    grow: float,
    own_every: int = 0,
    chunk: int = 720,
) -> np.ndarray:
    """(N,): the deepest, over the poses g (M,4,4), that the probes q (N,3) lie inside
    `crest`'s band (ridge grown by `grow`, and `plate`); `own_every` s > 0: probe j's
    own designed touch, pose j·s, is left out. Poses in chunks (M can be 14 × 360)."""
    n = len(q)
    best = np.full(n, -np.inf)
    for i0 in range(0, len(g), chunk):
        gg = g[i0 : i0 + chunk]
        z = poses_apply(gg, q)  # z[τ, j]
        depth = depth_in_band(z, crest, plate, along_mm, across_mm, grow)
        if own_every:
            j = np.arange(n)
            tau = j * own_every - i0
            ok = (tau >= 0) & (tau < len(gg))
            depth[tau[ok], j[ok]] = -np.inf
        best = np.maximum(best, depth.max(axis=0))
    return best


def carved_closure(
    mech: dict[str, Any],
    n_samples: int = 360,
    along_mm: float = RIDGE_ALONG_MM,
    across_mm: float = RIDGE_ACROSS_MM,
    tol_mm: float = TOLERANCE_MM,
    epsilon: float = 0.02,
    clearance_mm: float = CLEARANCE_MM,
) -> dict[str, Any]:
    """Which designed contacts survive the carve, and form closure with those alone.

    Returns the `metrics.carved` block of mechanism.json: per pair the deepest undercut
    (by its own ridge and by the others) and the fraction of the period its contact is
    lost; E_valiTime / E_maxDist of the surviving contacts (DESIGN.md's dist, with a lost
    contact left out of the hull).
    """
    ps = pair_samples(mech, n_samples)
    t = np.arange(n_samples) / n_samples
    g = np.linalg.inv(relative_poses(mech, t))
    out = carved_closure_of(
        mech["class"], ps, g, along_mm, across_mm, tol_mm, epsilon, clearance_mm
    )
    out["fingerprint"] = carve_fingerprint(
        mech, n_samples, along_mm, across_mm, tol_mm, epsilon, clearance_mm
    )
    return out


def carve_fingerprint(
    mech: dict[str, Any],
    n_samples: int,
    along_mm: float = RIDGE_ALONG_MM,
    across_mm: float = RIDGE_ACROSS_MM,
    tol_mm: float = TOLERANCE_MM,
    epsilon: float = 0.02,
    clearance_mm: float = CLEARANCE_MM,
) -> str:
    """What `carved_closure` of `mech` depends on, hashed: the model's version, its
    settings and samples, and the mechanism's curves, motion, driver axis and units."""
    key = {
        "model": CARVE_MODEL,
        "settings": [n_samples, along_mm, across_mm, tol_mm, epsilon, clearance_mm],
        "class": mech["class"],
        "pairs": mech["pairs"],
        "motion": mech["motion"],
        "driver": mech["driver"],
        "unit_mm": (mech.get("metrics") or {}).get("unit_mm", 5.0),
    }
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:20]


def stored_or_carved_closure(mech: dict[str, Any], n_samples: int = 360) -> dict[str, Any]:
    """`metrics.carved` of `mech` when this model measured it on this mechanism at
    `n_samples` (its fingerprint matches), else `carved_closure(mech, n_samples)`: the
    check then need not repeat the synthesis' measurement (figure_eight_3r: 12 s)."""
    stored = (mech.get("metrics") or {}).get("carved") or {}
    if stored.get("fingerprint") == carve_fingerprint(mech, n_samples):
        return stored
    return carved_closure(mech, n_samples)


def closure_of_alive(g: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """dist(t) with only the alive contacts: g (..., N, K, D), alive (..., N, K) bool.

    A lost contact is replaced by a copy of a live one (the hull of the live ones); with
    none alive the hull is a single projected normal, which never contains the origin."""
    first = np.argmax(alive, axis=-1)[..., None, None]  # (..., N, 1, 1)
    sub = np.take_along_axis(g, np.broadcast_to(first, g.shape[:-2] + (1, g.shape[-1])), -2)
    return hull_signed_distance(np.where(alive[..., None], g, sub))


def carved_closure_of(
    cls: str,
    ps: list[PairSamples],
    g: np.ndarray,
    along_mm: float = RIDGE_ALONG_MM,
    across_mm: float = RIDGE_ACROSS_MM,
    tol_mm: float = TOLERANCE_MM,
    epsilon: float = 0.02,
    clearance_mm: float = CLEARANCE_MM,
) -> dict[str, Any]:
    """`carved_closure` on sampled pairs; g (N,4,4): driver frame → follower frame."""
    n_samples = len(g)
    depth = carve_depth_of(ps, g, along_mm, across_mm, clearance_mm, ring_web(cls))
    k = depth.shape[0]
    worst = depth.max(axis=1)  # (K, N) over all ridges
    kept = worst <= tol_mm  # the printed driver keeps the contact
    buried = crests_buried(ps, along_mm, across_mm, tol_mm)
    alive = kept & ~buried  # ... and the printed follower has its crest
    gn = np.stack([projected_normals(cls, p.p, p.n) for p in ps], axis=1)  # (N,K,D)
    dist = closure_of_alive(gn, alive.T)
    own = np.array([depth[i, i] for i in range(k)])
    other = (
        np.array([np.delete(depth[i], i, axis=0).max(axis=0) for i in range(k)])
        if k > 1
        else np.full_like(own, -np.inf)
    )

    def worst_mm(a: np.ndarray) -> float:
        return float(max(0.0, np.max(a))) if np.isfinite(a).any() else 0.0

    return {
        "ridge_mm": {"along": along_mm, "across": across_mm},
        "plate_mm": PLATE_THICKNESS_MM,
        "plate_web_mm": PLATE_WEB_MM if ring_web(cls) else 0.0,
        "plate_hub_mm": PLATE_HUB_MM if ring_web(cls) else 0.0,
        "tolerance_mm": tol_mm,
        "clearance_mm": clearance_mm,
        "samples": n_samples,
        "pairs": [
            {
                "max_undercut_own_mm": worst_mm(own[i]),
                "max_undercut_other_mm": worst_mm(other[i]),
                "lost_fraction": float(1.0 - alive[i].mean()),
                "crest_buried_fraction": float(buried[i].mean()),
            }
            for i in range(k)
        ],
        "lost_fraction_any": float(1.0 - alive.all(axis=0).mean()),
        "E_valiTime": float(np.mean(dist < -epsilon)),
        "E_maxDist": float(np.max(dist)),
        "alive": alive.tolist(),
        "driver_kept": kept.tolist(),
    }
