"""Render-only simplified copies of the gripper's heavy collision meshes: far fewer triangles, the
same shape within the grid cell, the same images, and physics untouched."""

import mujoco
import numpy as np

from services.robot_bridge.sim.cell import SimCell
from services.robot_bridge.sim.config import SimConfig
from services.robot_bridge.sim.render import COLLISION_GROUP
from services.robot_bridge.sim.render_proxy import HIDDEN_GROUP, cluster_vertices
from services.robot_bridge.sim.setup import reset_sim


def _sphere(radius: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A UV sphere with n rings and 2n segments."""
    theta = np.linspace(0.0, np.pi, n + 1)[1:-1]
    phi = np.linspace(0.0, 2 * np.pi, 2 * n, endpoint=False)
    ring = np.stack([np.outer(np.sin(theta), np.cos(phi)), np.outer(np.sin(theta), np.sin(phi)),
                     np.repeat(np.cos(theta)[:, None], 2 * n, axis=1)], axis=-1).reshape(-1, 3)
    vertices = np.vstack([ring, [[0, 0, 1], [0, 0, -1]]]) * radius
    top, bottom, m = len(ring), len(ring) + 1, 2 * n
    faces = []
    for j in range(m):
        faces.append([top, j, (j + 1) % m])
        faces.append([bottom, (n - 2) * m + (j + 1) % m, (n - 2) * m + j])
    for i in range(n - 2):
        for j in range(m):
            a, b, c, d = i * m + j, i * m + (j + 1) % m, (i + 1) * m + j, (i + 1) * m + (j + 1) % m
            faces += [[a, c, b], [b, c, d]]
    return vertices, np.array(faces)


def test_vertex_clustering_keeps_the_shape_within_a_cell_with_far_fewer_faces():
    vertices, faces = _sphere(0.02, 60)
    cell = 0.002
    merged, kept = cluster_vertices(vertices, faces, cell)
    assert len(kept) < len(faces) / 4
    radius = np.linalg.norm(merged, axis=1)
    # a cell's mean vertex lies inside the cell, within its diagonal of a sphere point
    assert np.all(np.abs(radius - 0.02) <= cell * np.sqrt(3))
    assert np.all(kept[:, 0] != kept[:, 1]) and np.all(kept[:, 1] != kept[:, 2]) and np.all(kept[:, 0] != kept[:, 2])
    assert len(np.unique(np.sort(kept, axis=1), axis=0)) == len(kept)  # no triangle twice
    # orientation kept: outward normals stay outward
    a, b, c = merged[kept[:, 0]], merged[kept[:, 1]], merged[kept[:, 2]]
    normals = np.cross(b - a, c - a)
    assert np.mean(np.einsum("ij,ij->i", normals, a + b + c) > 0) > 0.98


def test_the_gripper_is_drawn_from_lighter_copies_with_the_same_images_and_physics():
    plain, light = SimCell(SimConfig(render_proxy_cell_m=0.0)), SimCell(SimConfig())
    try:
        m0, m1 = plain.model, light.model
        faces = lambda m, g: int(m.mesh_facenum[m.geom_dataid[g]])  # noqa: E731
        drawn = lambda m: sum(faces(m, g) for g in range(m.ngeom)  # noqa: E731
                              if m.geom_group[g] == COLLISION_GROUP and m.geom_type[g] == mujoco.mjtGeom.mjGEOM_MESH)
        assert drawn(m1) < 0.45 * drawn(m0)
        proxies = [g for g in range(m1.ngeom)
                   if (mujoco.mj_id2name(m1, mujoco.mjtObj.mjOBJ_GEOM, g) or "").endswith("/render")]
        assert proxies and all(m1.geom_contype[g] == 0 and m1.geom_conaffinity[g] == 0 for g in proxies)
        assert np.sum(m1.geom_group == HIDDEN_GROUP) == len(proxies)
        np.testing.assert_allclose(m1.body_mass, m0.body_mass)
        np.testing.assert_allclose(m1.body_inertia, m0.body_inertia)
        for task in ("cpu", "ram"):
            for cell in (plain, light):
                reset_sim(cell, task, "test", 2)
            for cam in ("wrist", "side"):
                a, b = plain.render(cam, 256, 256).astype(int), light.render(cam, 256, 256).astype(int)
                assert np.abs(a - b).mean() < 0.2, (task, cam)
    finally:
        plain.close()
        light.close()
