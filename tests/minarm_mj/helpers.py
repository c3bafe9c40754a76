"""Shared test helpers for the MuJoCo room."""

import numpy as np

from ik.cell_table import cell_targets
from ik.mmc import MMCSolver


def angles_for(scene, xy, seed_cell):
    """Hover and touch angles for the tip above / pressing an arbitrary table point."""
    centre = np.array([[xy[0], xy[1], scene.cell_centres[0, 2]]])
    hover_t, touch_t = cell_targets(centre, scene.tip_radius)
    solver = MMCSolver(scene.kin)
    hover = solver.solve(hover_t[0], scene.cell_table.hover[seed_cell])
    touch = solver.solve(touch_t[0], hover.q)
    assert hover.error_mm < 1.0 and touch.error_mm < 1.0
    return hover.q, touch.q


def project(scene, camera, points, width, height):
    """Pixel (column, row) of world points in camera `camera`'s frame of width x height
    (the camera fitted to that aspect first, as the renderers do)."""
    import mujoco

    scene.frame_camera(camera, width / height)
    m, d = scene.model, scene.data
    cam = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, camera)
    local = (np.atleast_2d(points) - d.cam_xpos[cam]) @ d.cam_xmat[cam].reshape(3, 3)
    if m.cam_projection[cam] == mujoco.mjtProjection.mjPROJ_ORTHOGRAPHIC:
        scale = height / m.cam_fovy[cam]
        u, v = width / 2 + scale * local[:, 0], height / 2 - scale * local[:, 1]
    else:
        f = height / 2 / np.tan(np.radians(m.cam_fovy[cam]) / 2)
        u = width / 2 + f * local[:, 0] / -local[:, 2]
        v = height / 2 - f * local[:, 1] / -local[:, 2]
    return np.round(u).astype(int), np.round(v).astype(int)


def cell_luma(image, scene, camera, inset=0.1):
    """Median luma over a 5 x 5 grid inside each cell (`inset` of the pitch from its edges),
    so path marks on part of a cell do not decide its colour, (n_cells,)."""
    h, w = image.shape[:2]
    pitch = scene.layout.pitch
    offsets = np.linspace(-(0.5 - inset), 0.5 - inset, 5) * pitch
    grid = np.array([[dx, dy, 0.0] for dx in offsets for dy in offsets])
    luma = image.astype(float).mean(axis=2)
    out = []
    for centre in scene.cell_centres:
        u, v = project(scene, camera, centre + grid, w, h)
        out.append(float(np.median(luma[np.clip(v, 0, h - 1), np.clip(u, 0, w - 1)])))
    return np.array(out)
