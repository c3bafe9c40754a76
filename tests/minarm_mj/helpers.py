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
