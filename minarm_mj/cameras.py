"""Where the scene's cameras stand: each is fitted to what it must show, for any board.

A camera is given a direction (azimuth, elevation), a lens (vertical field of view) and the
points it must show; `frame_points` then puts it as close as those points allow, in closed
form. The points come from the arm's reach over the board (every cell's hover and touch
pose), so a larger board or another origin gets a camera framed for it, not a fixed pose.

- `overview` (the default, 16:9): the board and the pointer at work, close enough that the
  board spans about half the frame width. The whole arm cannot be in a 16:9 frame that
  wide on the board (the arm stands almost twice as tall as the board is long), so the
  upper arm and the base leave the frame here.
- `arm`: the whole arm, its base and the board, with room at the top for a caption
  (the arm panel of the split layout).
- `board`: orthographic, straight down, row 0 at the top and columns left to right, as
  boards are printed by the CLI.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

OVERVIEW, ARM, BOARD = "overview", "arm", "board"
WIDE = 16 / 9
ARM_PAD = 0.025  # m around the pointer's and wrist's joints (servo case and link radii)
BASE_RADIUS, BASE_HEIGHT = 0.045, 0.12  # m, the base cylinder of models/miniarm.xml
BOARD_MARGIN = 0.15  # of the board's size kept clear around it by the board camera


@dataclass(frozen=True)
class View:
    """A perspective camera: direction, lens, what it must show, frame margins kept clear
    (left, right, top, bottom; fractions of the frame)."""

    azimuth: float  # degrees about +z from +x, where the camera stands seen from its target
    elevation: float  # degrees above the table
    fovy: float  # degrees
    shows: str  # "pointer": board + wrist and pointer; "arm": board + the whole arm + base
    margins: tuple[float, float, float, float]


VIEWS = {
    # From the -y side, slightly behind the arm's plane, so rows run left to right; a long
    # lens keeps the tall arm from dwarfing the flat board.
    OVERVIEW: View(-95.0, 58.0, 15.0, "pointer", (0.03, 0.03, 0.03, 0.03)),
    ARM: View(-90.0, 42.0, 30.0, "arm", (0.03, 0.03, 0.16, 0.03)),
}


def view_axes(azimuth: float, elevation: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right, up and forward unit vectors of a camera at `azimuth`, `elevation` (degrees)."""
    az, el = np.radians(azimuth), np.radians(elevation)
    forward = -np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    return right, np.cross(right, forward), forward


def frame_points(
    points: np.ndarray,
    azimuth: float,
    elevation: float,
    fovy: float,
    aspect: float,
    margins: tuple[float, float, float, float] = (0.03, 0.03, 0.03, 0.03),
) -> np.ndarray:
    """The eye position from which `points` fill the frame as tightly as `margins` allow.

    Each frame edge is a plane through the eye that every point must lie inside: linear in
    the eye, so the tightest fit along each image axis is closed-form; the axis that needs
    the farther eye binds and the other one is centred in its slack.
    """
    right, up, forward = view_axes(azimuth, elevation)
    ty = np.tan(np.radians(fovy) / 2)
    tx = ty * aspect
    left_m, right_m, top_m, bottom_m = margins
    kl, kr = tx * (1 - 2 * left_m), tx * (1 - 2 * right_m)
    kb, kt = ty * (1 - 2 * bottom_m), ty * (1 - 2 * top_m)
    px, py, pz = points @ right, points @ up, points @ forward
    cl, cr = np.min(px + kl * pz), np.min(-px + kr * pz)
    cb, ct = np.min(py + kb * pz), np.min(-py + kt * pz)
    ez = min((cl + cr) / (kl + kr), (cb + ct) / (kb + kt))
    ex = ((cl - kl * ez) - (cr - kr * ez)) / 2
    ey = ((cb - kb * ez) - (ct - kt * ez)) / 2
    return ex * right + ey * up + ez * forward


def _cube(points: np.ndarray, pad: float) -> np.ndarray:
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)])
    return (points[:, None, :] + pad * corners[None]).reshape(-1, 3)


def reach_points(
    joints: np.ndarray, tips: np.ndarray, board_corners: np.ndarray
) -> dict[str, np.ndarray]:
    """What each kind of view must show. `joints`: (n_poses, n_joints, 3) joint anchors,
    `tips`: (n_poses, 3), over every pose the arm takes above the board."""
    ring = np.linspace(0, 2 * np.pi, 16, endpoint=False)
    base = np.array(
        [
            [BASE_RADIUS * np.cos(a), BASE_RADIUS * np.sin(a), z]
            for a in ring
            for z in (0.0, BASE_HEIGHT)
        ]
    )
    pointer = _cube(np.vstack([joints[:, -2:].reshape(-1, 3), tips]), ARM_PAD)
    arm = _cube(np.vstack([joints.reshape(-1, 3), tips]), ARM_PAD)
    above = lambda p: p[p[:, 2] >= 0.0]  # noqa: E731  (the table hides what is below it)
    return {
        "board": board_corners,
        "pointer": np.vstack([board_corners, above(pointer)]),
        "arm": np.vstack([board_corners, above(arm), base]),
    }


def place(
    model: mujoco.MjModel, name: str, points: dict[str, np.ndarray], aspect: float
) -> tuple[list[float], list[float], float]:
    """Fit camera `name` (in VIEWS, or BOARD) to a frame of `aspect`: written into `model`,
    and returned as (pos, xyaxes, fovy) for the MJCF."""
    camera = model.camera(name)
    if name == BOARD:
        corners = points["board"]
        centre = corners.mean(axis=0)
        half = (corners.max(axis=0) - corners.min(axis=0)) / 2
        fovy = 2 * max(half[0], half[1] / aspect) * (1 + BOARD_MARGIN)
        pos = [float(centre[0]), float(centre[1]), 1.0]
        xyaxes = [0.0, -1.0, 0.0, 1.0, 0.0, 0.0]
    else:
        view = VIEWS[name]
        fovy = view.fovy
        eye = frame_points(
            points[view.shows], view.azimuth, view.elevation, fovy, aspect, view.margins
        )
        right, up, _ = view_axes(view.azimuth, view.elevation)
        pos = eye.round(6).tolist()
        xyaxes = [*right.round(6).tolist(), *up.round(6).tolist()]
    x_axis, y_axis = np.asarray(xyaxes[:3]), np.asarray(xyaxes[3:])
    mat = np.column_stack([x_axis, y_axis, np.cross(x_axis, y_axis)])
    mujoco.mju_mat2Quat(camera.quat, mat.flatten())
    camera.pos[:] = pos
    camera.fovy[:] = fovy
    return pos, xyaxes, round(float(fovy), 6)


def free_camera(
    model: mujoco.MjModel, data: mujoco.MjData, name: str
) -> tuple[np.ndarray, float, float, float]:
    """(lookat, distance, azimuth, elevation) of a free camera (`mjvCamera`) that sees what
    camera `name` sees, looking at where its axis meets the table; with the model's free
    camera field of view (`visual/global/fovy`) set to the camera's, the frames match."""
    cam = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    pos = data.cam_xpos[cam].copy()
    forward = -data.cam_xmat[cam].reshape(3, 3)[:, 2]
    distance = -pos[2] / forward[2] if forward[2] < -1e-6 else 1.0
    azimuth = float(np.degrees(np.arctan2(forward[1], forward[0])))
    elevation = float(np.degrees(np.arcsin(np.clip(forward[2], -1.0, 1.0))))
    return pos + distance * forward, float(distance), azimuth, elevation
