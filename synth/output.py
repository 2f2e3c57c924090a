"""Writing a synthesis result: mechanism.json (DESIGN.md contract) and plots."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from synth.closure import hull_signed_distance, projected_normals
from synth.conjugate import N_CTRL_FRAME, PairKinematics
from synth.facing import loop_extent_mm, mixed_facing_fraction
from synth.friction import DEFAULT_FRICTION, lock_summary
from synth.mechanism_io import pair_samples, relative_poses
from synth.motion import Motion
from synth.play import clearance_play
from synth.reach import reach_closure
from synth.search import SearchResult, SearchSettings, carved_alive
from synth.undercut import carved_closure

FORMAT = "mpcmech.mechanism/1"
JOINT_TYPES = {"1R": "revolute", "1R1T": "cylindrical", "3R": "ball"}


def contact_table(motion: Motion, result: SearchResult, settings: SearchSettings) -> dict[str, Any]:
    """The sampled contact table of DESIGN.md, in millimetres (N = settings.samples)."""
    n = settings.samples
    u = settings.unit_mm
    kin = PairKinematics(motion.sample(np.arange(n) / n), result.d_x, n, u)
    ps, ns, c1s, c2s, t1s, t2s = [], [], [], [], [], []
    for pair in result.pairs:
        c = pair.candidate
        geo = kin.geometry(c.x, c.spec)
        ps.append(geo.p[0] * u)
        ns.append(geo.n[0])
        c1s.append(geo.c1[0] * u)
        c2s.append(geo.c2[0] * u)
        t1s.append(geo.T1[0] / np.linalg.norm(geo.T1[0], axis=1, keepdims=True))
        t2s.append(geo.T2[0] / np.linalg.norm(geo.T2[0], axis=1, keepdims=True))
    p = np.stack(ps)
    nn = np.stack(ns)
    g = projected_normals(motion.cls, np.transpose(p, (1, 0, 2)), np.transpose(nn, (1, 0, 2)))
    dist = hull_signed_distance(g)
    poses = kin.motion.poses()
    return {
        "t": kin.t.tolist(),
        "driver_angle_rad": (2.0 * math.pi * kin.t).tolist(),
        "follower_pose": poses.tolist(),
        "p": p.tolist(),
        "n": nn.tolist(),
        "c1": np.stack(c1s).tolist(),
        "c2": np.stack(c2s).tolist(),
        "T1_unit": np.stack(t1s).tolist(),
        "T2_unit": np.stack(t2s).tolist(),
        "dist": dist.tolist(),
    }


def mechanism_dict(
    motion: Motion, result: SearchResult, settings: SearchSettings
) -> dict[str, Any]:
    """mechanism.json content (DESIGN.md); lengths in mm, angles in radians."""
    u = settings.unit_mm
    pairs = []
    for pair in result.pairs:
        c = pair.candidate
        spec = c.spec
        pairs.append(
            {
                "c2_control_points": (c.control_points * u).tolist(),
                "theta_control_points": c.theta_control_points.tolist(),
                "z_band": [spec.band[0] * u, spec.band[1] * u],
                # How θ becomes n (synth/conjugate.py): θ(t) = B-spline(t) + 2π·winding·t,
                # n2 = N cos θ + B sin θ, N = projection of the frame reference field (a
                # closed cubic B-spline, 16 control points, unitless) on the normal plane.
                "theta_winding": spec.winding,
                "frame_reference_control_points": (
                    np.asarray(spec.frame_ref).reshape(N_CTRL_FRAME, 3).tolist()
                    if spec.frame_ref is not None
                    else None
                ),
                "frame_axis": list(spec.axis),
                "torque_sign": spec.torque_sign,
                "axial_sign": spec.axial_sign,
                "energies": c.terms | {"energy": c.energy},
                "max_abs_n_dot_T1": c.max_abs_n_dot_t1,
            }
        )
    samples = contact_table(motion, result, settings) if result.pairs else {}
    dist = np.asarray(samples.get("dist", [math.inf]))
    vt = float(np.mean(dist < -settings.epsilon)) if result.pairs else 0.0
    md = float(np.max(dist)) if result.pairs else math.inf
    max_ndt = 0.0
    if result.pairs:
        nn = np.asarray(samples["n"])
        t1 = np.asarray(samples["T1_unit"])
        max_ndt = float(np.max(np.abs(np.sum(nn * t1, axis=-1))))
    data = {
        "format": FORMAT,
        "status": "ok" if result.ok else "failed",
        "reason": result.reason,
        "class": motion.cls,
        "units": "mm",
        "motion": motion.to_json(),
        "driver": {"axis_point": [result.d_x * u, 0.0, 0.0], "axis_dir": [0.0, 0.0, 1.0]},
        "follower_joint": {
            "type": JOINT_TYPES[motion.cls],
            "center": [0.0, 0.0, 0.0],
            "axis": [0.0, 0.0, 1.0],
        },
        "pairs": pairs,
        "metrics": {
            "K": result.K,
            "d_x": result.d_x * u,
            "E_valiTime": vt,
            "E_maxDist": md if math.isfinite(md) else None,
            "epsilon": settings.epsilon,
            "max_abs_n_dot_t1": max_ndt,
            "seconds": result.seconds,
            "seed": settings.seed,
            "samples": settings.samples,
            "unit_mm": u,
            "search_log": result.log,
        },
        "samples": samples,
    }
    if result.pairs:
        # Which designed contacts the follower's own motion carves away, and form
        # closure with the rest (synth.undercut): what the printed pair can really do.
        carved = carved_closure(data, n_samples=settings.samples, epsilon=settings.epsilon)
        if settings.reach_aware:
            # and which of those the follower's sweep closes in (synth.reach): the search
            # counted only the others, and so does the play below
            t = np.arange(settings.samples) / settings.samples
            g = np.linalg.inv(relative_poses(data, t))
            carved["reach"] = reach_closure(
                motion.cls, pair_samples(data, settings.samples), g, carved, settings.epsilon
            )
        data["metrics"]["carved"] = carved
        # [K][N]: whether contact k at t_i is on the printed (carved) driver. The form
        # closure of metrics.carved relies on those whose crest the follower's ridge does
        # not bury either (`carved["alive"]`). A key beyond DESIGN.md's table
        # (additive): consumers that ignore it see the designed contacts as before.
        data["samples"]["engaged"] = carved["driver_kept"]
        # the play the default 0.2 mm clearance leaves with those contacts (synth.play):
        # the orientation error a printed mechanism can show under any load
        play = clearance_play(data, 0.2, np.asarray(carved_alive(carved), dtype=bool))
        data["metrics"]["play_at_0.2mm"] = {
            k: v for k, v in play.items() if k != "rotation_deg_per_sample"
        }
        # can a contact wedge by friction (synth.friction)? at the sim's default μ
        data["metrics"]["friction_lock"] = lock_summary(
            motion.cls,
            np.asarray(data["samples"]["p"], dtype=float),
            np.asarray(data["samples"]["n"], dtype=float),
            DEFAULT_FRICTION,
        )
        # does each c2 loop face one way round (synth.facing)? a printed ridge needs it
        loops = pair_samples(data, settings.samples)
        data["metrics"]["facing"] = {
            "mixed_fraction": [mixed_facing_fraction(ps.c2, ps.n2, ps.t2) for ps in loops],
            "width_mm": [loop_extent_mm(ps.c2)[1] for ps in loops],
        }
    data["metrics"]["arm_min_mm"] = settings.candidate.arm_min_mm
    data["metrics"]["arm_target_mm"] = settings.candidate.arm_target_mm
    data["metrics"]["arm_weight"] = settings.candidate.arm_weight
    data["metrics"]["radius_min_mm"] = settings.candidate.radius_min_mm
    data["metrics"]["c1_radius_max_mm"] = settings.candidate.c1_radius_max_mm
    data["metrics"]["gamma0_deg"] = math.degrees(settings.candidate.gamma0)
    data["metrics"]["loop_length_units"] = [
        settings.candidate.length_min,
        settings.candidate.length_max,
    ]
    return data


def write_mechanism(out: Path, data: dict[str, Any]) -> Path:
    """Write OUT/mechanism.json atomically (a reader never sees a half file)."""
    out.mkdir(parents=True, exist_ok=True)
    path = out / "mechanism.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1, allow_nan=False))
    tmp.replace(path)
    return path


def write_plots(out: Path, data: dict[str, Any]) -> list[Path]:
    """dist(t) with ε marked, and the projected-normal hull at the worst sample."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.spatial import ConvexHull, QhullError

    plots = out / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    s = data["samples"]
    if not s:
        return []
    t = np.asarray(s["t"])
    dist = np.asarray(s["dist"])
    eps = data["metrics"]["epsilon"]
    written = []
    fig, ax = plt.subplots(figsize=(7, 3.2))
    ax.plot(t, dist, lw=1.5, label="dist(t)")
    ax.axhline(-eps, color="r", ls="--", lw=1, label=f"−ε = {-eps:g}")
    ax.axhline(0, color="k", lw=0.5)
    worst = int(np.argmax(dist))
    ax.plot(t[worst], dist[worst], "ro", ms=5)
    ax.set_xlabel("t (fraction of a driver turn)")
    ax.set_ylabel("signed hull distance")
    m = data["metrics"]
    ax.set_title(
        f"{data['class']} K={m['K']}  E_valiTime={m['E_valiTime']:.3f}  "
        f"E_maxDist={m['E_maxDist']:.3f}"
    )
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path = plots / "dist.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)

    p = np.asarray(s["p"])[:, worst]
    n = np.asarray(s["n"])[:, worst]
    g = projected_normals(data["class"], p, n)
    d = g.shape[1]
    fig = plt.figure(figsize=(4.5, 4.5))
    if d == 3:
        ax3 = fig.add_subplot(projection="3d")
        ax3.scatter(*g.T, c="C0")
        try:
            hull = ConvexHull(g)
            ax3.plot_trisurf(
                g[:, 0], g[:, 1], g[:, 2], triangles=hull.simplices, alpha=0.25, color="r"
            )
        except QhullError:
            pass
        ax3.scatter([0], [0], [0], c="g", s=40)
        ax3.set_xlabel("x")
        ax3.set_ylabel("y")
        ax3.set_zlabel("z")
    else:
        ax2 = fig.add_subplot()
        if d == 1:
            g = np.concatenate([g, np.zeros_like(g)], axis=1)
            ax2.plot(g[:, 0], g[:, 1], "o")
            ax2.plot([g[:, 0].min(), g[:, 0].max()], [0, 0], "r-", alpha=0.5)
        else:
            ax2.plot(g[:, 0], g[:, 1], "o")
            try:
                hull = ConvexHull(g)
                v = np.r_[hull.vertices, hull.vertices[:1]]
                ax2.fill(g[v, 0], g[v, 1], color="r", alpha=0.25)
            except QhullError:
                pass
        ax2.plot([0], [0], "g+", ms=12)
        ax2.set_aspect("equal")
        ax2.set_xlabel("n·z" if data["class"] == "1R1T" else "sign((p×n)·z)")
        if data["class"] == "1R1T":
            ax2.set_ylabel("(p×n)·z")
    fig.suptitle(f"projected normals at t = {t[worst]:.3f} (dist {dist[worst]:.3f})", fontsize=9)
    path = plots / "hull_worst.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    written.append(path)
    return written
