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
print's material.

Lengths mm, volumes mm³, angles degrees.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from sim.part_pieces import load_part_mesh
from synth.geometry.checks import CheckSettings, interference, may_overlap, solid_tiles
from synth.geometry.mesh_queries import manifold_of
from synth.mechanism_io import driver_poses

OVERLAP_LIMIT_MM3 = 0.5  # mpcmech check's interference limit


class PrintedParts(NamedTuple):
    """The printed driver and follower as `print_overlap` queries them."""

    driver: Any  # trimesh.Trimesh, driver frame (mm)
    follower: Any  # trimesh.Trimesh, follower frame (mm)
    solids: tuple[Any, Any]  # manifold3d solids (driver, follower)
    tiles: tuple[list, list]  # `checks.solid_tiles` of each, for the overlap volumes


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
        drv, fol, solids, (solid_tiles(solids[0], size), solid_tiles(solids[1], size))
    )


def print_overlap(
    mech: dict[str, Any],
    out_dir: Path,
    runs: list[dict[str, Any]],
    max_volumes: int = 72,
    parts: PrintedParts | None = None,
) -> dict[str, Any] | None:
    """Per run: at how many recorded samples the printed follower, at its simulated pose,
    crosses the printed driver, and the overlap volume at up to `max_volumes` of those
    (evenly spread; all of them when fewer). None when OUT/parts/ has no driver or
    follower mesh. `parts`: `printed_parts`' result, if loaded already."""
    parts = parts or printed_parts(mech, out_dir)
    if parts is None:
        return None
    drv, fol, solids, tiles = parts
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
        over = idx[vol[idx] > OVERLAP_LIMIT_MM3]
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
                if v[0] > OVERLAP_LIMIT_MM3:
                    first = int(i)
                    break
        j = int(np.argmax(vol))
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
                # the model holds up to here: from this sample on its follower has gone
                # where the printed one cannot, and what follows is not the print's
                "first_over_limit_at_driver_angle_deg": (
                    float(math.degrees(phi[first])) if first is not None else None
                ),
                "first_over_limit_mm3": float(vol[first]) if first is not None else None,
                "first_over_limit_location_mm": (
                    loc[first].round(2).tolist() if first is not None else None
                ),
            }
        )
    return {
        "method": (
            "printed follower at the simulated pose against the printed driver at the"
            " simulated angle: fcl surface crossing at every recorded sample, manifold3d"
            " overlap volume at up to max_volumes of the crossing ones"
        ),
        "limit_mm3": OVERLAP_LIMIT_MM3,
        "max_volumes": max_volumes,
        "runs": out,
    }
