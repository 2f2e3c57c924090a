"""The follower's play envelope, for the carve: the poses it can take inside its play.

A printed follower is not held at its target pose but anywhere inside the play its
designed contacts leave at the clearance (`synth.play`: first order in the displacement,
1R a rotation ±δ(t) about the joint axis, 1R1T also a slide ±τ(t), 3R a rotation about any
axis through the pivot). The carve removes the follower swept at its *target* poses grown
by the clearance, so wherever the carved surface is shaped by a part of the follower that
carries no designed contact at that time — a connector, a plate, a ridge far from its
contact — the printed follower meets the driver there as soon as it moves inside its play.
Such an undesigned contact is not in the synthesis' form closure; its normal is whatever
the carve made it. On fig11 1R at 20 mm/unit the simulated follower jammed at 277.6° and
316.9° where the printed-play search stopped on connectors 43–63 mm from any ridge.

`carve_cutter` therefore sweeps those parts of the follower through the envelope's
vertices as well (`perturbed_relative_poses`). The designed contacts are left alone: a
piece that could come within reach of one inside the play keeps the target sweep.
Lengths mm, angles radians.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from synth.mechanism_io import driver_poses, follower_poses
from synth.play import play_per_sample


def play_per_pose(
    mech: dict[str, Any], n_poses: int, clearance_mm: float, engaged: np.ndarray, cap_deg: float
) -> tuple[np.ndarray, np.ndarray]:
    """(rotation rad, slide mm) per carve pose t_j = j / n_poses, j = 0..n_poses: the
    first-order play at `clearance_mm` with the `engaged` (K, n_poses) contacts, the
    largest of the pose and its two neighbours (the window hulls span the poses between),
    capped at `cap_deg` (the 1R1T slide at the same displacement 10 mm from the axis).
    Where those contacts leave it unbounded, the play of all designed contacts stands in;
    where that is unbounded too, 0: a follower that is not held has no envelope to carve
    for, and the check reports it."""
    rot_deg, tra = play_per_sample(mech, clearance_mm, engaged)
    if not np.isfinite(rot_deg).all():
        every = np.ones_like(engaged, dtype=bool)
        rot_all, tra_all = play_per_sample(mech, clearance_mm, every)
        free = ~np.isfinite(rot_deg)
        rot_deg, tra = np.where(free, rot_all, rot_deg), np.where(free, tra_all, tra)
    held = np.isfinite(rot_deg) & np.isfinite(tra)
    rot = np.radians(np.where(held, np.minimum(rot_deg, cap_deg), 0.0))
    tra_cap = np.radians(cap_deg) * 10.0
    tra = np.where(held, np.minimum(tra, tra_cap), 0.0)
    if mech["class"] != "1R1T":
        tra = np.zeros_like(tra)
    rot = np.maximum(rot, np.maximum(np.roll(rot, 1), np.roll(rot, -1)))
    tra = np.maximum(tra, np.maximum(np.roll(tra, 1), np.roll(tra, -1)))
    return np.append(rot, rot[0]), np.append(tra, tra[0])


def _rotations(w: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) of rotation vectors w (..., 3) (rad), Rodrigues."""
    ang = np.linalg.norm(w, axis=-1)[..., None, None]
    k = np.zeros((*w.shape[:-1], 3, 3))
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.where(ang[..., 0] > 0, w / np.where(ang[..., 0] > 0, ang[..., 0], 1.0), 0.0)
    k[..., 0, 1], k[..., 0, 2], k[..., 1, 2] = -u[..., 2], u[..., 1], -u[..., 0]
    k[..., 1, 0], k[..., 2, 0], k[..., 2, 1] = u[..., 2], -u[..., 1], u[..., 0]
    return np.eye(3) + np.sin(ang) * k + (1 - np.cos(ang)) * (k @ k)


def envelope_vertices(cls: str) -> np.ndarray:
    """Unit vertices of the play envelope in joint coordinates, the target (0) first:
    1R (rot,), ±1; 1R1T (rot, slide), the box corners and edge middles; 3R (rx, ry, rz),
    ±1 about each axis of W."""
    if cls == "1R":
        return np.array([[0.0], [-1.0], [1.0]])
    if cls == "1R1T":
        return np.array([(a, b) for a in (0.0, -1.0, 1.0) for b in (0.0, -1.0, 1.0)])
    return np.concatenate([np.zeros((1, 3)), np.eye(3), -np.eye(3)])


def joint_displacements(
    joint: tuple[str, np.ndarray, np.ndarray], rot: np.ndarray, tra: np.ndarray
) -> np.ndarray:
    """(P, V, 4, 4) W-frame displacements of the follower at each of the P amounts
    (rot rad, tra mm) and each envelope vertex (`envelope_vertices`): rotations about the
    joint axis (3R: about the W axes) through the joint centre, and 1R1T slides along it.
    joint: (class, centre, unit axis) in W (`joint_of`)."""
    cls, c, a = joint
    verts = envelope_vertices(cls)
    rot, tra = np.asarray(rot, float), np.asarray(tra, float)
    if cls == "3R":
        w = verts[None] * rot[:, None, None]  # (P, V, 3)
        shift = np.zeros(w.shape)
    else:
        w = (verts[None, :, 0] * rot[:, None])[..., None] * a  # (P, V, 3)
        slide = verts[None, :, 1] * tra[:, None] if cls == "1R1T" else 0.0 * w[..., 0]
        shift = slide[..., None] * a
    rm = _rotations(w)
    out = np.tile(np.eye(4), (*w.shape[:2], 1, 1))
    out[..., :3, :3] = rm
    out[..., :3, 3] = c - rm @ c + shift
    return out


def joint_of(mech: dict[str, Any]) -> tuple[str, np.ndarray, np.ndarray]:
    """(class, centre mm, unit axis) of the follower joint in W."""
    c = np.asarray(mech["follower_joint"]["center"], float)
    a = np.asarray(mech["follower_joint"].get("axis", (0.0, 0.0, 1.0)), float)
    return mech["class"], c, a / np.linalg.norm(a)


def perturbed_relative_poses(
    mech: dict[str, Any], t: np.ndarray, rot: np.ndarray, tra: np.ndarray
) -> np.ndarray:
    """Follower frame → driver frame at t with the follower displaced to each envelope
    vertex of its play (rot, tra per t): D(t)⁻¹ · E_v(t) · M2(t), (N, V, 4, 4)."""
    dinv = np.linalg.inv(driver_poses(mech, t))
    m2 = follower_poses(mech, t)
    e = joint_displacements(joint_of(mech), rot, tra)
    return dinv[:, None] @ e @ m2[:, None]


def arm_lengths(mech: dict[str, Any], centres: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """Per piece (follower-frame bounding sphere): the largest distance of its points from
    the joint axis (3R: from the pivot), mm. A rotation δ moves none of them farther than
    δ times this (the target motion keeps the joint axis fixed in the follower frame)."""
    c = np.asarray(mech["follower_joint"]["center"], float)
    d = centres - c
    if mech["class"] != "3R":
        a = np.asarray(mech["follower_joint"].get("axis", (0.0, 0.0, 1.0)), float)
        a = a / np.linalg.norm(a)
        d = d - (d @ a)[:, None] * a
    return np.linalg.norm(d, axis=1) + radii
