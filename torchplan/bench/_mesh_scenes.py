"""Generated mesh scenes for the mesh benchmarks: an apartment of open triangle meshes.

The apartment of the piano mover's problem (``tp.scenes.piano``: three rooms in a row, 12 x 6 x
2.7 m, two 1.4 m doors, furniture) rebuilt as one triangle soup the way modelling tools export
rooms: every box face tessellated into a grid of triangles, faces that rest on the floor or
touch the ceiling left out, a few triangles missing here and there, and open bowls and lamp
shades (spheres with a cap cut off) on the furniture. Nothing is watertight. The triangle
count is set by the tessellation, so the same rooms come at any size from a few thousand to
millions of triangles. Everything is a pure function of the arguments.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["apartment_mesh", "cover_spheres", "piano_body_mesh", "write_piano_cfg"]

# fraction of the triangle budget spent on the clutter (bowls, shades) rather than the rooms
_CLUTTER_SHARE = 0.15
# fraction of the room triangles removed at random (holes smaller than a tessellation cell)
_HOLE_SHARE = 0.002


def _grid_face(corner, u, v, nu: int, nv: int) -> tuple[np.ndarray, np.ndarray]:
    """A planar rectangle ``corner + s u + t v`` (s, t in [0, 1]) as ``2 nu nv`` triangles."""
    s = np.linspace(0.0, 1.0, nu + 1)
    t = np.linspace(0.0, 1.0, nv + 1)
    ss, tt = np.meshgrid(s, t, indexing="ij")
    verts = corner + ss.reshape(-1, 1) * u + tt.reshape(-1, 1) * v
    idx = np.arange((nu + 1) * (nv + 1)).reshape(nu + 1, nv + 1)
    a, b = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel()
    c, d = idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    faces = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return verts, faces


def _box_faces(lo, hi, cell: float, skip: set[str]):
    """The six faces of an axis-aligned box (outward winding), tessellated at ``cell`` metres;
    faces named in ``skip`` (``"-z"``, ``"+z"``, ...) are left out."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    size = hi - lo
    parts = []
    for axis in range(3):
        a, b = (axis + 1) % 3, (axis + 2) % 3
        for side, name in ((0, f"-{'xyz'[axis]}"), (1, f"+{'xyz'[axis]}")):
            if name in skip:
                continue
            corner = lo.copy()
            corner[axis] = hi[axis] if side else lo[axis]
            u, v = np.zeros(3), np.zeros(3)
            u[a], v[b] = size[a], size[b]
            if side == 0:  # keep the winding outward
                u, v = v, u
            nu = max(1, math.ceil(np.linalg.norm(u) / cell))
            nv = max(1, math.ceil(np.linalg.norm(v) / cell))
            parts.append(_grid_face(corner, u, v, nu, nv))
    return parts


def _box_area(lo, hi, skip: set[str]) -> float:
    size = np.asarray(hi, float) - np.asarray(lo, float)
    area = 0.0
    for axis in range(3):
        a, b = (axis + 1) % 3, (axis + 2) % 3
        for name in (f"-{'xyz'[axis]}", f"+{'xyz'[axis]}"):
            if name not in skip:
                area += size[a] * size[b]
    return area


def _open_sphere(center, radius: float, cut: float, subdivisions: int):
    """An icosphere with the cap above ``cut`` (in radii, -1..1, along z) removed: a bowl when
    the cap is on top, a lamp shade when it is below (``cut`` < 0 flips it)."""
    import trimesh

    ball = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    tri_z = ball.vertices[ball.faces][:, :, 2].mean(1) / radius
    keep = tri_z < cut if cut > 0 else tri_z > cut
    verts = ball.vertices + np.asarray(center, float)
    return verts, ball.faces[keep]


def _rooms():
    """The apartment's boxes (lo, hi) with the faces each leaves out (floor and ceiling contact)."""
    from torchplan.scenes._rigid import APARTMENT_SIZE, apartment_boxes

    lz = APARTMENT_SIZE[2]
    out = []
    for row in apartment_boxes():
        centre, size = row[:3], row[7:10]
        lo, hi = centre - size / 2, centre + size / 2
        skip = set()
        if abs(lo[2]) < 1e-9:
            skip.add("-z")  # resting on the floor
        if abs(hi[2] - lz) < 1e-9:
            skip.add("+z")  # touching the ceiling
        out.append((lo, hi, skip))
    return out


def apartment_mesh(num_triangles: int = 100_000, *, seed: int = 0):
    """The apartment as one open triangle mesh of about ``num_triangles`` triangles (metres).

    Returns a ``trimesh.Trimesh`` (not processed: vertices of different faces are not merged,
    as in exported scenes), spanning 12.4 x 6.4 x 2.9 m with the walls. The piano mover's
    problem of ``tp.scenes.piano`` (its start, goal and bounds) stays solvable in it.
    """
    import trimesh

    if num_triangles < 2000:
        raise ValueError(f"apartment_mesh(num_triangles): expected >= 2000, got {num_triangles}")
    rng = np.random.default_rng(seed)
    rooms = _rooms()
    area = sum(_box_area(lo, hi, skip) for lo, hi, skip in rooms)
    room_tris = (1 - _CLUTTER_SHARE) * num_triangles
    cell = math.sqrt(2 * area / room_tris)
    verts, faces, offset = [], [], 0
    for lo, hi, skip in rooms:
        for v, f in _box_faces(lo, hi, cell, skip):
            verts.append(v)
            faces.append(f + offset)
            offset += len(v)
    faces_all = np.concatenate(faces)
    holes = rng.random(len(faces_all)) < _HOLE_SHARE
    faces = [faces_all[~holes]]
    verts = [np.concatenate(verts)]
    offset = len(verts[0])
    # clutter on the furniture tops: bowls (open on top) and shades (open below)
    tops = [(lo, hi) for lo, hi, _ in rooms if hi[2] < 2.2 and (hi - lo)[:2].min() > 0.35]
    per_object = 1280 * 0.6  # triangles of an open icosphere of subdivision 3
    count = max(1, round(_CLUTTER_SHARE * num_triangles / per_object))
    for i in range(count):
        lo, hi = tops[i % len(tops)]
        radius = rng.uniform(0.05, 0.15)
        xy = rng.uniform(lo[:2] + radius, hi[:2] - radius)
        cut = rng.uniform(0.2, 0.6) * (1 if i % 2 else -1)
        v, f = _open_sphere([xy[0], xy[1], hi[2] + radius * 1.02], radius, cut, 3)
        verts.append(v)
        faces.append(f + offset)
        offset += len(v)
    return trimesh.Trimesh(np.concatenate(verts), np.concatenate(faces), process=False)


def cover_spheres(mesh, cells: int = 12) -> np.ndarray:
    """(S, 4) spheres containing every surface point of ``mesh``: one per cell (of ``cells``
    along the longest side) that holds a vertex of the surface split to half a cell, radius
    ``pitch (1 + sqrt 3) / 2`` (every surface point is within half a cell of such a vertex,
    which is within half a cell diagonal of its cell's centre). Coarse and instant: a stand-in
    for fitted spheres where only conservativeness matters.
    """
    import trimesh

    pitch = float(np.ptp(mesh.vertices, axis=0).max()) / cells
    verts, _ = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=pitch / 2)
    cell = np.unique(np.floor(verts / pitch).astype(np.int64), axis=0)
    radius = pitch * (1 + math.sqrt(3)) / 2
    return np.concatenate([(cell + 0.5) * pitch, np.full((len(cell), 1), radius)], 1)


def piano_body_mesh(subdivisions: int = 0):
    """The piano's body (``tp.scenes.piano``'s parts) as one mesh in its body frame, each face
    split in four ``subdivisions`` times (72 triangles times 4**subdivisions)."""
    import trimesh

    from torchplan.scenes._bodies import body_mesh
    from torchplan.scenes._rigid import piano_parts

    mesh = body_mesh(piano_parts())
    verts, faces = mesh.vertices, mesh.faces
    for _ in range(subdivisions):
        verts, faces = trimesh.remesh.subdivide(verts, faces)
    return trimesh.Trimesh(verts, faces, process=False)


def write_piano_cfg(folder: str | Path, num_triangles: int = 100_000, *, seed: int = 0):
    """Write the mesh piano mover's problem as an OMPL.app problem: ``piano_env.stl`` (the
    apartment), ``piano_robot.stl`` (the body, 1152 triangles) and ``piano.cfg`` in ``folder``.

    The start and goal are ``tp.scenes.piano``'s, moved to OMPL.app's robot frame (the body
    file's joined vertex mean, see ``tp.scenes.load_omplapp``). Returns ``(cfg path, spheres
    (S, 4))``: the piano's covering spheres in that frame.
    """
    import torch

    from torchplan._rotations import euler_to_matrix
    from torchplan.scenes._bodies import body_spheres
    from torchplan.scenes._omplapp import read_omplapp_mesh
    from torchplan.scenes._rigid import APARTMENT_SIZE, piano_parts

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    apartment_mesh(num_triangles, seed=seed).export(folder / "piano_env.stl")
    piano_body_mesh(2).export(folder / "piano_robot.stl")
    _, offset = read_omplapp_mesh(folder / "piano_robot.stl", centre=True)
    lx, ly, lz = APARTMENT_SIZE
    lines = [
        "[problem]",
        "name = mesh_piano",
        "robot = piano_robot.stl",
        "world = piano_env.stl",
    ]
    for label, (x, y, z, yaw) in (
        ("start", (2.2, 3.6, 0.75, math.pi / 2)),
        ("goal", (10.2, 2.2, 0.75, math.pi / 2)),
    ):
        rot = euler_to_matrix(torch.tensor([yaw, 0.0, 0.0], dtype=torch.float64)).numpy()
        pos = np.array([x, y, z]) + rot @ offset
        lines += [f"{label}.{a} = {v!r}" for a, v in zip("xyz", pos.tolist())]
        lines += [f"{label}.theta = {yaw!r}", f"{label}.axis.x = 0", f"{label}.axis.y = 0"]
        lines += [f"{label}.axis.z = 1"]
    lines += [f"volume.min.{a} = 0.3" for a in "xyz"]
    lines += [f"volume.max.x = {lx - 0.3}", f"volume.max.y = {ly - 0.3}"]
    lines += [f"volume.max.z = {lz - 0.3}", "", "[benchmark]", "time_limit = 60.0", ""]
    path = folder / "piano.cfg"
    path.write_text("\n".join(lines))
    spheres = body_spheres(piano_parts()).copy()
    spheres[:, :3] -= offset
    return path, spheres
