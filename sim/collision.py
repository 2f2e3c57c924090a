"""Contact geometry for MuJoCo, built from the same sweeps that make the printed parts.

MuJoCo collides convex shapes only. A generic convex decomposition of a carved driver
misses the groove by far more than the 0.2 mm clearance (phantom material, jams), so
the contact geometry is built from the conjugate curves themselves (mechanism_io):

* follower: the ridge along c2 is a half-ellipse cross-section (height `a` along n2,
  half-width `b` along b2 = t2 × n2, crest on c2, outward normal −n2). Near its crest it
  is, to 4th order in the transverse offset, the osculating circle of radius ρ = b²/a,
  and that circle lies inside the ellipse (ρ is the smallest curvature radius of the
  ellipse). So each piece is a MuJoCo capsule of radius ρ whose axis runs along
  c2 + ρ·n2: exact at the crest, never outside the ridge (no phantom material).
  Consecutive samples are merged while the chord stays within `chord_tol` of the curve.
* driver: the carved groove wall passes at `clearance` from c1 (driver frame), on the
  driver side (−n1) of the contact. Each tile is a thin box whose top face lies in the
  plane through c1 − clearance·n1 with normal n1, narrow across the groove (half-width
  `tile_half_width`), merged along c1 while the offset contact points stay within
  `chord_tol` of the plane. A flat face is below a groove that is concave across
  (safe side); along c1 the merge tolerance bounds the deviation.

`measure_errors` checks both against the analytic ridge over the whole motion: for
every point on every tile's top face, the signed distance to the dilated ridge (all
pairs) minimised over the poses. Negative = phantom material (the tile reaches into
space the follower sweeps), positive = missing material (the tile is below the true
groove, which is carved exactly by that envelope). Lengths in mm everywhere here.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from synth.mechanism_io import PairSamples, driver_poses, follower_poses, pair_samples
from synth.play import play_per_sample


@dataclass(frozen=True)
class RidgeParams:
    """Cross-section and clearance of the follower ridge / driver groove, mm."""

    height_mm: float = 2.0  # half-ellipse semi-axis along n2 (major axis, paper §5.3)
    half_width_mm: float = 1.6  # semi-axis along b2
    clearance_mm: float = 0.2  # groove wall to ridge crest, along n
    source: str = "sim defaults (no `geometry` in mechanism.json)"

    @property
    def crest_radius_mm(self) -> float:
        """Curvature radius of the half-ellipse at its crest, b²/a (mm)."""
        return self.half_width_mm**2 / self.height_mm


@dataclass(frozen=True)
class CollisionSettings:
    """Resolution of the collision geometry (mm unless noted)."""

    samples: int = 720  # re-sampling of each pair along t
    chord_tol_mm: float = 0.005  # max deviation allowed when merging samples into one piece
    max_piece_mm: float = 2.0  # longest follower capsule / driver tile along the curve
    tile_half_width_mm: float = 0.35  # across the groove
    tile_half_thickness_mm: float = 0.4
    tile_overlap_mm: float = 0.05  # along c1, so that neighbouring tiles leave no seam


@dataclass
class Capsule:
    """Follower ridge piece: segment end points (follower frame) and radius, mm."""

    pair: int
    p0: np.ndarray
    p1: np.ndarray
    radius: float
    # crest normal n2 at the two ends (into the follower): the axis is crest + radius·n,
    # so a smaller radius keeps the crest where it is (sim.printed_fit)
    n0: np.ndarray | None = None
    n1: np.ndarray | None = None


@dataclass
class Tile:
    """Driver groove-wall tile: box centre, rotation (columns: along, across, normal),
    half sizes, mm; `top` = points on its top face used for the error check."""

    pair: int
    center: np.ndarray
    rot: np.ndarray
    half: np.ndarray
    samples: tuple[int, int]  # sample range [i0, i1] it covers


@dataclass
class CollisionGeometry:
    params: RidgeParams
    settings: CollisionSettings
    capsules: list[Capsule]
    tiles: list[Tile]
    pairs: list[PairSamples] = field(repr=False)
    errors: dict[str, Any] = field(default_factory=dict)
    carve_mm: np.ndarray | None = None  # per tile: how far carve_tiles moved it (mm)
    # Driver pieces from the printed part (sim.part_pieces), used instead of tiles.
    driver_patches: Any = None
    follower_patches: Any = None  # sim.part_pieces pieces of the printed follower


def ridge_params(mech: dict[str, Any], clearance_mm: float | None = None) -> RidgeParams:
    """Ridge cross-section from mechanism.json `geometry` when the geometry stage wrote
    it (several plausible key names are accepted), else the sim defaults."""
    geo = mech.get("geometry") or {}
    d = RidgeParams()

    def pick(*keys: str) -> float | None:
        for k in keys:
            v = geo.get(k)
            if isinstance(v, int | float):
                return float(v)
        ridge = geo.get("ridge") if isinstance(geo.get("ridge"), dict) else {}
        for k in keys:
            v = ridge.get(k)
            if isinstance(v, int | float):
                return float(v)
        return None

    a = pick("ridge_height_mm", "height_mm", "ellipse_major_mm", "ridge_height")
    b = pick("ridge_half_width_mm", "half_width_mm", "ellipse_minor_mm", "ridge_half_width")
    c = pick("clearance_mm", "clearance")
    src = "mechanism.json geometry" if (a or b or c) else d.source
    return RidgeParams(
        height_mm=a or d.height_mm,
        half_width_mm=b or d.half_width_mm,
        clearance_mm=clearance_mm if clearance_mm is not None else (c or d.clearance_mm),
        source=src if clearance_mm is None else src + "; clearance from the command line",
    )


def _merge_runs(points: np.ndarray, ok, max_len: float) -> list[tuple[int, int]]:
    """Greedy split of a closed sample loop into runs [i0, i1] (i1 may wrap past N)."""
    n = len(points)
    runs = []
    i0 = 0
    while i0 < n:
        i1 = i0 + 1
        while i1 + 1 <= n and ok(i0, i1 + 1) and _arc(points, i0, i1 + 1) <= max_len:
            i1 += 1
        runs.append((i0, i1))
        i0 = i1
    return runs


def _arc(points: np.ndarray, i0: int, i1: int) -> float:
    idx = np.arange(i0, i1 + 1) % len(points)
    return float(np.linalg.norm(np.diff(points[idx], axis=0), axis=1).sum())


def _chord_dev(points: np.ndarray, i0: int, i1: int) -> float:
    idx = np.arange(i0, i1 + 1) % len(points)
    q = points[idx]
    a, b = q[0], q[-1]
    d = b - a
    ln = np.linalg.norm(d)
    if ln < 1e-12:
        return float(np.linalg.norm(q - a, axis=1).max())
    u = d / ln
    w = q - a
    s = np.clip(w @ u, 0, ln)
    return float(np.linalg.norm(w - np.outer(s, u), axis=1).max())


def build_collision(
    mech: dict[str, Any],
    params: RidgeParams,
    settings: CollisionSettings | None = None,
) -> CollisionGeometry:
    """Capsules (follower) and tiles (driver) for every pair; mm, body frames."""
    settings = settings or CollisionSettings()
    pairs = pair_samples(mech, settings.samples)
    rho = params.crest_radius_mm
    capsules: list[Capsule] = []
    tiles: list[Tile] = []
    for k, ps in enumerate(pairs):
        axis = ps.c2 + rho * ps.n2  # capsule axis: crest moved inward by ρ
        # merge while the crest chord stays on the crest curve (and the axis on its own)
        for i0, i1 in _merge_runs(
            ps.c2,
            lambda i0, i1, ax=axis, c=ps.c2: (
                max(_chord_dev(c, i0, i1), _chord_dev(ax, i0, i1)) <= settings.chord_tol_mm
            ),
            settings.max_piece_mm,
        ):
            j0, j1 = i0 % len(axis), i1 % len(axis)
            capsules.append(Capsule(k, axis[j0], axis[j1], rho, ps.n2[j0], ps.n2[j1]))
        wall = ps.c1 - params.clearance_mm * ps.n1  # groove wall points, driver frame
        n = len(wall)

        def plane_ok(i0: int, i1: int, wall=wall, nrm=ps.n1, n=n) -> bool:
            idx = np.arange(i0, i1 + 1) % n
            z = nrm[idx].mean(axis=0)
            z /= np.linalg.norm(z)
            c = wall[idx].mean(axis=0)
            return bool(np.abs((wall[idx] - c) @ z).max() <= settings.chord_tol_mm)

        for i0, i1 in _merge_runs(wall, plane_ok, settings.max_piece_mm):
            idx = np.arange(i0, i1 + 1) % n
            z = ps.n1[idx].mean(axis=0)
            z /= np.linalg.norm(z)
            c = wall[idx].mean(axis=0)
            along = wall[idx[-1]] - wall[idx[0]]
            along -= (along @ z) * z
            length = float(np.linalg.norm(along))
            x = along / length if length > 1e-9 else _perp(z)
            y = np.cross(z, x)
            mid = 0.5 * (wall[idx[0]] + wall[idx[-1]])
            top = c + ((mid - c) @ x) * x  # on the fitted plane, halfway along the run
            rot = np.stack([x, y, z], axis=1)
            half = np.array(
                [
                    0.5 * length + settings.tile_overlap_mm,
                    settings.tile_half_width_mm,
                    settings.tile_half_thickness_mm,
                ]
            )
            tiles.append(Tile(k, top - half[2] * z, rot, half, (i0, i1)))
    return CollisionGeometry(params, settings, capsules, tiles, pairs)


def _perp(z: np.ndarray) -> np.ndarray:
    a = np.array([1.0, 0, 0]) if abs(z[0]) < 0.9 else np.array([0, 1.0, 0])
    x = a - (a @ z) * z
    return x / np.linalg.norm(x)


class _Ridge:
    """Signed distance to the analytic half-ellipse ridges of all pairs (follower frame)."""

    def __init__(self, mech: dict[str, Any], params: RidgeParams, n: int = 2880) -> None:
        dense = pair_samples(mech, n)
        self.c = np.concatenate([p.c2 for p in dense])
        self.n = np.concatenate([p.n2 for p in dense])
        self.b = np.concatenate([np.cross(p.t2, p.n2) for p in dense])
        self.tree = cKDTree(self.c)
        self.a = params.height_mm
        self.w = params.half_width_mm
        # any point of a half-ellipse section is within this distance of its crest
        self.reach = math.hypot(self.a, self.w) + 0.5

    def sd(self, y: np.ndarray) -> np.ndarray:
        """Signed distance (mm) of follower-frame points to the ridge; +inf out of reach."""
        d, j = self.tree.query(y, distance_upper_bound=self.reach)
        out = np.full(len(y), np.inf)
        hit = np.isfinite(d)
        if not hit.any():
            return out
        jj = j[hit]
        w = y[hit] - self.c[jj]
        u = -(w * self.n[jj]).sum(axis=1)  # outward height above the crest
        v = (w * self.b[jj]).sum(axis=1)  # across the ridge
        out[hit] = _half_ellipse_sd(u, v, self.a, self.w)
        return out


def _half_ellipse_sd(u: np.ndarray, v: np.ndarray, a: float, b: float) -> np.ndarray:
    """Signed distance to the half ellipse {((u+a)/a)² + (v/b)² ≤ 1, u ≥ −a} (mm)."""
    p = u + a  # along the major axis, from the ellipse centre
    q = np.abs(v)
    # closest point on the ellipse (p, q) = (a cos θ, b sin θ): Newton on the normal
    # condition, started from the scaled-angle guess; converges in a few steps here
    th = np.arctan2(a * q, b * np.maximum(p, 1e-12))
    for _ in range(8):
        c, s = np.cos(th), np.sin(th)
        f = (a * a - b * b) * c * s - p * a * s + q * b * c
        df = (a * a - b * b) * (c * c - s * s) - p * a * c - q * b * s
        th = np.clip(th - f / np.where(np.abs(df) < 1e-12, 1e-12, df), 0.0, math.pi / 2)
    de = np.hypot(p - a * np.cos(th), q - b * np.sin(th))
    inside_e = (p / a) ** 2 + (q / b) ** 2 < 1.0
    # the base segment (p = 0, |v| ≤ b) closes the half ellipse
    db = np.hypot(np.maximum(q - b, 0.0), p)
    inside = inside_e & (p > 0)
    dist = np.where(p >= 0, de, db)
    dist = np.where(inside, np.minimum(de, p), dist)
    return np.where(inside, -dist, dist)


def tile_points(tile: Tile, nx: int = 3, ny: int = 3) -> np.ndarray:
    """Grid of points on a tile's top face (driver frame, mm), x-major; a 1-point axis
    takes the face's centre (np.linspace would give its first edge)."""
    gx = np.linspace(-tile.half[0], tile.half[0], nx) if nx > 1 else np.zeros(1)
    gy = np.linspace(-tile.half[1], tile.half[1], ny) if ny > 1 else np.zeros(1)
    x, y = np.meshgrid(gx, gy, indexing="ij")
    loc = np.stack([x.ravel(), y.ravel(), np.full(x.size, tile.half[2])], axis=1)
    return tile.center + loc @ tile.rot.T


def envelope_gap(
    mech: dict[str, Any],
    params: RidgeParams,
    x_d: np.ndarray,
    poses: int = 720,
    ridge: _Ridge | None = None,
) -> np.ndarray:
    """For driver-frame points x (mm): min over poses of the signed distance to the ridge,
    minus the clearance. ≈ distance below (> 0) or above (< 0, phantom) the carved groove
    wall of the real driver; +inf where no ridge passes within reach."""
    ridge = ridge or _Ridge(mech, params)
    t = np.arange(poses) / poses
    m2 = follower_poses(mech, t)
    m1 = driver_poses(mech, t)
    best = np.full(len(x_d), np.inf)
    xh = np.concatenate([x_d, np.ones((len(x_d), 1))], axis=1)
    for i in range(poses):
        rel = np.linalg.inv(m2[i]) @ m1[i]  # driver frame → follower frame
        best = np.minimum(best, ridge.sd((xh @ rel.T)[:, :3]))
    return best - params.clearance_mm


def carve_tiles(
    mech: dict[str, Any], geo: CollisionGeometry, poses: int = 360, rounds: int = 6
) -> None:
    """Move every tile onto the real carved groove: where the ridge sweeps through a
    tile at some other pose (the design's contact point is undercut), the printed driver
    has no material there. Fit a plane to the groove-wall heights over the tile's top
    face and lower it to touch the wall from below, so no tile is phantom material."""
    ridge = _Ridge(mech, geo.params)
    total = np.zeros(len(geo.tiles))
    todo = np.arange(len(geo.tiles))
    # the gap is a distance, not a height: a tile deep inside the sweep needs several
    # rounds to come out of it; only tiles still cut are re-measured
    for _ in range(rounds):
        tiles = [geo.tiles[i] for i in todo]
        pts = np.concatenate([tile_points(t) for t in tiles])
        gap = envelope_gap(mech, geo.params, pts, poses, ridge).reshape(len(tiles), 9)
        moved = _carve_once(tiles, gap)
        total[todo] += moved
        todo = todo[moved < -0.002]
        if todo.size == 0:
            break
    geo.carve_mm = total


def _carve_once(tiles: list[Tile], gap: np.ndarray) -> np.ndarray:
    carved = []
    for t, g in zip(tiles, gap, strict=True):
        ok = np.isfinite(g)
        if ok.sum() < 3:
            carved.append(0.0)
            continue
        loc = (tile_points(t) - t.center) @ t.rot  # local x, y (z = half thickness)
        a = np.c_[np.ones(ok.sum()), loc[ok, 0], loc[ok, 1]]
        coef, *_ = np.linalg.lstsq(a, g[ok], rcond=None)
        coef[0] -= max(0.0, float((a @ coef - g[ok]).max()))  # touch from below
        nrm_local = np.array([-coef[1], -coef[2], 1.0])
        nrm_local /= np.linalg.norm(nrm_local)
        z = t.rot @ nrm_local
        x = t.rot[:, 0] - (t.rot[:, 0] @ z) * z
        x /= np.linalg.norm(x)
        top = t.center + t.half[2] * t.rot[:, 2] + coef[0] * t.rot[:, 2]
        t.rot = np.stack([x, np.cross(z, x), z], axis=1)
        t.center = top - t.half[2] * z
        carved.append(min(0.0, float(coef[0])))
    return np.asarray(carved)


def measure_errors(
    mech: dict[str, Any], geo: CollisionGeometry, poses: int = 360
) -> dict[str, Any]:
    """Deviation of the collision geometry from the analytic parts over the motion, mm.

    tiles: envelope_gap on a 5×5 grid of each top face; |gap| is the distance to the
    true carved groove wall near the contact curve (negative: phantom material).
    `centerline`: points on the contact line (across = 0). capsules: signed distance of
    each capsule's crest line (ends and middle) to the ridge surface (≤ 0: inside).
    `carve`: how far tiles had to move below the design's contact points because the
    ridge sweeps through them at other poses (undercut of the designed contact).
    """
    ridge = _Ridge(mech, geo.params)
    pts = [tile_points(t, 5, 5) for t in geo.tiles]
    centre_mask = np.tile((np.arange(25) % 5) == 2, len(pts))
    d = envelope_gap(mech, geo.params, np.concatenate(pts), poses, ridge) if pts else np.zeros(0)
    finite = np.isfinite(d)
    cap_pts = []
    for c in geo.capsules:
        for s in (0.0, 0.5, 1.0):
            a = c.p0 + s * (c.p1 - c.p0)
            j = ridge.tree.query(a)[1]
            cap_pts.append(a - c.radius * ridge.n[j])
    cap_sd = ridge.sd(np.asarray(cap_pts))

    def stats(v: np.ndarray) -> dict[str, float]:
        v = v[np.isfinite(v)]
        if v.size == 0:
            return {"p95_abs_mm": math.nan, "max_abs_mm": math.nan}
        return {
            "p95_abs_mm": float(np.percentile(np.abs(v), 95)),
            "max_abs_mm": float(np.abs(v).max()),
            "max_phantom_mm": float(max(0.0, -v.min())),
            "max_missing_mm": float(max(0.0, v.max())),
        }

    carve = getattr(geo, "carve_mm", None)
    out: dict[str, Any] = {
        "method": (
            "analytic half-ellipse ridge swept over the motion: min over poses of signed"
            f" distance minus clearance; {poses} poses, 5x5 points per tile top face"
        ),
        "reference": "analytic sweep (parts/*.stl not compared)",
        "tiles": stats(d[finite]),
        "tiles_centerline": stats(d[finite & centre_mask]),
        "tiles_unmatched_points": int((~finite).sum()),
        "capsules": stats(cap_sd),
    }
    if geo.driver_patches is not None:
        out["driver_patches"] = geo.driver_patches.stats | {
            "reference": "the printed driver, parts/driver.stl: every piece lies inside it"
            " to fit_to_part_tol_mm (sim.part_pieces.PartTest)"
        }
    if geo.follower_patches is not None:
        out["follower_pieces"] = geo.follower_patches.stats | {
            "reference": "the printed follower, parts/follower.stl: every piece lies inside"
            " it to fit_to_part_tol_mm; they replace the crest capsules"
        }
    if carve is not None and carve.size:
        out["carve"] = {
            "tiles_lowered_over_0.05mm": int((carve < -0.05).sum()),
            "tiles": int(carve.size),
            "max_lowered_mm": float(max(0.0, -carve.min())),
            "p95_lowered_mm": float(np.percentile(np.maximum(0.0, -carve), 95)),
        }
        # where: driver angle of the designed contact on the worst tile, and per pair the
        # fraction of the period whose contact tile is undercut by more than 0.05 mm
        worst = geo.tiles[int(carve.argmin())]
        n = geo.settings.samples
        out["carve"]["worst_driver_angle_deg"] = 360.0 * 0.5 * sum(worst.samples) / n % 360.0
        out["carve"]["worst_pair"] = worst.pair
        frac = []
        for k in range(len(geo.pairs)):
            cover = np.zeros(n, dtype=bool)
            for t, c in zip(geo.tiles, carve, strict=True):
                if t.pair == k and c < -0.05:
                    cover[np.arange(t.samples[0], t.samples[1] + 1) % n] = True
            frac.append(float(cover.mean()))
        out["carve"]["undercut_fraction_per_pair"] = frac
    return out


def summary_dict(geo: CollisionGeometry) -> dict[str, Any]:
    """Collision-geometry description for summary.json."""
    return {
        "ridge": asdict(geo.params) | {"crest_radius_mm": geo.params.crest_radius_mm},
        "settings": asdict(geo.settings),
        "follower_capsules": len(geo.capsules) if geo.follower_patches is None else 0,
        "driver_tiles": len(geo.tiles),
        "driver_pieces_from_part": (
            len(geo.driver_patches.patches) if geo.driver_patches is not None else 0
        ),
        "follower_pieces_from_part": (
            len(geo.follower_patches.patches) if geo.follower_patches is not None else 0
        ),
        "errors": geo.errors,
    }


def clearance_backlash(
    mech: dict[str, Any], clearance_mm: float, n_samples: int = 360
) -> dict[str, Any]:
    """How far the follower can move inside the clearance with all K contacts at their
    designed points and normals (first order; `synth.play`, the same measure
    `mpcmech check` reports with the engaged contacts): per sample the largest rotation
    (deg) and, for 1R1T, slide (mm) over the polytope {ξ : −a_k·ξ ≤ clearance}. A lower
    bound of the error any contact model must show; inf = not in closure."""
    k = len(mech["pairs"])
    rot, slide = play_per_sample(mech, clearance_mm, np.ones((k, n_samples), bool))
    return {
        "clearance_mm": clearance_mm,
        "max_rotation_deg": float(rot.max()),
        "at_driver_angle_deg": 360.0 * int(np.argmax(rot)) / n_samples,
        "median_rotation_deg": float(np.median(rot)),
        "max_slide_mm": float(slide.max()) if mech["class"] == "1R1T" else None,
        "note": "first-order play allowed by the clearance at the designed contacts"
        " (inf = unbounded: the contacts do not close the motion)",
    }
