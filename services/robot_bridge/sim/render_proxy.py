"""Lighter stand-ins for the camera images: the Menagerie 2F-85's collision meshes for its base and
mount have 56k triangles between them (of ~70k in the whole collision scene), and a CPU rasteriser
pays per triangle. Each heavy mesh gets a render-only copy simplified by vertex clustering
(vertices snapped to a grid of ``cell`` metres and merged, degenerate faces dropped); the original
geom stays exactly as it was for physics and only leaves the rendered geom group. At 1 mm cells the
copies differ from the originals by at most 0.87 mm (half a cell diagonal), under a pixel in a
256x256 wrist image at 10 cm.
"""

from __future__ import annotations

import mujoco
import numpy as np

# Geom group the heavy originals move to: rendered in neither mode (collision 3, visual 2).
HIDDEN_GROUP = 4


def cluster_vertices(vertices: np.ndarray, faces: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertex-clustering simplification. ``vertices`` (V, 3), ``faces`` (F, 3) int -> the mean vertex of
    each occupied grid cell and the faces whose three corners fall in three different cells (each
    once, orientation kept)."""
    vertices = np.asarray(vertices, dtype=float)
    faces = np.asarray(faces, dtype=np.int64)
    if cell <= 0.0:
        raise ValueError(f"cluster cell must be positive, not {cell}")
    keys = np.floor(vertices / cell).astype(np.int64)
    _, cluster, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.reshape(-1)
    merged = np.zeros((len(counts), 3))
    np.add.at(merged, cluster, vertices)
    merged /= counts[:, None]
    mapped = cluster[faces]
    keep = (mapped[:, 0] != mapped[:, 1]) & (mapped[:, 1] != mapped[:, 2]) & (mapped[:, 0] != mapped[:, 2])
    mapped = mapped[keep]
    # the same triangle from several source faces: keep one (compare as rotation-normalised triples)
    start = np.argmin(mapped, axis=1)
    rolled = mapped[np.arange(len(mapped))[:, None], (start[:, None] + np.arange(3)) % 3]
    _, first = np.unique(rolled, axis=0, return_index=True)
    return merged, rolled[np.sort(first)]


def add_render_proxies(spec: mujoco.MjSpec, model: mujoco.MjModel, min_faces: int, cell: float,
                       group: int) -> list[str]:
    """For every mesh geom in ``group`` with at least ``min_faces`` faces (read from ``model``, the
    compiled ``spec``), add a render-only simplified copy in the same body and pose, and move the
    original to HIDDEN_GROUP. Returns the names of the simplified geoms."""
    done = []
    for g in range(model.ngeom):
        if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_MESH or model.geom_group[g] != group:
            continue
        mesh = int(model.geom_dataid[g])
        nface = int(model.mesh_facenum[mesh])
        if nface < min_faces:
            continue
        v0, nv = int(model.mesh_vertadr[mesh]), int(model.mesh_vertnum[mesh])
        f0 = int(model.mesh_faceadr[mesh])
        vertices, faces = cluster_vertices(model.mesh_vert[v0: v0 + nv], model.mesh_face[f0: f0 + nface], cell)
        name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
        mesh_name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_MESH, mesh)
        proxy_mesh = spec.add_mesh(name=f"{mesh_name}/render_{g}")
        proxy_mesh.uservert = vertices.reshape(-1).tolist()
        proxy_mesh.userface = faces.reshape(-1).tolist()
        # compiled vertices are in the mesh's own (recentred) frame, and the compiled geom pose places
        # that frame in the body: the copy's own recentring is compensated the same way at compile
        body = spec.body(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g])))
        body.add_geom(name=f"{name}/render", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=proxy_mesh.name,
                      pos=model.geom_pos[g].tolist(), quat=model.geom_quat[g].tolist(),
                      rgba=model.geom_rgba[g].tolist(), group=group, contype=0, conaffinity=0, mass=0.0)
        original = _spec_geom(spec, model, g)
        original.group = HIDDEN_GROUP
        done.append(f"{name}/render")
    return done


def _spec_geom(spec: mujoco.MjSpec, model: mujoco.MjModel, g: int):
    name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g)
    if name:
        return spec.geom(name)
    # unnamed geoms: the spec lists a body's geoms in the compiled order
    body = spec.body(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, int(model.geom_bodyid[g])))
    first = int(model.body_geomadr[model.geom_bodyid[g]])
    return body.geoms[g - first]
