"""Do the simulated poses fit the printed parts?

MuJoCo moves the follower by its contact geometry (capsules on the ridges, convex pieces
of the driver); the printed parts are the meshes in OUT/parts/. Where the model lacks
material the print has, the simulated follower goes where the printed one cannot, and
the run's errors (or its jam) are the model's, not the mechanism's. So every recorded
sample of a run is posed with the printed meshes (follower at its simulated pose,
driver at its simulated angle) and their overlap is measured the way `mpcmech check`
measures interference: where the surfaces cross (python-fcl) the overlap volume of the
two solids (manifold3d). Soft contacts penetrate a little, so a small overlap is
expected; above the check's interference limit the model has let the follower into the
print's material — unless the model's own geoms overlap there as deeply: then it is the
soft contact's penetration (MuJoCo's, reported as such), not material the model lacks.
At each sample over the limit the model is put back in the recorded configuration and
every overlapping piece of the printed parts is matched with MuJoCo's contacts: a piece
is the contact's when a contact lies in it and penetrates at least as deep, less
SOFT_TOL_MM (the pieces lie inside the parts by up to 0.03 mm on each side).

Lengths mm, volumes mm³, angles degrees.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from sim.model import BuiltModel
from sim.part_pieces import load_part_mesh
from sim.run import Plant
from synth.geometry.checks import (
    CheckSettings,
    interference,
    may_overlap,
    solid_tiles,
    surface_distance,
)
from synth.geometry.mesh_queries import manifold_of, mesh_object
from synth.mechanism_io import driver_poses

OVERLAP_LIMIT_MM3 = 0.5  # mpcmech check's interference limit
# how much deeper a printed overlap may be than the model's contact there and still be that
# contact's penetration: the pieces fit inside each part to 0.03 mm (part_pieces), twice
SOFT_TOL_MM = 0.06
SOFT_REACH_MM = 0.5  # a contact this far outside a piece's bounds still lies in it


class PrintedParts(NamedTuple):
    """The printed driver and follower as `print_overlap` queries them."""

    driver: Any  # trimesh.Trimesh, driver frame (mm)
    follower: Any  # trimesh.Trimesh, follower frame (mm)
    solids: tuple[Any, Any]  # manifold3d solids (driver, follower)
    tiles: tuple[list, list]  # `checks.solid_tiles` of each, for the overlap volumes
    surfaces: tuple[Any, Any]  # python-fcl BVH objects of each (surface distances)


def printed_parts(mech: dict[str, Any], out_dir: Path) -> PrintedParts | None:
    """The printed parts loaded once for several `print_overlap` calls; None when
    OUT/parts/ has no driver or follower mesh."""
    drv = load_part_mesh(out_dir, mech, "driver")
    fol = load_part_mesh(out_dir, mech, "follower")
    if drv is None or fol is None:
        return None
    solids = (manifold_of(drv), manifold_of(fol))
    size = CheckSettings().tile_mm
    return PrintedParts(
        drv,
        fol,
        solids,
        (solid_tiles(solids[0], size), solid_tiles(solids[1], size)),
        (mesh_object(drv), mesh_object(fol)),
    )


def overlap_pieces(parts: PrintedParts, rel: np.ndarray) -> list[dict[str, Any]]:
    """The pieces of printed driver ∩ printed follower posed by `rel` (follower frame →
    driver frame), one per pair of tiles that overlap: volume (mm³), bounds (2,3) and
    depth (mm) in the driver frame. The depth is the largest distance of a piece's vertex
    from the surface of either part: each vertex lies on one part's surface, inside the
    other (or on a tile's cut, inside both)."""
    a_tiles, b_tiles = parts.tiles
    a_bounds = np.array([[v.min(axis=0), v.max(axis=0)] for _, v in a_tiles])
    out = []
    for tb, vb in b_tiles:
        pv = vb @ rel[:3, :3].T + rel[:3, 3]
        lo, hi = pv.min(axis=0), pv.max(axis=0)
        hit = np.nonzero(np.all((a_bounds[:, 0] < hi) & (a_bounds[:, 1] > lo), axis=1))[0]
        if not len(hit):
            continue
        moved = tb.transform(rel[:3, :4])
        for ia in hit:
            inter = a_tiles[ia][0] ^ moved
            v = inter.volume()
            if v <= 0:
                continue
            verts = np.asarray(inter.to_mesh().vert_properties, float)[:, :3]
            d_drv = surface_distance(None, verts, parts.surfaces[0])
            local = (verts - rel[:3, 3]) @ rel[:3, :3]  # driver frame → follower frame
            d_fol = surface_distance(None, local, parts.surfaces[1])
            out.append(
                {
                    "mm3": float(v),
                    "bounds": np.array(inter.bounding_box(), float).reshape(2, 3),
                    "depth_mm": float(np.maximum(d_drv, d_fol).max()),
                }
            )
    return out


def contact_share(
    pieces: list[dict[str, Any]],
    contacts: tuple[np.ndarray, np.ndarray],
    depth_limit_mm: float,
) -> np.ndarray:
    """(len(pieces),) bool: which overlap pieces are the soft contacts' own penetration — a
    MuJoCo contact (positions (N,3) in the driver frame, depths (N,), mm) lies in the
    piece's bounds (± SOFT_REACH_MM) and penetrates at least its depth less SOFT_TOL_MM.
    A piece deeper than `depth_limit_mm` is never the contact's: a model whose contacts
    let the parts that far into each other is not modelling the print either."""
    pos, depth = contacts
    out = np.zeros(len(pieces), dtype=bool)
    for i, p in enumerate(pieces):
        if p["depth_mm"] > depth_limit_mm:
            continue
        lo, hi = p["bounds"][0] - SOFT_REACH_MM, p["bounds"][1] + SOFT_REACH_MM
        inside = np.all((pos >= lo) & (pos <= hi), axis=1)
        out[i] = bool(np.any(inside & (depth >= p["depth_mm"] - SOFT_TOL_MM)))
    return out


def _beyond_contacts(
    parts: PrintedParts,
    plant: Plant,
    rel: np.ndarray,
    drv_pose: np.ndarray,
    qpos: np.ndarray,
    depth_limit_mm: float,
) -> tuple[float, dict[str, float]]:
    """At one sample (follower → driver frame `rel`, driver → W `drv_pose`, the model's
    recorded `qpos`): the printed overlap volume the model's contacts do not explain (mm³),
    and what they do explain (mm³, deepest piece mm, the model's deepest contact mm)."""
    pieces = overlap_pieces(parts, rel)
    plant.set_configuration(qpos)
    pos, depth = plant.contacts_mm()
    inv = np.linalg.inv(drv_pose)
    share = contact_share(pieces, (pos @ inv[:3, :3].T + inv[:3, 3], depth), depth_limit_mm)
    mine = [p for p, s in zip(pieces, share, strict=True) if s]
    rest = float(sum(p["mm3"] for p, s in zip(pieces, share, strict=True) if not s))
    return rest, {
        "mm3": float(sum(p["mm3"] for p in mine)),
        "depth_mm": float(max((p["depth_mm"] for p in mine), default=0.0)),
        "model_penetration_mm": float(depth.max(initial=0.0)),
    }


def print_overlap(
    mech: dict[str, Any],
    out_dir: Path,
    runs: list[dict[str, Any]],
    max_volumes: int = 72,
    parts: PrintedParts | None = None,
    built: BuiltModel | None = None,
    soft_depth_limit_mm: float = 0.2,
) -> dict[str, Any] | None:
    """Per run: at how many recorded samples the printed follower, at its simulated pose,
    crosses the printed driver, and the overlap volume at up to `max_volumes` of those
    (evenly spread; all of them when fewer). None when OUT/parts/ has no driver or
    follower mesh. `parts`: `printed_parts`' result, if loaded already. `built`: the
    `sim.model.BuiltModel` the runs ran (with their recorded configurations): at a sample
    over the limit the overlap the soft contacts explain (`contact_share`, up to
    `soft_depth_limit_mm` deep: the clearance) is told apart, and only the rest counts
    against the limit."""
    parts = parts or printed_parts(mech, out_dir)
    if parts is None:
        return None
    drv, fol, solids, tiles, _ = parts
    plant = Plant(built) if built is not None else None
    out = []
    for r in runs:
        a = r["_arrays"]
        phi = np.asarray(a["phi"], dtype=float)
        if not len(phi):
            continue
        d = driver_poses(mech, phi / (2 * math.pi))
        rel = np.linalg.inv(d) @ np.asarray(a["sim_pose"])  # follower frame → driver frame
        crossing = np.nonzero(may_overlap(drv, fol, rel, solids=solids))[0]
        idx = crossing
        if len(idx) > max_volumes:
            idx = idx[np.round(np.linspace(0, len(idx) - 1, max_volumes)).astype(int)]
        only = np.zeros(len(rel), dtype=bool)
        only[idx] = True
        vol, loc = interference(tiles[0], tiles[1], rel, only=only)
        computed = only.copy()
        qpos = a.get("qpos")
        soft: dict[int, dict[str, float]] = {}

        def beyond_contacts(i: int, vol=vol, rel=rel, d=d, qpos=qpos, soft=soft) -> float:
            """The overlap at sample i that the model's own contacts do not explain (mm³)."""
            if vol[i] <= OVERLAP_LIMIT_MM3 or plant is None or qpos is None:
                return float(vol[i])
            rest, soft[i] = _beyond_contacts(
                parts, plant, rel[i], d[i], np.asarray(qpos[i]), soft_depth_limit_mm
            )
            return rest

        beyond = {int(i): beyond_contacts(int(i)) for i in idx}
        over = np.array([i for i in idx if beyond[int(i)] > OVERLAP_LIMIT_MM3], dtype=int)
        first = None
        if len(over):
            # the first sample over the limit: the crossing samples between the last
            # measured one under it and the first measured one over it, in order
            lo = idx[idx < over[0]].max(initial=-1)
            between = crossing[(crossing > lo) & (crossing < over[0])]
            first = int(over[0])
            for i in between:
                v, c = interference(tiles[0], tiles[1], rel[i : i + 1])
                vol[i], loc[i] = v[0], c[0]
                computed[i] = True
                beyond[int(i)] = beyond_contacts(int(i))
                if beyond[int(i)] > OVERLAP_LIMIT_MM3:
                    first = int(i)
                    break
        j = int(np.argmax(vol))
        # the deepest overlap the contacts explained (samples where they explained none
        # are not the soft contacts')
        explained = [i for i in soft if soft[i]["mm3"] > 0]
        deepest = max(explained, key=lambda i: soft[i]["depth_mm"], default=None)
        pen = np.asarray(a.get("penetration_mm", []), float)
        out.append(
            {
                "gravity": list(map(float, r["gravity"])),
                "samples": int(len(rel)),
                "samples_crossing": int(len(crossing)),
                "volumes_computed": int(computed.sum()),
                "max_mm3": float(vol[j]),
                "max_at_driver_angle_deg": float(math.degrees(phi[j])) if vol[j] > 0 else None,
                "max_location_mm": loc[j].round(2).tolist() if vol[j] > 0 else None,
                "computed_over_limit": int((vol > OVERLAP_LIMIT_MM3).sum()),
                # over the limit, but the model's own geoms overlap there as deeply: the
                # soft contacts' penetration, not material the model lacks
                "over_limit_by_soft_contacts": int(
                    sum(1 for i in soft if beyond[i] <= OVERLAP_LIMIT_MM3)
                ),
                "soft_contact_max_depth_mm": (
                    soft[deepest]["depth_mm"] if deepest is not None else None
                ),
                "soft_contact_max_depth_at_driver_angle_deg": (
                    float(math.degrees(phi[deepest])) if deepest is not None else None
                ),
                "max_contact_penetration_mm": float(pen.max()) if len(pen) else None,
                # the model holds up to here: from this sample on its follower has gone
                # where the printed one cannot, and what follows is not the print's
                "first_over_limit_at_driver_angle_deg": (
                    float(math.degrees(phi[first])) if first is not None else None
                ),
                "first_over_limit_mm3": float(vol[first]) if first is not None else None,
                "first_over_limit_beyond_contacts_mm3": (
                    beyond.get(first) if first is not None else None
                ),
                "first_over_limit_location_mm": (
                    loc[first].round(2).tolist() if first is not None else None
                ),
            }
        )
    return {
        "method": (
            "printed follower at the simulated pose against the printed driver at the"
            " simulated angle: fcl surface crossing at every recorded sample, manifold3d"
            " overlap volume at up to max_volumes of the crossing ones; over the limit, the"
            " pieces where a MuJoCo contact in the recorded configuration penetrates as deep"
            f" (less {SOFT_TOL_MM} mm) are the soft contacts' and do not count"
        ),
        "limit_mm3": OVERLAP_LIMIT_MM3,
        "soft_depth_limit_mm": soft_depth_limit_mm,
        "soft_tolerance_mm": SOFT_TOL_MM,
        "max_volumes": max_volumes,
        "runs": out,
    }
