"""sim.jam_hold on MuJoCo contacts of small models whose answer is known by hand: a ball
pushed into a V-groove wedges when μ ≥ tan α (α the walls' half-angle from the groove's
axis), a hinge follower pressed at push angle β locks when μ ≥ tan β, and one squeezed
from both turning sides is clamped at any friction."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from sim.jam_hold import hold_note, jam_hold

R = 0.005  # m, the follower's balls
DEPTH = 1e-4  # m, how far each ball is pressed into its wall


def _wall(name: str, centre: np.ndarray, normal: np.ndarray) -> str:
    """A thin box whose face through `centre` has outward unit `normal` (2-D, in x–y)."""
    half = 0.002
    c = centre - half * np.append(normal, 0.0)
    yaw = math.degrees(math.atan2(normal[1], normal[0]))  # MJCF angles are degrees
    return (
        f'<geom name="{name}" type="box" size="{half} 0.02 0.02" pos="{c[0]} {c[1]} {c[2]}"'
        f' euler="0 0 {yaw}" contype="1" conaffinity="0"/>'
    )


def _model(joints: str, balls: list[np.ndarray], walls: list[str]) -> mujoco.MjModel:
    ball_xml = "".join(
        f'<geom name="ball{i}" type="sphere" size="{R}" pos="{p[0]} {p[1]} {p[2]}"'
        ' contype="0" conaffinity="1" mass="0.01"/>'
        for i, p in enumerate(balls)
    )
    xml = f"""
    <mujoco>
      <option gravity="0 0 0"/>
      <default><geom friction="0.3 0.005 0.0001"/></default>
      <worldbody>
        <body name="driver">{"".join(walls)}</body>
        <body name="follower">{joints}{ball_xml}</body>
      </worldbody>
    </mujoco>"""
    return mujoco.MjModel.from_xml_string(xml)


def _hold(model: mujoco.MjModel, mu: float = 0.3) -> dict:
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    pair = np.full(model.ngeom, -1)
    for g in range(model.ngeom):
        name = model.geom(g).name
        if name.startswith("ball"):
            pair[g] = int(name[4:])
    hold = jam_hold(model, data, model.body("follower").id, model.body("driver").id, "1R", mu, pair)
    assert hold_note(hold).startswith("; ")
    return hold


def _v_groove(alpha_deg: float) -> mujoco.MjModel:
    """Two balls of one follower on x and y slides, pressed into walls at ±α from the
    y axis that close towards −y."""
    a = math.radians(alpha_deg)
    balls, walls = [], []
    for i, s in enumerate((1.0, -1.0)):
        n = np.array([-s * math.cos(a), math.sin(a)])  # into the ball from wall i
        p = np.array([s * 0.01, 0.0, 0.0])
        walls.append(_wall(f"wall{i}", p - (R - DEPTH) * np.append(n, 0.0), n))
        balls.append(p)
    joints = (
        '<joint name="fx" type="slide" axis="1 0 0"/><joint name="fy" type="slide" axis="0 1 0"/>'
    )
    return _model(joints, balls, walls)


@pytest.mark.parametrize("alpha_deg", [8.0, 12.0])
def test_v_groove_wedges_from_tan_alpha(alpha_deg: float) -> None:
    hold = _hold(_v_groove(alpha_deg))
    mu_star = math.tan(math.radians(alpha_deg))
    assert hold["contacts"] == 2
    assert hold["kind"] == "wedge"
    # the 8-sided pyramid lies inside the cone: at most 1/cos(22.5°) above tan α
    assert mu_star - 0.006 <= hold["lock_friction"] <= mu_star / math.cos(math.pi / 8) + 0.006
    assert set(hold["holding_share"]) == {"0", "1"}


def test_v_groove_too_open_is_an_overload() -> None:
    hold = _hold(_v_groove(30.0))
    assert hold["kind"] == "overload"
    assert hold["lock_friction"] >= math.tan(math.radians(30.0)) - 0.006
    assert "overload" in hold_note(hold)


def _hinge(beta_deg: list[float], side: list[float]) -> mujoco.MjModel:
    """Balls on a hinge about z at 20 mm, each pressed by a wall whose normal is β off
    the radial direction (towards the axis), turning the follower the way of `side`."""
    balls, walls = [], []
    for i, (b, s) in enumerate(zip(beta_deg, side, strict=True)):
        th = math.radians(90.0 * i)
        p = 0.02 * np.array([math.cos(th), math.sin(th), 0.0])
        radial = -p[:2] / np.linalg.norm(p[:2])
        tang = np.array([-radial[1], radial[0]]) * s
        n = math.cos(math.radians(b)) * radial + math.sin(math.radians(b)) * tang
        walls.append(_wall(f"wall{i}", p - (R - DEPTH) * np.append(n, 0.0), n))
        balls.append(p)
    return _model('<joint name="h" type="hinge" axis="0 0 1"/>', balls, walls)


def test_push_into_the_joint_is_a_friction_lock() -> None:
    hold = _hold(_hinge([5.0], [1.0]))
    assert hold["kind"] == "friction lock"
    # the push angle at the contact point c = p − (R − depth/2)·n (the wall presses from
    # outside, n towards the axis), not at the ball's centre p: sin β = |p × n| / |c|
    n = np.array([-math.cos(math.radians(5.0)), math.sin(math.radians(5.0))])
    c = np.array([0.02, 0.0]) - (R - DEPTH / 2) * n
    beta = math.degrees(math.asin(0.02 * math.sin(math.radians(5.0)) / np.linalg.norm(c)))
    assert abs(hold["push_angle_deg"] - beta) < 0.1
    tan_b = math.tan(math.radians(beta))
    assert tan_b - 0.006 <= hold["lock_friction"] <= tan_b / math.cos(math.pi / 8) + 0.006
    # at a friction below tan β the same contact cannot hold it
    assert _hold(_hinge([5.0], [1.0]), mu=0.05)["kind"] == "overload"


def test_steep_push_is_no_lock() -> None:
    assert _hold(_hinge([40.0], [1.0]))["kind"] == "overload"


def test_squeezed_from_both_turning_sides_is_a_clamp() -> None:
    hold = _hold(_hinge([60.0, 60.0], [1.0, -1.0]))
    assert hold["kind"] == "clamp"
    assert hold["lock_friction"] == 0.0
    assert set(hold["holding_share"]) == {"0", "1"}
    assert "at any friction" in hold_note(hold)
