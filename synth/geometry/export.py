"""Writing the parts: per-part STL, a 3MF and a GLB assembly, a preview PNG, and the
`parts` / `tags` / `geometry` keys of mechanism.json (written atomically)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import manifold3d as m3
import numpy as np
import trimesh

from mpcmech import jsonio
from synth.geometry.parts import UNPRINTABLE_MM3, compose, points_near
from synth.mechanism_io import driver_poses, follower_poses


def _separate_coincident(v: np.ndarray, f: np.ndarray, step: float = 2e-4) -> np.ndarray:
    """Move vertices that share a position (after float32 rounding, as in an STL) with
    another vertex by `step` mm towards the mean of their neighbours. Manifold output may
    have such topologically distinct but coincident vertices where solids touch; an STL
    reader merges them into non-manifold edges. Topology is unchanged."""
    v = v.copy()
    for _ in range(4):
        key = np.ascontiguousarray(v.astype(np.float32)).view(np.dtype((np.void, 12))).ravel()
        _, first, inv, cnt = np.unique(
            key, return_index=True, return_inverse=True, return_counts=True
        )
        dup = (cnt[inv] > 1) & (first[inv] != np.arange(len(v)))
        if not dup.any():
            break
        nb = np.zeros_like(v)
        deg = np.zeros(len(v))
        for a, b in ((0, 1), (1, 2), (2, 0), (1, 0), (2, 1), (0, 2)):
            np.add.at(nb, f[:, a], v[f[:, b]])
            np.add.at(deg, f[:, a], 1.0)
        d = nb[dup] / np.maximum(deg[dup], 1)[:, None] - v[dup]
        v[dup] += step * d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
    return v


def to_trimesh(man: m3.Manifold) -> trimesh.Trimesh:
    """The solid as a trimesh whose vertex positions are distinct in float32, so that the
    STL written from it reads back watertight (see `_separate_coincident`)."""
    mesh = man.to_mesh()
    f = np.asarray(mesh.tri_verts).astype(np.int64)
    v = _separate_coincident(np.asarray(mesh.vert_properties)[:, :3].astype(float), f)
    return trimesh.Trimesh(v, f, process=False)


def clean(man: m3.Manifold, min_volume_mm3: float = 1e-3) -> tuple[m3.Manifold, int]:
    """Drop zero-volume shells left by booleans on near-coincident faces; returns how many."""
    comps = man.decompose()
    keep = [c for c in comps if c.volume() > min_volume_mm3]
    if len(keep) == len(comps):
        return man, 0
    # the shells are disjoint: composed side by side, not unioned (`parts.compose`)
    return compose(keep), len(comps) - len(keep)


def _shell_volumes(mesh: trimesh.Trimesh) -> tuple[np.ndarray, np.ndarray]:
    """Edge-connected shells: (face → shell label, signed volume per shell in mm³, the sum
    of the faces' origin tetrahedra; negative for an inward-wound shell)."""
    labels = trimesh.graph.connected_component_labels(mesh.face_adjacency, len(mesh.faces))
    n = int(labels.max()) + 1 if len(labels) else 0
    tri = mesh.triangles
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
    return labels, np.bincount(labels, weights=vol, minlength=n)


def _without_shells(mesh: trimesh.Trimesh, labels: np.ndarray, drop: np.ndarray) -> trimesh.Trimesh:
    out = trimesh.Trimesh(mesh.vertices, mesh.faces[~drop[labels]], process=False)
    out.remove_unreferenced_vertices()
    return out


def drop_flat_shells(
    mesh: trimesh.Trimesh, min_volume_mm3: float = 1e-3
) -> tuple[trimesh.Trimesh, int]:
    """Drop edge-connected shells of no volume (flat tetrahedra a boolean leaves pinched to
    the body at one vertex, which `clean` cannot see: manifold3d counts a shared vertex as
    connected, an STL's edge-adjacency does not); returns how many."""
    labels, shell_vol = _shell_volumes(mesh)
    flat = np.abs(shell_vol) <= min_volume_mm3
    if len(shell_vol) <= 1 or not flat.any():
        return mesh, 0
    return _without_shells(mesh, labels, flat), int(flat.sum())


def fill_cavities(mesh: trimesh.Trimesh) -> tuple[trimesh.Trimesh, list[float]]:
    """Fill closed voids inside the part: drop its inward-wound shells (negative signed
    volume; a manifold's shells are consistently oriented, so such a shell is the wall
    of a cavity in the material around it). On figure_eight_3r the filled plates, the
    crest keep-outs cut into them and the webs over them enclosed two voids of 5.7 and
    8.1 mm³: sealed pockets that print as nothing useful and that an STL reader counts
    as separate shells. Returns the filled mesh and the voids' volumes (mm³)."""
    labels, shell_vol = _shell_volumes(mesh)
    void = shell_vol < 0
    if len(shell_vol) <= 1 or not void.any():
        return mesh, []
    return _without_shells(mesh, labels, void), [float(-v) for v in shell_vol[void]]


def drop_free_shreds(
    mesh: trimesh.Trimesh,
    contacts: np.ndarray,
    reach_mm: float,
    max_share: float = 0.01,
    unprintable_mm3: float = UNPRINTABLE_MM3,
) -> tuple[trimesh.Trimesh, list[float]]:
    """Drop the small shells, apart from the largest, that carry no designed contact
    (no point of `contacts` within `reach_mm` of them): shreds the carve cut off the
    driver, which would print as loose bits and touch nothing they were made for
    (figure_eight_3r: four of 0.09-40 mm³, the nearest 0.85 mm from any c1;
    fig11_nonuniform_1r: a 69.2 mm³ band fragment, 1.3 mm from the nearest c1). A shell
    that carries a contact, or one over `max_share` of the part, is kept,
    so the integrity check reports it; a band that lost all its contacts shows in the
    contact checks either way.
    Shells under `unprintable_mm3` go whatever they touch: less than one 0.4 × 0.2 × 1 mm
    bead of an FDM printer, a slicer prints nothing of them (rocker_slide_1r1t: a
    0.0067 mm³ chip of a groove wall 0.244 mm from a contact).
    Returns the mesh and the dropped shells' volumes (mm³)."""
    labels, shell_vol = _shell_volumes(mesh)
    n = len(shell_vol)
    if n <= 1:
        return mesh, []
    main = int(np.argmax(shell_vol))
    drop = np.zeros(n, bool)
    for s in range(n):
        if s == main:
            continue
        if 0 < shell_vol[s] < unprintable_mm3:
            drop[s] = True
            continue
        if not 0 < shell_vol[s] <= max_share * shell_vol.sum():
            continue
        shell = trimesh.Trimesh(mesh.vertices, mesh.faces[labels == s], process=False)
        drop[s] = not points_near(shell, contacts, reach_mm).any()
    if not drop.any():
        return mesh, []
    return _without_shells(mesh, labels, drop), [float(v) for v in shell_vol[drop]]


def assembly_scene(
    meshes: dict[str, trimesh.Trimesh], mech: dict[str, Any], t: float = 0.0
) -> trimesh.Scene:
    """The three parts posed in W at driver fraction t."""
    poses = {
        "support": np.eye(4),
        "driver": driver_poses(mech, np.array([t]))[0],
        "follower": follower_poses(mech, np.array([t]))[0],
    }
    colors = {
        "support": [180, 180, 180, 255],
        "driver": [70, 130, 200, 255],
        "follower": [230, 140, 40, 255],
    }
    scene = trimesh.Scene()
    for name, m in meshes.items():
        mm = m.copy()
        mm.visual.face_colors = colors[name]
        scene.add_geometry(mm, node_name=name, geom_name=name, transform=poses[name])
    return scene


def write_parts(
    out: Path, meshes: dict[str, trimesh.Trimesh], mech: dict[str, Any]
) -> dict[str, str]:
    parts_dir = out / "parts"
    parts_dir.mkdir(parents=True, exist_ok=True)
    rel = {}
    for name, m in meshes.items():
        m.export(parts_dir / f"{name}.stl")
        rel[name] = f"parts/{name}.stl"
    scene = assembly_scene(meshes, mech)
    try:
        import lxml  # noqa: F401  (trimesh's 3MF writer needs it)

        (parts_dir / "assembly.3mf").write_bytes(trimesh.exchange.threemf.export_3MF(scene))
    except ImportError:
        pass  # lxml is not installed here: no 3MF (recorded as missing in geometry.assembly)
    scene.export(parts_dir / "assembly.glb")
    return rel


def simplified(mesh: trimesh.Trimesh, tol_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of the mesh simplified by manifold3d within `tol_mm`."""
    mm = m3.Mesh(
        vert_properties=np.asarray(mesh.vertices, np.float32),
        tri_verts=np.asarray(mesh.faces, np.uint32),
    )
    mm.merge()
    s = m3.Manifold(mm).simplify(tol_mm).to_mesh()
    return np.asarray(s.vert_properties)[:, :3], np.asarray(s.tri_verts)


def preview(
    out_png: Path,
    meshes: dict[str, trimesh.Trimesh],
    mech: dict[str, Any],
    fractions: tuple[float, ...] = (0.0, 0.25, 0.5, 0.75),
    max_faces: int = 30000,
) -> None:
    """Assembly at several driver angles, rendered with matplotlib (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    colors = {
        "support": (0.7, 0.7, 0.7, 0.35),
        "driver": (0.27, 0.5, 0.8, 0.9),
        "follower": (0.9, 0.55, 0.15, 0.95),
    }
    fig = plt.figure(figsize=(4 * len(fractions), 4.4))
    rng = np.random.default_rng(0)
    # fewer, larger triangles for drawing (manifold's simplify, 0.15 mm)
    simple = {name: simplified(m, 0.15) for name, m in meshes.items()}
    for a, t in enumerate(fractions):
        ax = fig.add_subplot(1, len(fractions), a + 1, projection="3d")
        scene = assembly_scene(meshes, mech, t)
        allv = []
        for name in ("support", "driver", "follower"):
            tf = scene.graph.get(name)[0]
            v, f = simple[name]
            v = trimesh.transform_points(v, tf)
            if len(f) > max_faces:
                f = f[rng.choice(len(f), max_faces, replace=False)]
            tris = v[f]
            nrm = np.cross(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True) + 1e-12
            shade = 0.45 + 0.55 * np.clip(nrm @ np.array([0.3, -0.5, 0.8]), 0, 1)
            base = np.array(colors[name])
            fc = np.column_stack([base[:3][None] * shade[:, None], np.full(len(f), base[3])])
            ax.add_collection3d(Poly3DCollection(tris, facecolors=fc, linewidths=0))
            if name != "support":
                allv.append(v)
        v = np.concatenate(allv)
        c, r = v.mean(axis=0), (v.max(axis=0) - v.min(axis=0)).max() / 2
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
        ax.view_init(elev=30, azim=-60)
        ax.set_title(f"driver {360 * t:.0f}°")
        ax.set_axis_off()
    fig.tight_layout()
    fig.savefig(out_png, dpi=90)
    plt.close(fig)


def _jsonable(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def update_mechanism(path: Path, updates: dict[str, Any]) -> None:
    """Merge keys into mechanism.json atomically (write a temp file, then replace)."""
    data = json.loads(path.read_text())
    data.update(_jsonable(updates))
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(jsonio.dumps(data, indent=1))
    os.replace(tmp, path)
