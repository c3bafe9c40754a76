"""The MiniARM on a table in front of a generated rows x cols board of cells.

Cells are plain worldbody boxes (one body per cell made large boards 2.3x slower), each with
one contact sensor against the tip geom; colours change at run time via `geom_rgba`. Only
tip-cell and tip-table pairs can collide. Building checks that the arm reaches every cell:
the cell table (hover and touch angles) is solved here and a miss names the cell.

What only a viewer sees is added around that and never touches the physics (a test replays
moves on a copy stripped of it, bit for bit): a gradient sky, a tiled floor around the table
(no contact bits), matte cell materials, one shadow-casting key light besides the headlight,
and cameras fitted to the arm's reach over the board (`minarm_mj.cameras`).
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
from minarm_mj import cameras
from minarm_mj.assets import ARM_XML

CELL_THICKNESS = 0.002  # m; cell tops lie this far above the table
CELL_GAP = 0.002  # m between neighbouring cells (>= 1 mm keeps touches unambiguous)
WHITE = (0.92, 0.92, 0.9, 1.0)
BLACK = (0.08, 0.08, 0.08, 1.0)
TIP_GEOM = "tip"
CAMERA = cameras.OVERVIEW  # the default view (board and pointer, 16:9)
SKY_TOP, SKY_BOTTOM = (0.42, 0.6, 0.78), (0.86, 0.9, 0.94)
FLOOR_RGB = ((0.36, 0.39, 0.43), (0.31, 0.34, 0.38), (0.5, 0.53, 0.57))
TABLE_RGBA = (0.58, 0.45, 0.33, 1.0)
TABLE_HALF_THICKNESS = 0.01  # m
FLOOR_TILES_PER_M = 8  # checker squares per metre
FLOOR_REACH = 3.0  # m of floor beyond the table's edges (past what any camera frames)
FLOOR_GRID = 0.5  # m between the floor's rendering grid lines (fewer vertices to light)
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
    view_points: dict[str, np.ndarray] = field(default_factory=dict)  # what cameras show
    framed: dict[str, float] = field(default_factory=dict)  # camera -> aspect it is fitted to

    def frame_camera(self, name: str, aspect: float) -> None:
        """Fit camera `name` to frames of `aspect` (width / height), in the model and its
        MJCF. Only camera poses change (mj_camlight), never the simulation state."""
        if self.framed.get(name) == aspect or name not in (*cameras.VIEWS, cameras.BOARD):
            return
        pos, xyaxes, fovy = cameras.place(self.model, name, self.view_points, aspect)
        element = self.mjcf_model.find("camera", name)
        element.pos, element.xyaxes, element.fovy = pos, xyaxes, fovy
        self.framed[name] = aspect
        mujoco.mj_camlight(self.model, self.data)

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


def _add_look(root: mjcf.RootElement) -> None:
    """Sky, floor, lights' settings and materials: what a viewer sees, nothing physics reads."""
    vis = root.visual
    # Fast CPU rendering by default (SIM.md): no MSAA, no shadow map; render.make_renderer
    # raises both for quality="high" before its context is made.
    vis.quality.offsamples = 0
    vis.quality.shadowsize = 0
    vis.__getattr__("global").offwidth = 1280
    vis.__getattr__("global").offheight = 720
    vis.__getattr__("global").fovy = cameras.VIEWS[cameras.ARM].fovy  # the viewer's free camera
    vis.headlight.ambient = (0.33, 0.33, 0.33)
    vis.headlight.diffuse = (0.35, 0.35, 0.35)
    vis.headlight.specular = (0.05, 0.05, 0.05)
    vis.rgba.haze = (*SKY_BOTTOM, 1.0)
    vis.map.shadowscale = 0.45  # the shadow map covers the middle of the key light's cone
    asset = root.asset
    asset.add(
        "texture",
        name="sky",
        type="skybox",
        builtin="gradient",
        rgb1=SKY_TOP,
        rgb2=SKY_BOTTOM,
        width=32,
        height=192,
    )
    asset.add(
        "texture",
        name="floor",
        type="2d",
        builtin="checker",
        mark="edge",
        rgb1=FLOOR_RGB[0],
        rgb2=FLOOR_RGB[1],
        markrgb=FLOOR_RGB[2],
        width=128,
        height=128,
    )
    asset.add(
        "material",
        name="floor",
        texture="floor",
        texrepeat=(FLOOR_TILES_PER_M / 2, FLOOR_TILES_PER_M / 2),  # a checker texture is 2 x 2
        texuniform=True,
        specular=0.1,
        reflectance=0.0,
    )
    asset.add("material", name="table", rgba=TABLE_RGBA, specular=0.15, shininess=0.2)
    # Matte cells: a highlight would turn black grey, and geom_rgba (not the material)
    # carries the colour, so recolouring a cell needs no recompile.
    asset.add("material", name="cell", specular=0.0, shininess=0.0, reflectance=0.0)


def _build_mjcf(layout: BoardLayout) -> mjcf.RootElement:
    root = mjcf.from_path(str(ARM_XML))
    root.model = "minarm_scene"
    _add_look(root)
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
        size=[table_half[0], table_half[1], TABLE_HALF_THICKNESS],
        pos=[0.0, 0.0, -TABLE_HALF_THICKNESS],
        material="table",
        contype=SURFACE_CONTYPE,
        conaffinity=SURFACE_CONAFFINITY,
    )
    # One light besides the headlight (each costs fill time on a CPU): the key light, from
    # above and behind the cameras, casts the shadows (drawn when quality="high").
    key = np.array([ox - 0.25, oy - 0.45, 1.0])
    world.add(
        "light",
        name="key",
        type="spot",
        pos=key.round(6).tolist(),
        dir=(np.array([ox, oy, 0.0]) - key).round(6).tolist(),
        cutoff=35,
        exponent=2,
        castshadow=True,
        diffuse=(0.62, 0.62, 0.6),
        specular=(0.2, 0.2, 0.2),
    )
    half_cell = layout.pitch / 2 - CELL_GAP / 2
    for i, centre in enumerate(centres):
        world.add(
            "geom",
            name=f"cell_{i}",
            type="box",
            size=[half_cell, half_cell, CELL_THICKNESS / 2],
            pos=[centre[0], centre[1], CELL_THICKNESS / 2],
            rgba=list(WHITE),
            material="cell",
            contype=SURFACE_CONTYPE,
            conaffinity=SURFACE_CONAFFINITY,
        )
    _add_floor(world, table_half)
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
    # Placeholders: build_scene fits every camera once the arm's reach is known.
    for name in (*cameras.VIEWS, cameras.BOARD):
        world.add(
            "camera",
            name=name,
            pos=[0, 0, 1],
            projection="orthographic" if name == cameras.BOARD else "perspective",
        )
    return root


def _add_floor(world: mjcf.Element, table_half: tuple[float, float]) -> None:
    """The floor the table stands on, as four tiled strips around it rather than one plane
    under it: seen, never touched (no contact bits; added after the cells, so no colliding
    geom changes its id). A plane under the table costs a CPU renderer about a third of
    each frame shading what the table then covers. Strip edges and centres fall on tile
    lines, so the tiling runs on across the seams."""
    tile = 2.0 / FLOOR_TILES_PER_M  # one repeat of the 2 x 2 checker texture
    inner = [tile * math.floor(h / tile) for h in table_half]  # on a tile line, under the table
    far = 2 * tile * math.ceil(FLOOR_REACH / (2 * tile))
    x0, y0 = inner
    strips = (  # centre (x, y), half size (x, y)
        ((-x0 - far / 2, 0.0), (far / 2, y0 + far)),
        ((x0 + far / 2, 0.0), (far / 2, y0 + far)),
        ((0.0, -y0 - far / 2), (x0, far / 2)),
        ((0.0, y0 + far / 2), (x0, far / 2)),
    )
    for i, ((cx, cy), (hx, hy)) in enumerate(strips):
        world.add(
            "geom",
            name=f"floor_{i}",
            type="plane",
            size=[hx, hy, FLOOR_GRID],
            pos=[cx, cy, -2 * TABLE_HALF_THICKNESS],
            material="floor",
            contype=0,
            conaffinity=0,
            group=1,
        )


def _reach_points(scene: Scene) -> dict[str, np.ndarray]:
    """The arm's joints over every pose it takes above the board (each cell's hover and
    touch pose, or only the home pose without a cell table), and the board's corners."""
    kin, layout = scene.kin, scene.layout
    poses = [kin.home]
    if scene.cell_table is not None:
        poses += [*scene.cell_table.hover, *scene.cell_table.touch]
    ox, oy = layout.origin
    hx, hy = layout.rows * layout.pitch / 2, layout.cols * layout.pitch / 2
    board = np.array([[ox + sx * hx, oy + sy * hy, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
    return cameras.reach_points(
        np.array([kin.joint_anchors(q) for q in poses]),
        np.array([kin.fk(q) for q in poses]),
        board,
    )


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
    scene.view_points = _reach_points(scene)
    for name in (*cameras.VIEWS, cameras.BOARD):
        scene.frame_camera(name, cameras.WIDE)
    scene.reset()
    return scene
