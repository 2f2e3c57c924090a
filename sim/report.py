"""OUT/sim/ report: summary.json and PNG plots (matplotlib, no display needed)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from mpcmech import jsonio  # noqa: E402
from sim.run import rotation_angle_deg  # noqa: E402


def _label(g: list[float]) -> str:
    return "g = (" + ", ".join(f"{x:+.2f}" for x in g) + ") m/s²"


def _coords(cls: str, poses: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Plot coordinates of follower poses: angle (deg) [+ slide (mm)] or rotation vector."""
    if cls in ("1R", "1R1T"):
        ang = np.degrees(np.unwrap(np.arctan2(poses[:, 1, 0], poses[:, 0, 0])))
        if cls == "1R":
            return ang[:, None], ["follower angle (deg)"]
        return np.stack([ang, poses[:, 2, 3]], axis=1), ["follower angle (deg)", "slide (mm)"]

    rv = np.degrees(Rotation.from_matrix(poses[:, :3, :3]).as_rotvec())
    return rv, ["rotvec x (deg)", "rotvec y (deg)", "rotvec z (deg)"]


def write_plots(out: Path, cls: str, runs: list[dict[str, Any]], torque_limit: float) -> list[str]:
    """trajectory.png, error.png, torque.png; returns the file names."""
    out.mkdir(parents=True, exist_ok=True)
    files = []
    # target vs simulated trajectory, over the driver angle
    first = runs[0]["_arrays"]
    ct, names = _coords(cls, first["target_pose"])
    fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.6 * len(names)), squeeze=False)
    for j, name in enumerate(names):
        ax = axes[j, 0]
        for r in runs:
            a = r["_arrays"]
            cs, _ = _coords(cls, a["sim_pose"])
            ax.plot(np.degrees(a["phi"]), cs[:, j], lw=0.8, label="sim, " + _label(r["gravity"]))
        a = first
        ax.plot(np.degrees(a["phi"]), ct[:, j], "k--", lw=1.0, label="target")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[-1, 0].set_xlabel("driver angle (deg)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("follower: target vs simulated, at the same driver angle")
    fig.tight_layout()
    fig.savefig(out / "trajectory.png", dpi=110)
    plt.close(fig)
    files.append("trajectory.png")
    # error vs driver angle
    fig, axes = plt.subplots(2, 1, figsize=(8, 5.2), sharex=True)
    for r in runs:
        a = r["_arrays"]
        x = np.degrees(a["phi"])
        axes[0].plot(x, a["orientation_error_deg"], lw=0.8, label=_label(r["gravity"]))
        axes[1].plot(x, a["translation_error_mm"], lw=0.8)
    axes[0].set_ylabel("orientation error (deg)")
    axes[1].set_ylabel("translation error (mm)")
    axes[1].set_xlabel("driver angle (deg)")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "error.png", dpi=110)
    plt.close(fig)
    files.append("error.png")
    # torque vs driver angle
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for r in runs:
        a = r["_arrays"]
        ax.plot(np.degrees(a["phi"]), a["torque"], lw=0.8, label=_label(r["gravity"]))
    for s in (-1, 1):
        ax.axhline(s * torque_limit, color="r", ls=":", lw=0.8)
    ax.set_xlabel("driver angle (deg)")
    ax.set_ylabel("servo torque (N·m)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "torque.png", dpi=110)
    plt.close(fig)
    files.append("torque.png")
    files.append(write_series(out, runs))
    return files


SERIES_FILE = "trajectory.csv"


def write_series(out: Path, runs: list[dict[str, Any]]) -> str:
    """`trajectory.csv`: every recorded sample of every gravity run, one row each (the error
    series the rig report puts beside its measurement). Columns: `run` (index into
    summary.json `runs`), `gravity_x/y/z` (m/s²), `driver_angle_deg` (unwrapped, as
    driven), `motion_t` (motion time in [0, 1)), `orientation_error_deg`,
    `translation_error_mm`, `driver_torque_nm`, `pairs_in_contact`, `contacts_pair_<k>`
    (active contacts of pair k), then the simulated follower pose (follower frame → W):
    `follower_x/y/z_mm` and the unit quaternion `follower_qw/qx/qy/qz`, and last
    `contact_penetration_mm` (the deepest driver–follower contact, MuJoCo's soft contacts;
    empty for runs recorded without it). Returns the file name."""
    import csv

    def contacts(a: dict[str, Any]) -> np.ndarray:
        c = np.asarray(a["contacts"], dtype=int)
        return c.reshape(len(a["phi"]), -1) if c.size else np.zeros((len(a["phi"]), 0), int)

    k = max((contacts(r["_arrays"]).shape[1] for r in runs), default=0)
    head = ["run", "gravity_x", "gravity_y", "gravity_z", "driver_angle_deg", "motion_t",
            "orientation_error_deg", "translation_error_mm", "driver_torque_nm",
            "pairs_in_contact"] + [f"contacts_pair_{j + 1}" for j in range(k)] + [
            "follower_x_mm", "follower_y_mm", "follower_z_mm",
            "follower_qw", "follower_qx", "follower_qy", "follower_qz",
            "contact_penetration_mm"]  # fmt: skip
    with open(out / SERIES_FILE, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(head)
        for i, r in enumerate(runs):
            a = r["_arrays"]
            con = contacts(a)
            pose = np.asarray(a["sim_pose"]).reshape(-1, 4, 4)
            quat = Rotation.from_matrix(pose[:, :3, :3]).as_quat()[:, [3, 0, 1, 2]]
            pen = a.get("penetration_mm")
            for j in range(len(a["phi"])):
                c = [int(v) for v in con[j]]
                w.writerow(
                    [i, *(repr(float(g)) for g in r["gravity"])]
                    + [repr(float(x)) for x in (
                        math.degrees(a["phi"][j]), a["t"][j], a["orientation_error_deg"][j],
                        a["translation_error_mm"][j], a["torque"][j])]
                    + [sum(v > 0 for v in c), *c, *([0] * (k - len(c)))]
                    + [repr(float(x)) for x in (*pose[j, :3, 3], *quat[j])]
                    + [repr(float(pen[j])) if pen is not None else ""]
                )  # fmt: skip
    return SERIES_FILE


def _clean(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items() if not k.startswith("_")}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, np.floating | float):
        return None if not math.isfinite(float(x)) else float(x)
    if isinstance(x, np.integer):
        return int(x)
    return x


def summary(
    runs: list[dict[str, Any]],
    model_info: dict[str, Any],
    geometry_info: dict[str, Any],
    extra: dict[str, Any],
) -> dict[str, Any]:
    """summary.json content (DESIGN.md keys + per-run detail)."""
    worst = lambda key: max((r[key] for r in runs if r[key] == r[key]), default=math.nan)
    rtf = [r["real_time_factor"] for r in runs]
    # the model's own failures first: where the model is not the print, what the runs
    # report beyond that is not the print's either (mpcmech sim names the first)
    failures = extra.pop("geometry_failures", [])
    failures += [f"{_label(r['gravity'])}: {f}" for r in runs for f in r["failures"]]
    return _clean(
        {
            "pass": not failures,
            "failures": failures,
            "max_orientation_error_deg": worst("max_orientation_error_deg"),
            "max_translation_error_mm": worst("max_translation_error_mm"),
            "jam": any(r["jam"] for r in runs),
            "periods": runs[0]["periods"],
            "rpm": runs[0]["rpm"],
            "gravity": [r["gravity"] for r in runs],
            "real_time_factor": float(min(rtf)) if rtf else math.nan,
            "runs": runs,
            "model": model_info,
            "collision_geometry": geometry_info,
            **extra,
        }
    )


def write_summary(out: Path, data: dict[str, Any]) -> Path:
    out.mkdir(parents=True, exist_ok=True)
    path = out / "summary.json"
    path.write_text(jsonio.dumps(data, indent=2) + "\n")
    return path


__all__ = [
    "against_printed_play",
    "check_results",
    "rotation_angle_deg",
    "summary",
    "undriven_driver",
    "write_plots",
    "write_series",
    "write_summary",
]


def check_results(check_json: Path) -> dict[str, Any] | None:
    """`results` of OUT/check.json (`mpcmech check`), or None when it is missing."""
    if not check_json.is_file():
        return None
    return json.loads(check_json.read_text()).get("results", {})


def undriven_driver(results: dict[str, Any] | None) -> dict[str, Any] | None:
    """From `mpcmech check` results (`check_results`, `integrity.driver`): when the
    printed driver is in more than one body, how much of it is on the body the servo's
    flange is on and how much is not (the model turns the whole part as one body). None
    without results or when the driver is one body."""
    d = (results or {}).get("integrity", {}).get("driver")
    if not d or d.get("bodies", 1) <= 1 or "not_driven_mm3" not in d:
        return None
    total = d["driven_body_mm3"] + d["not_driven_mm3"]
    return {
        "bodies": d["bodies"],
        "driven_mm3": d["driven_body_mm3"],
        "not_driven_mm3": d["not_driven_mm3"],
        "not_driven_fraction": d["not_driven_mm3"] / total if total > 0 else 0.0,
    }


def against_printed_play(
    results: dict[str, Any] | None, runs: list[dict[str, Any]]
) -> dict[str, Any] | None:
    """The simulated orientation error against the printed parts' own play
    (`mpcmech check` `results.printed_play`, `check_results`): an error within
    that play is what the print can show too. Beyond it is not proof of a model error:
    the printed play is a lower bound (straight out from the target pose, then sliding
    along the walls from the farthest stop), and the follower can reach farther
    (`sim.print_overlap` says whether the simulated poses fit the print)."""
    pp = (results or {}).get("printed_play")
    if not pp or not pp.get("rotation_deg_per_angle"):
        return None
    per = np.array([np.inf if v is None else v for v in pp["rotation_deg_per_angle"]], float)
    grid = 360.0 * np.arange(len(per)) / len(per)
    out_runs = []
    for r in runs:
        a = r.get("_arrays")
        if a is None or not len(a["phi"]):
            continue
        phi = np.mod(np.degrees(a["phi"]), 360.0)
        # periodic linear interpolation of the play between the check's angles
        play = np.interp(phi, np.append(grid, 360.0), np.append(per, per[0]))
        beyond = a["orientation_error_deg"] - play
        out_runs.append(
            {
                "gravity": r["gravity"],
                "fraction_within_printed_play": float(np.mean(beyond <= 0.0)),
                "max_beyond_printed_play_deg": float(max(0.0, np.nanmax(beyond))),
                "first_beyond_at_driver_angle_deg": float(phi[np.argmax(beyond > 0.0)])
                if (beyond > 0.0).any()
                else None,
            }
        )
    return {
        "source": "check.json results.printed_play",
        "rotation_deg": pp.get("rotation_deg"),
        "held_fraction": pp.get("held_fraction"),
        "runs": out_runs,
    }
