"""The MiniARM on a table in front of a generated rows x cols board of cells.

Cells are plain worldbody boxes (one body per cell made large boards 2.3x slower), each with
one contact sensor against the tip geom; colours change at run time via `geom_rgba`. Only
tip-cell and tip-table pairs can collide. Building checks that the arm reaches every cell:
the cell table (hover and touch angles) is solved here and a miss names the cell.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np
from dm_control import mjcf

from ik.cell_table import CellTable, build_cell_table
from ik.kinematics import Kinematics
from ik.mmc import MMCSolver
from learning.runs import write_atomic
from minarm_mj.assets import ARM_XML

CELL_THICKNESS = 0.002  # m; cell tops lie this far above the table
CELL_GAP = 0.002  # m between neighbouring cells (>= 1 mm keeps touches unambiguous)
WHITE = (0.92, 0.92, 0.9, 1.0)
BLACK = (0.08, 0.08, 0.08, 1.0)
TIP_GEOM = "tip"
CAMERA = "overview"
# Collision bits: the tip (contype 2) meets cells and the table (conaffinity 2); nothing else.
SURFACE_CONTYPE, SURFACE_CONAFFINITY = 1, 2


@dataclass(frozen=True)
class BoardLayout:
    """Board size and placement. `origin` is the board centre (x, y) on the table, metres.

    Cell (r, c) (index r * cols + c, as in learning.board) lies at
    x = origin_x + ((rows - 1) / 2 - r) * pitch, y = origin_y - (c - (cols - 1) / 2) * pitch:
    row 0 is farthest from the arm and columns run left to right seen from behind the arm.
    """

    rows: int = 4
    cols: int = 2
    pitch: float = 0.04
    origin: tuple[float, float] = (0.22, 0.0)

    def __post_init__(self) -> None:
        if not (isinstance(self.rows, int) and isinstance(self.cols, int)):
            raise ValueError("board rows and cols must be integers")
        if self.rows < 1 or self.cols < 1:
            raise ValueError(f"board needs rows >= 1 and cols >= 1, got {self.rows}x{self.cols}")
        if not (math.isfinite(self.pitch) and self.pitch > CELL_GAP + 1e-3):
            raise ValueError(
                f"cell pitch must be finite and > {CELL_GAP + 1e-3:g} m, got {self.pitch}"
            )
        if len(self.origin) != 2 or not all(math.isfinite(v) for v in self.origin):
            raise ValueError(f"board origin must be two finite numbers (x, y), got {self.origin}")

    @property
    def n_cells(self) -> int:
        return self.rows * self.cols

    def cell_centres(self) -> np.ndarray:
        """Centres of the cell top surfaces, world metres, (n_cells, 3)."""
        r, c = np.divmod(np.arange(self.n_cells), self.cols)
        x = self.origin[0] + ((self.rows - 1) / 2 - r) * self.pitch
        y = self.origin[1] - (c - (self.cols - 1) / 2) * self.pitch
        return np.column_stack([x, y, np.full(self.n_cells, CELL_THICKNESS)])

    def cell_label(self, i: int) -> str:
        r, c = divmod(i, self.cols)
        return f"cell {i} (row {r}, col {c})"


@dataclass(eq=False)
class Scene:
    """A compiled scene: model, data, the arm's kinematics, the board and its cell table."""

    layout: BoardLayout
    mjcf_model: mjcf.RootElement
    model: mujoco.MjModel
    data: mujoco.MjData
    kin: Kinematics
    cell_geom_ids: np.ndarray
    cell_sensor_ids: np.ndarray
    cell_centres: np.ndarray
    tip_geom_id: int
    tip_site_id: int
    tip_radius: float
    cell_table: CellTable | None = None
    actuator_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))

    def set_cell_black(self, i: int, black: bool) -> None:
        """Recolour cell i; shows at the next render (no recompile)."""
        self.model.geom_rgba[self.cell_geom_ids[i]] = BLACK if black else WHITE

    def set_board(self, black_mask: int) -> None:
        for i in range(self.layout.n_cells):
            self.set_cell_black(i, bool(black_mask >> i & 1))

    def reset(self) -> None:
        """Home keyframe, forward kinematics up to date."""
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.home_key)
        mujoco.mj_forward(self.model, self.data)

    @property
    def home_key(self) -> int:
        return mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_KEY, "home")

    def tip_on_cells(self) -> np.ndarray:
        """Tip-site positions with the tip sphere resting on each cell centre, (n_cells, 3)."""
        return self.cell_centres + np.array([0.0, 0.0, self.tip_radius])

    def to_xml(self) -> str:
        return self.mjcf_model.to_xml_string()

    def export(self, path: str | Path) -> Path:
        """Write the scene as standalone MJCF (atomically) and check plain MuJoCo loads it."""
        path = Path(path)
        xml = self.to_xml()
        mujoco.MjModel.from_xml_string(xml)  # refuse to write what MuJoCo cannot read
        write_atomic(path, xml.encode())
        return path


def _look_at(eye: np.ndarray, target: np.ndarray) -> list[float]:
    forward = (target - eye) / np.linalg.norm(target - eye)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return [*right.round(6).tolist(), *up.round(6).tolist()]


def _build_mjcf(layout: BoardLayout) -> mjcf.RootElement:
    root = mjcf.from_path(str(ARM_XML))
    root.model = "minarm_scene"
    # Fast CPU rendering (SIM.md): no MSAA, no shadows, a brighter headlight instead.
    root.visual.quality.offsamples = 0
    root.visual.quality.shadowsize = 0
    root.visual.headlight.ambient = (0.45, 0.45, 0.45)
    root.visual.headlight.diffuse = (0.7, 0.7, 0.7)
    root.visual.headlight.specular = (0.1, 0.1, 0.1)
    root.visual.__getattr__("global").offwidth = 1280
    root.visual.__getattr__("global").offheight = 720
    world = root.worldbody
    centres = layout.cell_centres()
    half_x = layout.rows * layout.pitch / 2
    half_y = layout.cols * layout.pitch / 2
    ox, oy = layout.origin
    table_half = (
        max(0.35, abs(ox) + half_x + 0.1),
        max(0.3, abs(oy) + half_y + 0.1),
    )
    world.add(
        "geom",
        name="table",
        type="box",
        size=[table_half[0], table_half[1], 0.01],
        pos=[0.0, 0.0, -0.01],
        rgba=[0.55, 0.42, 0.3, 1],
        contype=SURFACE_CONTYPE,
        conaffinity=SURFACE_CONAFFINITY,
    )
    world.add("light", name="top", pos=[ox, oy, 1.2], dir=[0, 0, -1], castshadow=False)
    half_cell = layout.pitch / 2 - CELL_GAP / 2
    for i, centre in enumerate(centres):
        world.add(
            "geom",
            name=f"cell_{i}",
            type="box",
            size=[half_cell, half_cell, CELL_THICKNESS / 2],
            pos=[centre[0], centre[1], CELL_THICKNESS / 2],
            rgba=list(WHITE),
            contype=SURFACE_CONTYPE,
            conaffinity=SURFACE_CONAFFINITY,
        )
    tip = root.find("geom", TIP_GEOM)
    for i in range(len(centres)):
        root.sensor.add(
            "contact",
            name=f"touch_{i}",
            geom1=f"cell_{i}",
            geom2=tip,
            num=1,
            data="found force",
            reduce="maxforce",
        )
    span = max(half_x, half_y, 0.12)
    target = np.array([ox * 0.6, oy, 0.08])
    eye = target + np.array([0.9, -1.1, 0.9]) * (span + 0.25)
    world.add("camera", name=CAMERA, pos=eye.round(6).tolist(), xyaxes=_look_at(eye, target))
    return root


def build_scene(
    layout: BoardLayout | None = None,
    *,
    check_reach: bool = True,
    cache_dir: Path | None = None,
) -> Scene:
    """Compile arm + table + board; with `check_reach`, solve the cell table (MMC) and raise
    `UnreachableCellError` naming the first cell the arm misses by more than 1 mm."""
    layout = layout or BoardLayout()
    root = _build_mjcf(layout)
    model = mujoco.MjModel.from_xml_string(root.to_xml_string())
    data = mujoco.MjData(model)
    kin = Kinematics.from_model(model)
    n = layout.n_cells
    cell_geoms = np.array(
        [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"cell_{i}") for i in range(n)]
    )
    sensors = np.array(
        [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"touch_{i}") for i in range(n)]
    )
    tip_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, TIP_GEOM)
    joint_ids = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in kin.joint_names]
    actuators = np.array(
        [int(np.flatnonzero(model.actuator_trnid[:, 0] == j)[0]) for j in joint_ids]
    )
    scene = Scene(
        layout=layout,
        mjcf_model=root,
        model=model,
        data=data,
        kin=kin,
        cell_geom_ids=cell_geoms,
        cell_sensor_ids=sensors,
        cell_centres=layout.cell_centres(),
        tip_geom_id=tip_geom,
        tip_site_id=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, kin.tip_site),
        tip_radius=float(model.geom_size[tip_geom, 0]),
        actuator_ids=actuators,
    )
    if check_reach:
        scene.cell_table = build_cell_table(
            MMCSolver(kin),
            scene.cell_centres,
            tip_radius=scene.tip_radius,
            labels=[layout.cell_label(i) for i in range(n)],
            cache_dir=cache_dir,
        )
    scene.reset()
    return scene
