"""Reading mechanism.json back, and re-sampling its conjugate pairs at any resolution.

Downstream stages (geometry, sim, rig) read `OUT/mechanism.json`; this module is the
one place that turns its pairs back into curves, so every stage agrees with synthesis
on what the curves and normals are.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mpcmech.errors import InputError
from synth.conjugate import N_CTRL_CURVE, N_CTRL_FRAME, PairKinematics, PairSpec
from synth.motion import Motion, motion_from_dict

FORMAT = "mpcmech.mechanism/1"


def load_mechanism(path: str | Path) -> dict[str, Any]:
    """Read OUT/mechanism.json (or a path to the file); InputError on bad input."""
    path = Path(path)
    if path.is_dir():
        path = path / "mechanism.json"
    try:
        data = json.loads(path.read_text())
    except OSError as exc:
        raise InputError(str(path), None, f"cannot read ({exc.strerror or exc})") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(str(path), None, f"not valid JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise InputError(str(path), "format", f"expected {FORMAT!r}")
    for key in ("class", "motion", "driver", "pairs", "metrics"):
        if key not in data:
            raise InputError(str(path), key, "missing field")
    return data


def mechanism_motion(mech: dict[str, Any]) -> Motion:
    """The follower motion stored in mechanism.json (normalized form)."""
    m = mech["motion"]
    data: dict[str, Any] = {
        "name": m["name"],
        "class": m["class"],
        "interpolation": m["interpolation"],
    }
    if m["class"] in ("1R", "1R1T"):
        data["turns"] = m.get("turns", 0)
        cols: dict[str, Any] = {"t": m["t"], "angle_deg": m["angle_deg"]}
        if m["class"] == "1R1T":
            cols["translation_mm"] = m["translation_mm"]
        data["keyframes"] = [
            dict(zip(cols, vals, strict=True)) for vals in zip(*cols.values(), strict=True)
        ]
    else:
        data["keyframes"] = [
            {"t": t, "quat_wxyz": q} for t, q in zip(m["t"], m["quat_wxyz"], strict=True)
        ]
    return motion_from_dict(data, src=m.get("source", "<mechanism>"))


@dataclass(frozen=True)
class PairSamples:
    """One conjugate pair sampled at t_i = i/N, millimetres.

    c2, n2: follower frame (n2 into the follower); c1, n1: driver frame (n1 = the
    same normal, into the follower, seen from the driver); p, n: W.
    t2, t1: unit tangents of c2 (follower frame) and c1 (driver frame).
    """

    t: np.ndarray
    c2: np.ndarray
    n2: np.ndarray
    t2: np.ndarray
    c1: np.ndarray
    n1: np.ndarray
    t1: np.ndarray
    p: np.ndarray
    n: np.ndarray
    z_band: tuple[float, float]


def samples_of(
    kin: PairKinematics,
    x: np.ndarray,
    spec: PairSpec,
    unit_mm: float,
    z_band_mm: tuple[float, float],
) -> PairSamples:
    """One pair's parameters x sampled at kin's samples, in mm (c1, n1, t1 driver frame)."""
    geo = kin.geometry(x, spec)
    n1 = np.einsum("nij,nj->ni", kin.R1T, geo.n[0])
    t1 = geo.t1_local[0] / np.linalg.norm(geo.t1_local[0], axis=1, keepdims=True)
    t2 = geo.c2d[0] / np.linalg.norm(geo.c2d[0], axis=1, keepdims=True)
    return PairSamples(
        t=kin.t,
        c2=geo.c2[0] * unit_mm,
        n2=geo.n2[0],
        t2=t2,
        c1=geo.c1[0] * unit_mm,
        n1=n1,
        t1=t1,
        p=geo.p[0] * unit_mm,
        n=geo.n[0],
        z_band=z_band_mm,
    )


def pair_samples(
    mech: dict[str, Any], n_samples: int = 360, motion: Motion | None = None
) -> list[PairSamples]:
    """Re-sample every pair of a mechanism at N samples (any N)."""
    motion = motion or mechanism_motion(mech)
    unit = float(mech["metrics"].get("unit_mm", 5.0))
    d_x = float(mech["driver"]["axis_point"][0]) / unit
    t = np.arange(n_samples) / n_samples
    kin = PairKinematics(motion.sample(t), d_x, n_samples, unit)
    out = []
    for pair in mech["pairs"]:
        cp = np.asarray(pair["c2_control_points"], dtype=float) / unit
        th = np.asarray(pair["theta_control_points"], dtype=float)
        ref = pair.get("frame_reference_control_points")
        spec = PairSpec(
            band=(pair["z_band"][0] / unit, pair["z_band"][1] / unit),
            axis=tuple(pair.get("frame_axis", (0.0, 0.0, 1.0))),
            winding=int(pair.get("theta_winding", 0)),
            frame_ref=tuple(np.asarray(ref, dtype=float).reshape(-1)) if ref is not None else None,
        )
        if cp.shape != (N_CTRL_CURVE, 3) or (
            ref is not None and np.asarray(ref).shape != (N_CTRL_FRAME, 3)
        ):
            raise InputError("mechanism.json", "pairs", "control point arrays have the wrong shape")
        x = np.concatenate([cp.reshape(-1), th])
        out.append(samples_of(kin, x, spec, unit, (pair["z_band"][0], pair["z_band"][1])))
    return out


def follower_poses(mech: dict[str, Any], t: np.ndarray, motion: Motion | None = None) -> np.ndarray:
    """Target follower poses M2(t) (N,4,4), mm, for any t (fractions of a driver turn)."""
    motion = motion or mechanism_motion(mech)
    return motion.poses(np.asarray(t, dtype=float))


def driver_poses(mech: dict[str, Any], t: np.ndarray) -> np.ndarray:
    """Driver poses (driver frame → W) at t: translation (d_x,0,0), rotation Rz(2πt)."""
    return driver_poses_about(mech["driver"]["axis_point"], t)


def driver_poses_about(axis_point: Any, t: np.ndarray) -> np.ndarray:
    """Driver poses (driver frame → W) at t for a driver axis through axis_point (mm)."""
    t = np.asarray(t, dtype=float).reshape(-1)
    phi = 2 * np.pi * t
    m = np.zeros((t.size, 4, 4))
    c, s = np.cos(phi), np.sin(phi)
    m[:, 0, 0], m[:, 0, 1], m[:, 1, 0], m[:, 1, 1] = c, -s, s, c
    m[:, 2, 2] = 1.0
    m[:, 3, 3] = 1.0
    m[:, :3, 3] = np.asarray(axis_point, dtype=float)
    return m


def relative_poses(mech: dict[str, Any], t: np.ndarray) -> np.ndarray:
    """Follower frame → driver frame at t: D(t)⁻¹ M2(t), (N,4,4)."""
    return np.linalg.inv(driver_poses(mech, t)) @ follower_poses(mech, t)
