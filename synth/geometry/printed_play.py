"""Play of the printed follower in the printed driver, measured on the parts' meshes.

`synth.play` gives the play to first order at the designed contacts (crest points and
normals). The printed follower touches the driver wherever its surface meets the carved
groove: the ridge's flanks, contacts the carve left deeper, plates and connectors. This
module asks the printed parts directly: at a driver angle, with the driver at its pose and
the follower at its target pose, how far can the follower move along its joint before
its surface meets the driver's? Mesh against mesh (python-fcl BVH collision), bisection
along a fixed set of joint-space directions:

* 1R: rotation about the joint axis, both senses;
* 1R1T: 12 directions in the plane (slide, rotation), rotation scaled so that
  `slide_per_deg_mm` mm of slide is one step as large as 1° of rotation;
* 3R: rotations about 14 axes (the faces and corners of a cube).

The search marches out along each direction in steps that move no follower point more
than `march_mm` (so that it does not jump over a wall), then bisects the first step that
touches. A direction still free at the search limit (`limit_deg`, `limit_mm`) means the printed
parts do not hold the follower there: no form closure from the geometry at that angle.

A straight line is not the only way out: a follower pushed by gravity slides along the
walls it meets, and reaches farther than any straight direction does (measured on the
rocker_slide 1R1T: the simulated follower turned 5.45° from the target where the straight
search stopped at 3.26°, with no overlap with the printed parts). So, from the
`slide_starts` farthest straight stops of each measure (1R/1R1T rotation, 1R1T slide, 3R
rotation angle), the search *slides* (`slide_search`): steps of the same bounded size in
directions up to 85° off the way out, the most direct free one first, halving the step
when none is free, until it is below `slide_resolution_deg`. Reaching the limit that way also
means not held. The result is the largest rotation (and 1R1T slide) reached, per driver
angle — a lower bound of what a printed mechanism can show with no load, whichever way
gravity and friction push it (the straight-line numbers are kept beside it).
Lengths mm, angles degrees at the edges, radians inside.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from typing import Any

import fcl
import numpy as np
import trimesh
from scipy.spatial import cKDTree

from synth.geometry.mesh_queries import mesh_object
from synth.mechanism_io import driver_poses, follower_poses, pair_samples


@dataclass(frozen=True)
class PlaySettings:
    """Sampling and search bounds of the printed-play measurement."""

    angles: int = 36  # driver angles over the period
    limit_deg: float = 20.0  # a rotation free this far: the follower is not held
    # a stop farther than this from every c2 sample is not at a ridge (ridge 2.4 × 1.4 mm
    # plus margin): a connector, plate, pad or mount meets the driver
    ridge_reach_mm: float = 3.0
    limit_mm: float = 5.0  # the same for the 1R1T slide
    slide_per_deg_mm: float = 0.2  # 1R1T: 0.2 mm of slide weighs as much as 1° of rotation
    # The search marches out in steps that move no follower point more than this, so it
    # cannot step over a wall thinner than the walls the check asks for (1.2 mm) ...
    march_mm: float = 0.5
    resolution_deg: float = 0.01  # ... then bisects the step that first touches
    slide_starts: int = 1  # sliding searches per measure and driver angle (0: straight only)
    slide_iterations: int = 400  # bound on the steps of one sliding search
    slide_resolution_deg: float = 0.05  # its smallest step (a lower bound needs no more)


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about the unit `axis` by `angle` (rad), Rodrigues."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def joint_directions(cls: str, st: PlaySettings) -> np.ndarray:
    """Unit search directions in joint coordinates: 1R (rot,), 1R1T (slide mm, rot deg)
    with rotation in units of `slide_per_deg_mm`, 3R a rotation axis (3,)."""
    if cls == "1R":
        return np.array([[1.0], [-1.0]])
    if cls == "1R1T":
        a = np.arange(12) * (2 * math.pi / 12)
        return np.stack([np.cos(a), np.sin(a)], axis=1)
    # faces and corners of a cube (edges would add 12 more for little: the corners and
    # faces already bracket them within 35°)
    dirs = [v for v in itertools.product((-1.0, 0.0, 1.0), repeat=3) if sum(map(abs, v)) in (1, 3)]
    d = np.asarray(dirs)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


# off the way out, most direct first; in 3-D fewer angles, six ways around each. Not 90°:
# a step along a wall square to the way out keeps the measure, and such steps (tried:
# allowed for up to 10 in a row) walked to and fro, at 1.5-3x the cost, for no gain on
# the rocker_slide 1R1T
_SLIDE_DEG_2D = (0.0, 20.0, 40.0, 60.0, 75.0, 85.0)
_SLIDE_DEG_3D = (0.0, 30.0, 60.0, 85.0)


def slide_directions(g: np.ndarray) -> np.ndarray:
    """Unit directions that make the angles `_SLIDE_DEG_2D` / `_3D` with the unit vector
    `g` (in that order): in 2-D the two directions at each angle, in 3-D six around `g`."""
    out = []
    if len(g) == 2:
        for a in np.radians(_SLIDE_DEG_2D):
            for sgn in (1.0,) if a == 0 else (1.0, -1.0):
                c, s = math.cos(a), sgn * math.sin(a)
                out.append([c * g[0] - s * g[1], s * g[0] + c * g[1]])
        return np.asarray(out)
    e = np.eye(3)[int(np.argmin(np.abs(g)))]
    u = np.cross(g, e)
    u /= np.linalg.norm(u)
    w = np.cross(g, u)
    for a in np.radians(_SLIDE_DEG_3D):
        phis = (0.0,) if a == 0 else np.arange(6) * (math.pi / 3)
        for phi in phis:
            out.append(math.cos(a) * g + math.sin(a) * (math.cos(phi) * u + math.sin(phi) * w))
    return np.asarray(out)


def slide_search(
    q0: np.ndarray,
    free: Any,
    measure: Any,
    gradient: Any,
    step: float,
    resolution: float,
    limit: float,
    iterations: int,
) -> tuple[np.ndarray, bool]:
    """From the free joint-space point `q0`, climb `measure(q)` over free points: each
    step of length `step` (halved when no direction is free, until it is below
    `resolution`; doubled again, up to `step`, after a free one) goes the way the last
    step went if that is free and increases the measure, else the most direct free way of
    `slide_directions(gradient(q))` that does. Returns the point reached and whether the
    measure got to `limit` (the follower is not held)."""
    q, h = np.asarray(q0, float), float(step)
    last: np.ndarray | None = None  # the way the last step went: along a wall, it goes on
    for _ in range(iterations):
        if measure(q) >= limit:
            return q, True
        m0 = measure(q)
        ways = slide_directions(gradient(q))
        if last is not None:
            ways = np.concatenate([last[None], ways])
        for u in ways:
            cand = q + h * u
            if measure(cand) > m0 + 1e-9 and free(cand):
                q, last = cand, u
                h = min(2.0 * h, step)
                break
        else:
            last = None
            h *= 0.5
            if h < resolution:
                break
    return q, bool(measure(q) >= limit)


def _displacement(
    cls: str, joint: dict[str, Any], direction: np.ndarray, step: float, st: PlaySettings
) -> tuple[np.ndarray, float, float]:
    """4×4 follower displacement in W for `step` along `direction` (step in degrees of
    rotation, or its 1R1T equivalent), with the rotation (deg) and slide (mm) it makes."""
    center = np.asarray(joint["center"], float)
    if cls == "3R":
        axis, rot_deg, slide = direction, step, 0.0
    else:
        axis = np.asarray(joint["axis"], float)
        axis = axis / np.linalg.norm(axis)
        if cls == "1R":
            rot_deg, slide = step * direction[0], 0.0
        else:
            slide = step * direction[0] * st.slide_per_deg_mm
            rot_deg = step * direction[1]
    r = _rotation(axis, math.radians(rot_deg))
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = center - r @ center
    if cls == "1R1T":
        m[:3, 3] += slide * axis
    return m, rot_deg, slide


def printed_play(
    follower: trimesh.Trimesh,
    driver: trimesh.Trimesh,
    mech: dict[str, Any],
    st: PlaySettings | None = None,
) -> dict[str, Any]:
    """Free motion of the printed follower in the printed driver at `st.angles` driver
    angles over the period of `mech` (module doc). JSON-ready statistics and per-angle
    values."""
    st = st or PlaySettings()
    t = np.arange(st.angles) / st.angles
    c2 = np.concatenate([p.c2 for p in pair_samples(mech, 720)])
    return free_motion(
        follower,
        driver,
        mech["class"],
        mech["follower_joint"],
        follower_poses(mech, t),
        driver_poses(mech, t),
        st,
        c2,
    )


def free_motion(
    follower: trimesh.Trimesh,
    driver: trimesh.Trimesh,
    cls: str,
    joint: dict[str, Any],
    m2: np.ndarray,
    md: np.ndarray,
    st: PlaySettings,
    c2: np.ndarray | None = None,
) -> dict[str, Any]:
    """`printed_play` at given poses: follower → W `m2` and driver → W `md`, (N,4,4) mm,
    one per driver angle 360°·j/N; `joint` the follower joint (center, axis) in W. With
    `c2` (follower frame, mm), each stop is located: where the follower's surface first
    meets the driver's, and whether that is at a ridge (within `ridge_reach_mm` of c2)."""
    fo, do = mesh_object(follower), mesh_object(driver)
    request = fcl.CollisionRequest()
    c2_tree = cKDTree(c2) if c2 is not None and len(c2) else None
    stops: list[dict[str, Any]] = []  # stops away from every ridge
    n_stops = 0
    n = len(m2)
    t = np.arange(n) / n
    dirs = joint_directions(cls, st)
    # the search limit in step units: 20° of rotation, or 5 mm of 1R1T slide
    limit = st.limit_deg
    if cls == "1R1T":
        limit = min(st.limit_deg, st.limit_mm / st.slide_per_deg_mm)

    def touches(pose: np.ndarray) -> bool:
        fo.setTransform(fcl.Transform(pose[:3, :3], pose[:3, 3]))
        return fcl.collide(fo, do, request, fcl.CollisionResult()) > 0

    # how far the farthest follower point moves per step unit along each direction
    v = np.asarray(follower.vertices, float)
    center = np.asarray(joint["center"], float)
    if cls == "3R":
        reach = float(np.linalg.norm(v - center, axis=1).max())
    else:
        axis = np.asarray(joint["axis"], float) / np.linalg.norm(joint["axis"])
        rel = v - center
        reach = float(np.linalg.norm(rel - np.outer(rel @ axis, axis), axis=1).max())
    per_deg = math.radians(1.0) * reach
    if cls == "1R1T":
        mm_per_unit = np.abs(dirs[:, 0]) * st.slide_per_deg_mm + np.abs(dirs[:, 1]) * per_deg
    else:
        mm_per_unit = np.full(len(dirs), per_deg)
    steps = np.minimum(st.march_mm / np.maximum(mm_per_unit, 1e-9), limit)

    def first_touch(pose: np.ndarray, d: np.ndarray, step: float, j: int) -> float | None:
        """Largest free step along d (step units) at angle j, or None if free up to the
        limit."""
        free, s = 0.0, 0.0
        while s < limit:
            s = min(s + step, limit)
            if touches(_displacement(cls, joint, d, s, st)[0] @ pose):
                lo, hi = free, s
                while hi - lo > st.resolution_deg:
                    mid = 0.5 * (lo + hi)
                    if touches(_displacement(cls, joint, d, mid, st)[0] @ pose):
                        hi = mid
                    else:
                        lo = mid
                if c2_tree is not None:
                    locate(pose, d, hi, j)
                return lo
            free = s
        return None

    def locate(pose: np.ndarray, d: np.ndarray, s: float, j: int) -> None:
        """Where the follower meets the driver at step s along d at angle j (follower
        frame)."""
        nonlocal n_stops
        m = _displacement(cls, joint, d, s, st)[0] @ pose
        fo.setTransform(fcl.Transform(m[:3, :3], m[:3, 3]))
        res = fcl.CollisionResult()
        fcl.collide(fo, do, fcl.CollisionRequest(num_max_contacts=8, enable_contact=True), res)
        if not res.contacts:
            return
        n_stops += 1
        p = np.linalg.inv(m) @ np.append(np.asarray(res.contacts[0].pos, float), 1.0)
        dist = float(c2_tree.query(p[:3])[0])
        if dist > st.ridge_reach_mm:
            stops.append(
                {
                    "driver_angle_deg": round(360.0 * float(t[j]), 2),
                    "at_follower_mm": [round(float(x), 2) for x in p[:3]],
                    "from_c2_mm": round(dist, 2),
                }
            )

    # the sliding search (module doc), in joint coordinates q = step · direction: per
    # measure, (|q| → the measure, its way out, its limit in step units)
    measures: list[tuple[Any, Any, float]] = []
    if cls == "1R1T":
        slide_lim = st.limit_mm / st.slide_per_deg_mm
        measures = [
            (lambda q: abs(q[1]), lambda q: np.array([0.0, math.copysign(1, q[1])]), st.limit_deg),
            (lambda q: abs(q[0]), lambda q: np.array([math.copysign(1, q[0]), 0.0]), slide_lim),
        ]
        h_slide = st.march_mm / (st.slide_per_deg_mm + per_deg)
    elif cls == "3R":
        measures = [
            (lambda q: float(np.linalg.norm(q)), lambda q: q / np.linalg.norm(q), st.limit_deg)
        ]
        h_slide = st.march_mm / per_deg

    def free_at(q: np.ndarray, pose: np.ndarray) -> bool:
        size = float(np.linalg.norm(q))
        if size == 0.0:
            return not touches(pose)
        m, r_deg, sl_mm = _displacement(cls, joint, q / size, size, st)
        # the search box, a little past the limits (reaching a limit is "not held")
        if abs(r_deg) > st.limit_deg + 1.0 or abs(sl_mm) > st.limit_mm + 0.5:
            return False
        return not touches(m @ pose)

    rot = np.zeros(n)
    slide = np.zeros(n)
    rot_straight = np.zeros(n)
    slide_straight = np.zeros(n)
    held = np.ones(n, bool)
    touching = np.zeros(n, bool)
    escapes: list[dict[str, Any]] = []  # per angle not held: the first free direction
    for j in range(n):
        do.setTransform(fcl.Transform(md[j][:3, :3], md[j][:3, 3]))
        if touches(m2[j]):  # parts already meet at the target pose (see interference)
            touching[j] = True
            continue
        reached: list[np.ndarray] = []
        for d, step in zip(dirs, steps, strict=True):
            s_free = first_touch(m2[j], d, float(step), j)
            if s_free is None:
                _, r_lim, s_lim = _displacement(cls, joint, d, limit, st)
                if held[j]:
                    escapes.append(_escape(cls, t[j], d, r_lim, s_lim))
                held[j] = False
                continue
            reached.append(s_free * d)
            _, r_free, sl_free = _displacement(cls, joint, d, s_free, st)
            rot[j] = max(rot[j], abs(r_free))
            slide[j] = max(slide[j], abs(sl_free))
        rot_straight[j], slide_straight[j] = rot[j], slide[j]
        if not held[j] or not reached or st.slide_starts <= 0:
            continue
        for measure, way_out, lim in measures:
            order = sorted(reached, key=measure, reverse=True)[: st.slide_starts]
            for q0 in order:
                if measure(q0) <= 0.0:
                    continue
                q, escaped = slide_search(
                    q0,
                    lambda q, pose=m2[j]: free_at(q, pose),
                    measure,
                    way_out,
                    min(h_slide, lim),
                    st.slide_resolution_deg,
                    lim,
                    st.slide_iterations,
                )
                size = float(np.linalg.norm(q))
                _, r_q, sl_q = _displacement(cls, joint, q / size, size, st)
                # out to a limit of either measure on the way: not held either
                escaped |= abs(r_q) >= st.limit_deg or abs(sl_q) >= st.limit_mm
                if escaped:
                    if held[j]:
                        esc = _escape(cls, t[j], q / size, r_q, sl_q)
                        escapes.append(esc | {"path": "sliding"})
                    held[j] = False
                    break
                rot[j] = max(rot[j], abs(r_q))
                slide[j] = max(slide[j], abs(sl_q))
            if not held[j]:
                break
    ok = held & ~touching
    out: dict[str, Any] = {
        "angles": n,
        "directions": len(dirs),
        "search": "straight + sliding" if measures and st.slide_starts > 0 else "straight",
        "held_fraction": float(held.mean()),
        "not_held": escapes,
        "touching_at_target_fraction": float(touching.mean()),
        "limit_deg": st.limit_deg,
        "rotation_deg": _stats(rot[ok]),
        "rotation_deg_straight": _stats(rot_straight[ok]),
        "worst_driver_angle_deg": round(360.0 * float(t[int(np.argmax(np.where(ok, rot, -1)))]), 2)
        if ok.any()
        else None,
        "rotation_deg_per_angle": [
            round(float(r), 4) if h else None for r, h in zip(rot, held, strict=True)
        ],
    }
    if cls == "1R1T":
        out["translation_mm"] = _stats(slide[ok])
        out["translation_mm_straight"] = _stats(slide_straight[ok])
        out["limit_mm"] = st.limit_mm
    if c2_tree is not None:
        out["stops"] = n_stops
        out["stops_away_from_ridges"] = len(stops)
        out["stops_away_from_ridges_list"] = stops[:20]
    return out


def _escape(cls: str, t: float, d: np.ndarray, rot_deg: float, slide_mm: float) -> dict[str, Any]:
    """Where and how the follower is free: driver angle and the free displacement."""
    out: dict[str, Any] = {"driver_angle_deg": round(360.0 * float(t), 2)}
    if cls == "3R":
        out["axis"] = [round(float(x), 3) for x in d]
    out["rotation_deg"] = round(float(rot_deg), 3)
    if cls == "1R1T":
        out["slide_mm"] = round(float(slide_mm), 3)
    return out


def _stats(x: np.ndarray) -> dict[str, float | None]:
    if x.size == 0:
        return {"max": None, "p95": None, "median": None}
    return {
        "max": float(x.max()),
        "p95": float(np.percentile(x, 95)),
        "median": float(np.median(x)),
    }
