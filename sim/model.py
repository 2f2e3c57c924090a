"""MJCF model of a mechanism: support, driver on its hinge with a servo, follower on its
joint, and the contact geometry of sim/collision.py. Model building only; running is
in sim/run.py.

Units: mechanism.json and sim/collision.py are in mm; the MJCF is in metres, kg, s,
N·m (MuJoCo's convention), converted here and nowhere else. World frame = W; the
driver body frame is the driver frame (at φ = 0); the follower body frame is the
follower frame (at zero joint position).

Actuator: a Dynamixel XM430-W350 in position mode. `servo` is a MuJoCo position
actuator (proportional gain kp on the angle error) whose force is clipped at the stall
torque (`forcerange`); the joint carries the motor's reflected rotor inertia (armature)
and its back-EMF damping (stall torque / no-load speed). Why position rather than
velocity: the rig runs the servo in (extended) position mode with a moving goal, the
motion is a function of the driver angle, and a position loop does not drift in angle
while a velocity loop does; a jam shows as the torque at the limit with a growing lag.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from mpcmech.errors import InputError
from sim.collision import (
    CollisionGeometry,
    CollisionSettings,
    RidgeParams,
    build_collision,
    carve_tiles,
    measure_errors,
    ridge_params,
)
from sim.part_pieces import (
    PartTest,
    PatchSettings,
    build_driver_patches,
    build_follower_pieces,
    load_driver_mesh,
    load_part_mesh,
    missing_material,
)
from sim.printed_fit import fit_capsules
from synth.friction import DEFAULT_FRICTION
from synth.mechanism_io import follower_poses, relative_poses

MM = 1e-3  # m per mm


@dataclass(frozen=True)
class ServoParams:
    """XM430-W350-T at 12 V (datasheet: stall 4.1 N·m, no load 46 rpm, gear 353.5:1)."""

    model: str = "XM430-W350"
    stall_torque_nm: float = 4.1
    no_load_speed_rad_s: float = 46.0 * 2 * math.pi / 60
    # reflected rotor inertia: ~1e-7 kg·m² coreless rotor × 353.5² (order of magnitude)
    armature_kg_m2: float = 0.0125
    # position gain: full stall torque at 4° of angle error, like a stiff servo loop
    kp_nm_per_rad: float = 4.1 / math.radians(4.0)

    @property
    def damping_nm_s(self) -> float:
        """Back-EMF damping of the motor seen at the output, N·m·s/rad."""
        return self.stall_torque_nm / self.no_load_speed_rad_s


@dataclass(frozen=True)
class PhysicsParams:
    """Contact and integration settings (SI)."""

    timestep_s: float = 0.0005
    friction: float = DEFAULT_FRICTION  # PLA on PLA, sliding
    # contact stiffness: time constant 4 × timestep, critically damped. The impedance
    # rises from 0 at first touch to 0.95 at 0.1 mm of penetration: the force grows
    # continuously with penetration, like an elastic contact's. Full impedance from
    # first touch (0.95–0.99, tried to 2026-12-24) made the solver's forces
    # ill-conditioned where a corner of the printed follower, shared by several of its
    # convex pieces, touches a corner of the driver's: 10⁵–10⁷ N of contact forces at
    # 0.03 mm of penetration, and kicks that spun a 3R follower to 15 rad/s (docs/sim.md)
    solref: tuple[float, float] = (0.002, 1.0)
    solimp: tuple[float, float, float, float, float] = (0.0, 0.95, 0.0001, 0.5, 2.0)
    # the printed parts' density: solid PLA. The parts are ridges, plates and thin bands
    # printed with >= 3 perimeters (README, "Printing"), so most of their volume is wall;
    # set it lower (e.g. --density 900) for a sparse infill in thick parts
    density_kg_m3: float = 1240.0
    # only where OUT/parts/*.stl is missing (a model of the designed curves alone)
    follower_mass_kg: float = 0.03
    driver_mass_kg: float = 0.05
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.81)


@dataclass(frozen=True)
class Inertial:
    """Mass (kg), centre of mass (m, body frame) and inertia about it (kg·m²) of a moving
    part; `source` says where they come from (the printed part or an estimate)."""

    mass_kg: float
    com_m: np.ndarray
    inertia_kg_m2: np.ndarray
    source: str

    def as_dict(self) -> dict[str, Any]:
        return {
            "mass_kg": self.mass_kg,
            "com_mm": (self.com_m / MM).tolist(),
            "principal_moments_kg_m2": np.linalg.eigvalsh(self.inertia_kg_m2).tolist(),
            "source": self.source,
        }


def part_inertial(mesh: Any, density_kg_m3: float, name: str) -> Inertial:
    """The printed part's mass properties (mesh in mm, its body's frame) at the density."""
    rho = density_kg_m3 * 1e-9  # kg/mm³
    props = mesh.mass_properties  # trimesh: about the centre of mass, mesh axes
    if not mesh.is_volume or props["volume"] <= 0:
        raise InputError(f"parts/{name}.stl", None, "not a closed solid: no mass properties")
    return Inertial(
        mass_kg=float(props["volume"] * rho),
        com_m=np.asarray(props["center_mass"], dtype=float) * MM,
        inertia_kg_m2=np.asarray(props["inertia"], dtype=float) * rho * MM * MM,
        source=f"parts/{name}.stl at {density_kg_m3:g} kg/m³",
    )


@dataclass
class BuiltModel:
    """A compiled model with the bookkeeping the runner needs."""

    model: mujoco.MjModel
    xml: str
    mech: dict[str, Any]
    geometry: CollisionGeometry
    servo: ServoParams
    physics: PhysicsParams
    geom_pair: np.ndarray  # per geom id: pair index, −1 if not a contact geom
    geom_side: np.ndarray  # per geom id: 0 driver tile, 1 follower capsule, −1 other
    qpos0: np.ndarray
    build_seconds: float
    inertials: dict[str, Inertial] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)


def _f(v: Any) -> str:
    return " ".join(f"{x:.9g}" for x in np.asarray(v, dtype=float).ravel())


def _quat(rot: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(rot, dtype=float).ravel())
    return q


def _follower_estimate(geo: CollisionGeometry, mass: float) -> Inertial:
    """The follower's mass spread evenly over its crest capsules: the estimate where the
    geometry stage has not written parts/follower.stl."""
    pts = np.array([0.5 * (c.p0 + c.p1) for c in geo.capsules]) * MM
    com = pts.mean(axis=0)
    r = pts - com
    inertia = mass / len(pts) * (np.eye(3) * (r * r).sum() - r.T @ r)
    # keep the principal moments well conditioned (a plate, not a wire)
    inertia += np.eye(3) * 1e-3 * np.trace(inertia)
    return Inertial(mass, com, inertia, f"estimate: {mass:g} kg spread over the crests")


def _driver_estimate(mass: float) -> Inertial:
    return Inertial(mass, np.zeros(3), np.eye(3) * 2e-5, f"estimate: {mass:g} kg on the axis")


def _inertial_xml(b: Inertial) -> str:
    full = b.inertia_kg_m2[[0, 1, 2, 0, 0, 1], [0, 1, 2, 1, 2, 2]]
    return f'<inertial pos="{_f(b.com_m)}" mass="{b.mass_kg:.6g}" fullinertia="{_f(full)}"/>'


# MuJoCo's STL reader takes at most 200000 faces.
MAX_STL_FACES = 199_999


def _visual_mesh(path: Path, name: str) -> Path:
    """The part's STL, or a simplified copy (manifold3d, 0.05 mm) beside OUT/sim when it
    has more faces than MuJoCo reads; visual only, the contact pieces come from the full
    part."""
    import trimesh

    from synth.geometry.export import simplified

    mesh = trimesh.load(path, force="mesh")
    if len(mesh.faces) <= MAX_STL_FACES:
        return path
    tol = 0.05
    v, f = simplified(mesh, tol)
    while len(f) > MAX_STL_FACES:
        tol *= 2
        v, f = simplified(mesh, tol)
    out = path.parent.parent / "sim" / f"{name}_visual.stl"
    out.parent.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(v, f).export(out)
    return out


def mjcf_xml(
    mech: dict[str, Any],
    geo: CollisionGeometry,
    servo: ServoParams,
    physics: PhysicsParams,
    parts_dir: Path | None = None,
    inertials: dict[str, Inertial] | None = None,
) -> str:
    """The MJCF text (metres). Contact geoms: tiles (contype 1) on the driver, capsules
    (conaffinity 1) on the follower, so only driver–follower pairs ever collide."""
    cls = mech["class"]
    d_x = np.asarray(mech["driver"]["axis_point"], dtype=float) * MM
    sol = f'solref="{_f(physics.solref)}" solimp="{_f(physics.solimp)}"'
    fr = f'friction="{physics.friction:.6g} 0.005 0.0001"'
    lines = [
        f'<mujoco model="mpcmech {mech["motion"].get("name", cls)}">',
        '  <compiler angle="radian" autolimits="true"/>',
        f'  <option timestep="{physics.timestep_s:.6g}" integrator="implicitfast"'
        f' cone="elliptic" gravity="{_f(physics.gravity)}"/>',
        '  <visual><global offwidth="1280" offheight="960"/></visual>',
        "  <default>",
        f'    <geom contype="0" conaffinity="0" condim="3" {fr} {sol} margin="0"/>',
        '    <default class="tile"><geom type="box" contype="1" conaffinity="0"'
        ' rgba="0.85 0.55 0.2 1" group="0"/></default>',
        '    <default class="ridge"><geom type="capsule" contype="0" conaffinity="1"'
        ' rgba="0.2 0.5 0.85 1" group="0"/></default>',
        '    <default class="visual"><geom contype="0" conaffinity="0" group="2"'
        ' rgba="0.8 0.8 0.8 0.35"/></default>',
        "  </default>",
    ]
    parts = mech.get("parts") or {}
    meshes = []
    if parts_dir is not None:
        for name in ("driver", "follower", "support"):
            rel = parts.get(name)
            if rel and (parts_dir.parent / rel).is_file():
                meshes.append(name)
    patches = geo.driver_patches.patches if geo.driver_patches is not None else []
    fpatches = geo.follower_patches.patches if geo.follower_patches is not None else []
    if meshes or patches or fpatches:
        lines.append("  <asset>")
        for name in meshes:
            path = _visual_mesh((parts_dir.parent / parts[name]).resolve(), name)
            lines.append(f'    <mesh name="{name}_part" file="{path}" scale="{MM} {MM} {MM}"/>')
        for prefix, pcs in (("dp", patches), ("fp", fpatches)):
            lines += [
                f'    <mesh name="{prefix}{i}" inertia="shell"'
                f' vertex="{_f(pt.vertices.ravel() * MM)}"/>'
                for i, pt in enumerate(pcs)
            ]
        lines.append("  </asset>")
    lines += [
        "  <worldbody>",
        '    <light pos="0 0 0.3" dir="0 0 -1" directional="true"/>',
        '    <body name="support">',
    ]
    if "support" in meshes:
        lines.append('      <geom class="visual" type="mesh" mesh="support_part"/>')
    inertials = inertials or {}
    drv_in = inertials.get("driver") or _driver_estimate(physics.driver_mass_kg)
    fol_in = inertials.get("follower") or _follower_estimate(geo, physics.follower_mass_kg)
    # driver: hinge about +z through (d_x, 0, 0); body frame = driver frame
    lines += [
        f'      <body name="driver" pos="{_f(d_x)}">',
        f'        <joint name="driver" type="hinge" axis="0 0 1"'
        f' armature="{servo.armature_kg_m2:.6g}" damping="{servo.damping_nm_s:.6g}"/>',
        f"        {_inertial_xml(drv_in)}",
    ]
    if "driver" in meshes:
        lines.append('        <geom class="visual" type="mesh" mesh="driver_part"/>')
    for i, t in enumerate(geo.tiles):
        lines.append(
            f'        <geom name="tile{t.pair}_{i}" class="tile" pos="{_f(t.center * MM)}"'
            f' quat="{_f(_quat(t.rot))}" size="{_f(t.half * MM)}"/>'
        )
    for i, pt in enumerate(patches):
        lines.append(
            f'        <geom name="patch{pt.pair}_{i}" class="tile" type="mesh" mesh="dp{i}"/>'
        )
    lines.append("      </body>")
    lines += ['      <body name="follower">', f"        {_inertial_xml(fol_in)}"]
    if cls in ("1R", "1R1T"):
        lines.append(
            '        <joint name="follower_hinge" type="hinge" axis="0 0 1" damping="1e-5"/>'
        )
    if cls == "1R1T":
        tr = np.asarray(mech["motion"].get("translation_mm", [0.0]), dtype=float)
        reach = (np.abs(tr).max() + 20.0) * MM  # a stop far outside the motion
        lines.append(
            f'        <joint name="follower_slide" type="slide" axis="0 0 1" damping="1e-5"'
            f' range="{-reach:.6g} {reach:.6g}"/>'
        )
    if cls == "3R":
        lines.append('        <joint name="follower_ball" type="ball" damping="1e-5"/>')
    if "follower" in meshes:
        lines.append('        <geom class="visual" type="mesh" mesh="follower_part"/>')
    for i, c in enumerate(geo.capsules if not fpatches else []):
        lines.append(
            f'        <geom name="ridge{c.pair}_{i}" class="ridge"'
            f' fromto="{_f(np.concatenate([c.p0, c.p1]) * MM)}" size="{c.radius * MM:.9g}"/>'
        )
    for i, pt in enumerate(fpatches):
        lines.append(
            f'        <geom name="ridge{pt.pair}_p{i}" class="ridge" type="mesh" mesh="fp{i}"/>'
        )
    lines += [
        "      </body>",
        "    </body>",
        "  </worldbody>",
        "  <actuator>",
        f'    <position name="servo" joint="driver" kp="{servo.kp_nm_per_rad:.6g}"'
        f' forcerange="{-servo.stall_torque_nm:.6g} {servo.stall_torque_nm:.6g}"/>',
        "  </actuator>",
        "</mujoco>",
    ]
    return "\n".join(lines) + "\n"


def target_qpos(mech: dict[str, Any], model: mujoco.MjModel, t: float) -> np.ndarray:
    """Joint positions of the target at t (fraction of a driver turn): driver at φ = 2πt,
    follower at M2(t)."""
    q = model.qpos0.copy()
    q[model.jnt_qposadr[model.joint("driver").id]] = 2 * math.pi * t
    m2 = follower_poses(mech, np.array([t]))[0]
    cls = mech["class"]
    if cls in ("1R", "1R1T"):
        q[model.jnt_qposadr[model.joint("follower_hinge").id]] = math.atan2(m2[1, 0], m2[0, 0])
    if cls == "1R1T":
        q[model.jnt_qposadr[model.joint("follower_slide").id]] = m2[2, 3] * MM
    if cls == "3R":
        adr = model.jnt_qposadr[model.joint("follower_ball").id]
        q[adr : adr + 4] = _quat(m2[:3, :3])
    return q


def initial_qpos(mech: dict[str, Any], model: mujoco.MjModel) -> np.ndarray:
    """Joint positions at t = 0: driver at φ = 0, follower at the target M2(0)."""
    return target_qpos(mech, model, 0.0)


def phantom_contacts(
    mech: dict[str, Any],
    model: mujoco.MjModel,
    n: int = 360,
    printed: tuple[Any, Any] | None = None,
    limit_mm: float = 0.05,
) -> dict[str, Any]:
    """Penetrating driver–follower contacts of the collision geometry with both parts at
    their target poses, at n driver angles. The printed parts keep their clearance there
    (`mpcmech check`: every contact gap ≥ 0.05 mm, interference ≤ 0.5 mm³), so a
    penetration is material the model has and the print has not: the collision
    geometry's error where it matters, measured in MuJoCo itself (mm).

    The check allows the print a little interference, though (a sliver of a few hundredths
    of a mm³ where a far part of the follower grazes the carve between its poses). With
    `printed` (driver, follower meshes in their own frames), a contact of depth D deeper
    than `limit_mm` whose point is inside both printed parts or outside either by at most
    D/2 + `limit_mm` (`PartTest.near_or_inside`; MuJoCo puts the point halfway between
    the surfaces) is where the printed parts touch or overlap themselves, not a phantom:
    a model piece standing h out of the printed driver across a printed gap c meets the
    follower D = h − c deep with its point c + D/2 out of the printed driver, so it stays
    a phantom wherever the print keeps a gap over `limit_mm`."""
    d = mujoco.MjData(model)
    deepest = np.zeros(n)
    geoms: set[str] = set()
    found: list[list[tuple[float, np.ndarray, str, str]]] = [[] for _ in range(n)]
    drv_body = int(model.body("driver").id)
    for j in range(n):
        d.qpos[:] = target_qpos(mech, model, j / n)
        mujoco.mj_kinematics(model, d)
        mujoco.mj_collision(model, d)
        rot, pos = d.xmat[drv_body].reshape(3, 3), d.xpos[drv_body]
        for i in range(d.ncon):
            c = d.contact[i]
            if c.dist < 0.0:
                at = rot.T @ (c.pos - pos) / MM  # driver frame, mm
                g1, g2 = model.geom(c.geom1).name, model.geom(c.geom2).name
                found[j].append((-c.dist / MM, at, g1, g2))
    own = {"contacts_checked": 0, "contacts_in_print_overlap": 0}
    if printed is not None and any(f[0] > limit_mm for fj in found for f in fj):
        drv_test, fol_test = PartTest(printed[0], limit_mm), PartTest(printed[1], limit_mm)
        g_inv = np.linalg.inv(relative_poses(mech, np.arange(n) / n))  # driver → follower
        for j in range(n):
            keep = []
            for f in found[j]:
                if f[0] > limit_mm:
                    own["contacts_checked"] += 1
                    in_fol = g_inv[j, :3, :3] @ f[1] + g_inv[j, :3, 3]
                    # a contact's point is half its depth from either surface
                    reach = 0.5 * f[0] + limit_mm
                    if drv_test.near_or_inside(f[1], reach) and fol_test.near_or_inside(
                        in_fol, reach
                    ):
                        own["contacts_in_print_overlap"] += 1
                        continue
                keep.append(f)
            found[j] = keep
    for j in range(n):
        for depth, _, g1, g2 in found[j]:
            deepest[j] = max(deepest[j], depth)
            geoms.update((g1, g2))
    j = int(np.argmax(deepest))
    out = {
        "angles": n,
        "angles_penetrating": int((deepest > 1e-3).sum()),
        "max_depth_mm": float(deepest.max()),
        "at_driver_angle_deg": 360.0 * j / n if deepest[j] > 0 else None,
        "geoms": sorted(geoms)[:20],
    }
    if deepest[j] > 0:
        at = max(found[j], key=lambda f: f[0])[1]
        out["at_mm"] = [round(float(x), 2) for x in at]
    if printed is not None:
        out["print_own_overlap"] = own
    return out


def printed_inertials(
    out_dir: Path | None,
    mech: dict[str, Any],
    physics: PhysicsParams,
    loaded: dict[str, Any] | None = None,
) -> dict[str, Inertial]:
    """Mass properties of the moving parts the geometry stage wrote (OUT/parts/driver.stl,
    follower.stl, each in its body's frame), whichever exist. `loaded`: meshes already
    read, by part name (None: read here)."""
    out: dict[str, Inertial] = {}
    if out_dir is None:
        return out
    for name in ("driver", "follower"):
        mesh = (loaded or {}).get(name)
        if mesh is None:
            mesh = load_part_mesh(out_dir, mech, name)
        if mesh is not None:
            out[name] = part_inertial(mesh, physics.density_kg_m3, name)
    return out


def build_model(
    mech: dict[str, Any],
    out_dir: Path | None = None,
    params: RidgeParams | None = None,
    collision: CollisionSettings | None = None,
    servo: ServoParams | None = None,
    physics: PhysicsParams | None = None,
    measure: bool = True,
    carve: bool = True,
    from_part: bool = True,
    follower_pieces: bool = False,
    driver_min_feature_mm: float = 0.0,
) -> BuiltModel:
    """Collision geometry + MJCF + compiled model. `out_dir` = the mechanism directory
    (OUT): its parts/*.stl become visual meshes when present. With `carve` and
    `from_part`, and OUT/parts/driver.stl written by the geometry stage, the driver's
    contact pieces are cut from the printed part (sim.part_pieces) instead of tiles
    on the designed contact curves. With `follower_pieces` and OUT/parts/follower.stl, the
    follower's contact geometry is convex pieces of the printed follower where the driver
    comes near (`build_follower_pieces`) instead of the crest capsules (slower; faithful
    where the follower strays from its target: `sim.print_overlap`).
    `driver_min_feature_mm` (mm, `PatchSettings.min_feature_mm`): the printed driver's
    faces with less material than this behind them get no contact piece."""
    t0 = time.perf_counter()
    params = params or ridge_params(mech)
    servo = servo or ServoParams()
    physics = physics or PhysicsParams()
    geo = build_collision(mech, params, collision)
    timings = {"collision_s": time.perf_counter() - t0}
    mesh = load_driver_mesh(out_dir, mech) if (carve and from_part and out_dir) else None
    fol = load_part_mesh(out_dir, mech, "follower") if (from_part and out_dir) else None
    capsule_fit = None
    if fol is not None:
        # the capsules' caps reach out of the printed ridge where c2 bends tightly
        t1 = time.perf_counter()
        geo.capsules, capsule_fit = fit_capsules(geo.capsules, fol)
        timings["capsule_fit_s"] = time.perf_counter() - t1
    if mesh is not None:
        t1 = time.perf_counter()
        geo.driver_patches = build_driver_patches(
            mesh,
            mech,
            params.height_mm,
            params.half_width_mm,
            params.clearance_mm,
            settings=PatchSettings(min_feature_mm=driver_min_feature_mm),
            capsules=None if follower_pieces and fol is not None else geo.capsules,
            follower=fol if follower_pieces else None,
        )
        geo.tiles = []
        timings["driver_pieces_s"] = time.perf_counter() - t1
        if follower_pieces and fol is not None:
            t1 = time.perf_counter()
            front = np.concatenate([pt.front for pt in geo.driver_patches.patches])
            geo.follower_patches = build_follower_pieces(fol, mech, front)
            timings["follower_pieces_s"] = time.perf_counter() - t1
    elif carve:
        t1 = time.perf_counter()
        carve_tiles(mech, geo)
        timings["carve_s"] = time.perf_counter() - t1
    if measure:
        t1 = time.perf_counter()
        geo.errors = measure_errors(mech, geo)
        timings["measure_s"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    parts_dir = (out_dir / "parts") if out_dir is not None else None
    inertials = printed_inertials(out_dir, mech, physics, {"driver": mesh, "follower": fol})
    xml = mjcf_xml(mech, geo, servo, physics, parts_dir, inertials)
    model = mujoco.MjModel.from_xml_string(xml)
    timings["compile_s"] = time.perf_counter() - t1
    if capsule_fit is not None:
        geo.errors["capsule_fit"] = capsule_fit
    if measure:
        t1 = time.perf_counter()
        printed = (mesh, fol) if mesh is not None and fol is not None else None
        geo.errors["phantom_at_targets"] = phantom_contacts(mech, model, printed=printed)
        timings["phantom_s"] = time.perf_counter() - t1
        if geo.follower_patches is not None and mesh is not None:
            t1 = time.perf_counter()
            geo.errors["missing_at_targets"] = missing_material(
                mech,
                mesh,
                fol,
                geo.driver_patches.patches,
                min_feature_mm=driver_min_feature_mm,
            )
            timings["missing_s"] = time.perf_counter() - t1
    geom_pair = np.full(model.ngeom, -1, dtype=int)
    geom_side = np.full(model.ngeom, -1, dtype=int)
    for g in range(model.ngeom):
        name = model.geom(g).name
        for prefix, side in (("tile", 0), ("patch", 0), ("ridge", 1)):
            if name.startswith(prefix):
                geom_pair[g] = int(name[len(prefix) :].split("_")[0])
                geom_side[g] = side
    return BuiltModel(
        model=model,
        xml=xml,
        mech=mech,
        geometry=geo,
        servo=servo,
        physics=physics,
        geom_pair=geom_pair,
        geom_side=geom_side,
        qpos0=initial_qpos(mech, model),
        build_seconds=time.perf_counter() - t0,
        inertials={
            "driver": inertials.get("driver") or _driver_estimate(physics.driver_mass_kg),
            "follower": inertials.get("follower")
            or _follower_estimate(geo, physics.follower_mass_kg),
        },
        timings=timings,
    )


def model_summary(built: BuiltModel) -> dict[str, Any]:
    """Model description for summary.json."""
    return {
        "actuator": {
            "type": "position servo with torque limit (MuJoCo <position>, forcerange)",
            **asdict(built.servo),
            "damping_nm_s_per_rad": built.servo.damping_nm_s,
        },
        "physics": asdict(built.physics),
        "inertials": {k: v.as_dict() for k, v in built.inertials.items()},
        "ngeom": int(built.model.ngeom),
        "build_seconds": built.build_seconds,
        "build_timings": built.timings,
    }
