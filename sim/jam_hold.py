"""What holds a jammed follower, read off the driver's contacts at the jam.

A driver stopped at its torque limit is held by the follower; the question is whether
the contacts it presses could hold the follower with *no net push on its joint* — then
no driver torque frees it. Each contact i pushes the follower's joint with the
generalized force Jᵢᵀ(λᵢ nᵢ + tᵢ) (N·m about a hinge or the ball's pivot, N along a
slide), its friction force tᵢ inside the cone |tᵢ| ≤ μ λᵢ (an 8-sided pyramid here).
`lock_friction` finds, by linear programs and bisection on μ, the least friction μ* at
which some λ ≥ 0, Σλ = 1, gives a zero sum. Against the model's μ:

- **clamp** (μ* = 0): the normals alone balance — the follower is squeezed between
  faces that the driver's turn brings together, friction or not;
- **wedge** (0 < μ* ≤ μ, several pairs): squeezed between pairs whose pushes are
  nearly opposite, friction keeps it from sliding out — the self-locking wedge of a peg
  in a hole;
- **friction lock** (0 < μ* ≤ μ, one pair whose push angle is inside the friction
  cone, `synth.friction.push_angle_deg`): it presses into the joint and friction holds
  what the normal force cannot turn;
- **overload** (μ* > μ): the contacts cannot hold the follower by themselves; the load
  (inertia, gravity, the joint) needs more than the servo has.

`holding_share` is the normal-force share per designed pair (ridge) in one holding
combination at the model's μ: which contacts do it.
"""

from __future__ import annotations

import math
from typing import Any

import mujoco
import numpy as np
from scipy.optimize import linprog

from synth.friction import friction_angle_deg, push_angle_deg


def contact_pushes(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    follower_body: int,
    driver_body: int,
    cls: str,
    pair_of_geom: np.ndarray | None = None,
) -> list[dict[str, Any]]:
    """Every contact between the driver and follower bodies that carries a normal force:
    the force (N), position in W (mm), the unit normal pushing the follower, its push
    angle (deg), the follower geom's designed pair (or None), and the generalized forces
    on the follower's dofs of a unit force along the normal and the two tangents."""
    # the follower body's own joints' dofs (its parent is the world)
    adr = int(model.body_dofadr[follower_body])
    dofs = np.arange(adr, adr + int(model.body_dofnum[follower_body]))
    jacp = np.zeros((3, model.nv))
    f6 = np.zeros(6)
    out = []
    for i in range(data.ncon):
        con = data.contact[i]
        g0, g1 = int(con.geom[0]), int(con.geom[1])
        b0, b1 = int(model.geom_bodyid[g0]), int(model.geom_bodyid[g1])
        if {b0, b1} != {follower_body, driver_body}:
            continue
        mujoco.mj_contactForce(model, data, i, f6)
        if f6[0] <= 0.0:
            continue
        # the frame's first row points from geom 0 to geom 1; the normal force pushes
        # them apart, so on the follower along +n if it is geom 1
        sign = 1.0 if b1 == follower_body else -1.0
        frame = np.asarray(con.frame).reshape(3, 3)
        gf = g1 if b1 == follower_body else g0
        mujoco.mj_jac(model, data, jacp, None, con.pos, follower_body)
        jf = jacp[:, dofs]
        pos_mm = np.array(con.pos) * 1000.0
        pair = None
        if pair_of_geom is not None and pair_of_geom[gf] >= 0:
            pair = int(pair_of_geom[gf])
        out.append(
            {
                "force_n": float(f6[0]),
                "position_mm": pos_mm,
                "normal": sign * frame[0],
                "push_angle_deg": float(push_angle_deg(cls, pos_mm, sign * frame[0])),
                "pair": pair,
                "normal_g": jf.T @ (sign * frame[0]),
                "tangent_g": np.array([jf.T @ frame[1], jf.T @ frame[2]]),
            }
        )
    return out


def _key(p: dict[str, Any]) -> str:
    return "printed" if p["pair"] is None else str(p["pair"])


def _pairs_of(pushes: list[dict[str, Any]]) -> dict[str, float]:
    """Normal force (N) per designed pair ('printed' for pieces of no pair), largest first."""
    out: dict[str, float] = {}
    for p in pushes:
        out[_key(p)] = out.get(_key(p), 0.0) + p["force_n"]
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _edges(pushes: list[dict[str, Any]], sides: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """Generalized forces of each contact's unit normal force (N, ndof) and of its
    friction-pyramid edges per unit μ (N, sides, ndof)."""
    n = np.array([p["normal_g"] for p in pushes])
    e = np.array([p["tangent_g"] for p in pushes])  # (N, 2, ndof)
    a = 2 * np.pi * np.arange(sides) / sides
    d = np.cos(a)[None, :, None] * e[:, None, 0] + np.sin(a)[None, :, None] * e[:, None, 1]
    return n, d


def _holds(n: np.ndarray, d: np.ndarray, mu: float) -> np.ndarray | None:
    """Normal-force shares λ (Σ λ = 1) of contacts that, with friction μ, push the
    follower's joint with zero net generalized force, or None if none exist (LP)."""
    nc, ns, nd = d.shape
    # unknowns: λ (nc), β (nc·ns) ≥ 0; Σ_i λ_i n_i + Σ_ik β_ik d_ik = 0, Σ λ = 1,
    # Σ_k β_ik ≤ μ λ_i (the friction force inside the pyramid of half-width μ λ_i)
    a_eq = np.zeros((nd + 1, nc + nc * ns))
    a_eq[:nd, :nc] = n.T
    a_eq[:nd, nc:] = d.reshape(nc * ns, nd).T
    a_eq[nd, :nc] = 1.0
    b_eq = np.zeros(nd + 1)
    b_eq[nd] = 1.0
    a_ub = np.zeros((nc, nc + nc * ns))
    a_ub[np.arange(nc), np.arange(nc)] = -mu
    for i in range(nc):
        a_ub[i, nc + i * ns : nc + (i + 1) * ns] = 1.0
    # scale the equalities: generalized forces in N·m and N, on one footing
    scale = np.maximum(np.abs(n).max(axis=0), 1e-12)
    a_eq[:nd] /= scale[:, None]
    res = linprog(
        np.zeros(nc + nc * ns),
        A_ub=a_ub,
        b_ub=np.zeros(nc),
        A_eq=a_eq,
        b_eq=b_eq,
        bounds=(0, None),
        method="highs",
    )
    return res.x[:nc] if res.status == 0 else None


def lock_friction(n: np.ndarray, d: np.ndarray, mu_max: float = 2.0, tol: float = 0.005) -> float:
    """The least friction coefficient at which the contacts (`_edges`) can hold the
    follower with no net push on its joint (bisection on `_holds`); inf above `mu_max`."""
    if _holds(n, d, 0.0) is not None:
        return 0.0
    if _holds(n, d, mu_max) is None:
        return math.inf
    lo, hi = 0.0, mu_max
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _holds(n, d, mid) is not None else (mid, hi)
    return hi


def jam_hold(
    model: mujoco.MjModel,
    data: mujoco.MjData,
    follower_body: int,
    driver_body: int,
    cls: str,
    mu: float,
    pair_of_geom: np.ndarray | None = None,
    min_share: float = 0.01,
) -> dict[str, Any]:
    """Classify what holds the follower in the current contacts (see the module doc):
    `kind` is 'clamp', 'wedge', 'friction lock', 'overload' or 'no contact', with the numbers
    behind it (JSON-ready). Contacts carrying less than `min_share` of the largest
    normal force are left out."""
    phi = friction_angle_deg(mu)
    pushes = contact_pushes(model, data, follower_body, driver_body, cls, pair_of_geom)
    if pushes:
        top = max(p["force_n"] for p in pushes)
        pushes = [p for p in pushes if p["force_n"] >= min_share * top]
    if not pushes:
        return {"kind": "no contact", "friction_angle_deg": phi}
    total = sum(p["force_n"] for p in pushes)
    n, d = _edges(pushes)
    mu_lock = lock_friction(n, d)
    out: dict[str, Any] = {
        "friction": mu,
        "friction_angle_deg": phi,
        "contacts": len(pushes),
        "normal_force_n": total,
        "pairs_n": {k: round(v, 2) for k, v in _pairs_of(pushes).items()},
        # the least μ at which these contacts hold the follower with no net push (None:
        # above 2, the bisection's top)
        "lock_friction": None if math.isinf(mu_lock) else mu_lock,
    }
    if mu_lock > mu:
        out["kind"] = "overload"
        return out
    lam = _holds(n, d, mu)
    assert lam is not None
    share: dict[str, float] = {}
    for p, w in zip(pushes, lam, strict=True):
        share[_key(p)] = share.get(_key(p), 0.0) + float(w)
    holding = {k: round(v, 3) for k, v in sorted(share.items(), key=lambda kv: -kv[1]) if v > 0.01}
    out["holding_share"] = holding
    key = next(iter(holding))
    sel = [p for p in pushes if _key(p) == key]
    beta = sum(p["push_angle_deg"] * p["force_n"] for p in sel) / sum(p["force_n"] for p in sel)
    if mu_lock == 0.0:
        out["kind"] = "clamp"  # the normals alone balance: no friction needed
    elif holding[key] > 0.99 and beta < phi:
        out["kind"] = "friction lock"  # one pair pushing into the joint
        out["push_angle_deg"] = beta
    else:
        out["kind"] = "wedge"  # squeezed between pairs; friction keeps it there
    return out


def hold_note(hold: dict[str, Any]) -> str:
    """A clause for the jam message saying what holds the follower (empty if nothing
    touches)."""
    kind = hold.get("kind")
    if kind in (None, "no contact"):
        return ""
    mu, mu_lock = hold["friction"], hold["lock_friction"]

    def who(shares: dict[str, float]) -> str:
        items = list(shares.items())[:3]
        return ", ".join(
            (f"pair {k}" if k != "printed" else "printed pieces") + f" {100 * v:.0f} %"
            for k, v in items
        )

    if kind == "overload":
        need = "above 2" if mu_lock is None else f"from μ = {mu_lock:.3f}"
        return (
            f"; the contacts ({hold['contacts']}, {hold['normal_force_n']:.0f} N) could hold the"
            f" follower by themselves only {need} (the model's μ {mu:g}): an overload, not a"
            " lock (sim.jam_hold)"
        )
    at = "at any friction" if mu_lock == 0.0 else f"from μ = {mu_lock:.3f} (the model's μ {mu:g})"
    holding = hold["holding_share"]
    first = next(iter(holding))
    name = f"pair {first}" if first != "printed" else "printed pieces"
    if kind == "friction lock":
        return (
            f"; a friction lock: {name} presses into the joint at a push angle of"
            f" {hold['push_angle_deg']:.1f}°, inside the friction cone"
            f" ({hold['friction_angle_deg']:.1f}°), and holds it {at} (sim.jam_hold)"
        )
    what = "clamped" if kind == "clamp" else "wedged"
    by = (
        f"by {name}'s contacts alone"
        if len(holding) == 1
        else f"between {who(holding)} of the holding force"
    )
    return f"; the follower is {what} {by}, {at} (sim.jam_hold)"
