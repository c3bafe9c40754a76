"""The path drawn on the board: numbered arrows from cell to cell, and the pointer's trail.

Marks are MuJoCo user geoms appended to an `mjvScene` after `mjv_updateScene`, so the arm
hides them where it passes over them, they take the scene's lighting and shadows, and the
same marks serve the offscreen videos and the interactive viewer (`viewer.user_scn`).

Every touch the arm makes is one flat arrow from the cell the pointer was on to the cell it
touched, ending at a round badge with the step number: orange for a black cell (the task's
progress), grey for a white one (a wasted move). The start cell gets a green badge without
a number. Arrows run a little to the right of their line of travel, so a move back along
the same pair of cells draws a second, parallel arrow; a cell touched again gets its next
badge beside the first. Numbers are built from the overlay font's glyphs (flat boxes) and
face the camera they are drawn for: upright in every view.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import mujoco
import numpy as np

from minarm_mj.overlay import text_mask
from minarm_mj.scene import Scene

PATH_RGBA = (0.95, 0.38, 0.0, 1.0)  # a touch of a black cell
WASTED_RGBA = (0.5, 0.52, 0.56, 1.0)  # a touch of a white cell
START_RGBA = (0.1, 0.55, 0.25, 1.0)
TRAIL_RGBA = (0.0, 0.5, 1.0, 1.0)
DIGIT_RGBA = (0.06, 0.06, 0.08, 1.0)
BADGE_RADIUS = 0.18  # of the cell pitch
ARROW_WIDTH = 0.09  # of the cell pitch
ARROW_HEAD, ARROW_HEAD_WIDTH = 0.22, 0.28  # head length and width, of the pitch
ARROW_GAP = 0.04  # of the pitch between an arrow's ends and the badges
LANE = 0.08  # of the pitch: arrows run this far right of the line between cell centres
LIFT = 0.0015  # m above the cell tops, so marks never fight the board for depth
TRAIL_STEP = 0.003  # m the tip must move before the trail gets another point
TRAIL_MOVES = 2  # the trail shows the move in progress and the one before it
Z = np.array([0.0, 0.0, 1.0])
# Where a cell's 1st, 2nd, ... badge sits, in pitches from its centre (then it cycles).
SLOTS = ((0.0, 0.0), (0.26, 0.26), (-0.26, -0.26), (0.26, -0.26), (-0.26, 0.26))

BOX, CYLINDER, TRIANGLE, LINE = (
    mujoco.mjtGeom.mjGEOM_BOX,
    mujoco.mjtGeom.mjGEOM_CYLINDER,
    mujoco.mjtGeom.mjGEOM_TRIANGLE,
    mujoco.mjtGeom.mjGEOM_LINE,
)
I3 = np.eye(3)
_ZERO, _I9, _TRAIL = np.zeros(3), np.eye(3).flatten(), np.asarray(TRAIL_RGBA, dtype=np.float32)


@dataclass(frozen=True)
class Step:
    source: int  # cell the pointer was on
    target: int  # cell it touched
    wasted: bool  # the target was already white


class PathMarks:
    """The marks of one episode; `draw` appends them to a scene for a given view."""

    def __init__(self, scene: Scene) -> None:
        self.centres = scene.cell_centres.copy()
        self.pitch = scene.layout.pitch
        self.start: int | None = None
        self.steps: list[Step] = []
        self.trail: list[list[np.ndarray]] = [[]]  # tip points, one list per move
        self.trail_width = 2.0  # pixels (mjGEOM_LINE)
        self._built: dict[tuple[float, float], list[_Geom]] = {}  # per view direction

    def reset(self, start: int) -> None:
        self.start = start
        self.steps = []
        self.trail = [[]]
        self._built.clear()

    def add_step(self, source: int, target: int, wasted: bool) -> None:
        """A touch: one more arrow and badge; the trail starts the next move."""
        self.steps.append(Step(source, target, wasted))
        self.trail = [*self.trail[-(TRAIL_MOVES - 1) :], []]
        self._built.clear()

    def add_tip(self, tip: np.ndarray) -> None:
        last = next((move[-1] for move in reversed(self.trail) if move), None)
        if last is None or np.linalg.norm(tip - last) >= TRAIL_STEP:
            self.trail[-1].append(np.array(tip, dtype=float))

    def badges(self) -> list[tuple[np.ndarray, str, tuple[float, ...]]]:
        """(centre, text, colour) of every badge: the start, then one per step."""
        out = []
        visits: dict[int, int] = {}
        marks = [] if self.start is None else [(self.start, "", START_RGBA)]
        marks += [
            (s.target, str(i), WASTED_RGBA if s.wasted else PATH_RGBA)
            for i, s in enumerate(self.steps, start=1)
        ]
        for cell, text, rgba in marks:
            k = visits.get(cell, 0)
            visits[cell] = k + 1
            dx, dy = SLOTS[k % len(SLOTS)]
            centre = self.centres[cell] + np.array([dx, dy, 0.0]) * self.pitch
            out.append((centre + LIFT * Z, text, rgba))
        return out

    def draw(self, scn: mujoco.MjvScene, right: np.ndarray) -> None:
        """Append the marks to `scn`; digits read left to right along `right` (the view's
        right direction on the table). Stops quietly when the scene is full."""
        key = (round(float(right[0]), 6), round(float(right[1]), 6))
        if key not in self._built:  # arrows, badges and digits change only with a step
            self._built[key] = self._build(right)
        for geom in self._built[key]:
            if not geom.add(scn):
                return
        points = [p for move in self.trail for p in move]
        for a, b in itertools.pairwise(points):
            if not _add_line(scn, self.trail_width, a, b):
                return

    def _build(self, right: np.ndarray) -> list[_Geom]:
        right = np.array([right[0], right[1], 0.0])
        right /= np.linalg.norm(right)
        up = np.cross(Z, right)
        out: list[_Geom] = []
        radius = BADGE_RADIUS * self.pitch
        badges = self.badges()
        for i, (end, _, rgba) in enumerate(badges[1:]):
            out += self._arrow(self._left_from(badges, i), end, radius, rgba)
        for centre, text, rgba in badges:
            # mjv_initGeom reads a cylinder's size as (radius, half-height)
            out.append(_Geom.of(CYLINDER, [radius, LIFT / 2, 0], centre - LIFT / 2 * Z, I3, rgba))
            out += self._digits(centre, text, right, up, radius)
        return out

    def _left_from(self, badges: list, i: int) -> np.ndarray:
        """Centre of the badge step i left from: its source cell's latest badge (badges[j]
        marks the start for j = 0, else step j's target)."""
        source = self.steps[i].source
        for j in range(i, -1, -1):
            if (self.start if j == 0 else self.steps[j - 1].target) == source:
                return badges[j][0]
        return self.centres[source] + LIFT * Z

    def _arrow(self, begin: np.ndarray, end: np.ndarray, radius: float, rgba: tuple) -> list[_Geom]:
        """A flat arrow from badge edge to badge edge: a box shaft and a triangle head."""
        along = end - begin
        length = float(np.linalg.norm(along))
        gap = radius + ARROW_GAP * self.pitch
        head = ARROW_HEAD * self.pitch
        if length < 2 * gap + head:  # badges (nearly) touch: the numbers say it all
            return []
        along /= length
        side = np.cross(along, Z)  # to the right of the line of travel
        tail = begin + along * gap + side * LANE * self.pitch
        tip = end - along * gap + side * LANE * self.pitch
        neck = tip - along * head
        shaft = float(np.linalg.norm(neck - tail))
        half = side * ARROW_HEAD_WIDTH * self.pitch / 2
        return [
            _Geom.of(
                BOX,
                [shaft / 2, ARROW_WIDTH * self.pitch / 2, LIFT / 4],
                (tail + neck) / 2 + LIFT / 4 * Z,  # on the badges' level, LIFT / 2 thick
                np.column_stack([along, -side, Z]),
                rgba,
            ),
            # a triangle spans pos, pos + mat[:, 0] and pos + mat[:, 1]: any one, by shear
            _Geom.of(
                TRIANGLE,
                [1, 1, 1],
                neck - half + LIFT / 2 * Z,  # the head lies on top of the shaft
                np.column_stack([2 * half, half + tip - neck, Z]),
                rgba,
            ),
        ]

    def _digits(
        self, centre: np.ndarray, text: str, right: np.ndarray, up: np.ndarray, radius: float
    ) -> list[_Geom]:
        """`text` in the overlay font on a badge: one flat box per run of lit pixels."""
        if not text:
            return []
        mask = text_mask(text, 1)[:, :-1]  # drop the spacing column after the last glyph
        rows, cols = mask.shape
        pixel = min(1.1 * radius / rows, 1.5 * radius / cols)
        rot = np.column_stack([right, up, Z])
        top = centre + up * pixel * rows / 2 - right * pixel * cols / 2 + LIFT / 4 * Z
        out = []
        for r in range(rows):
            edges = np.flatnonzero(np.diff(np.concatenate([[0], mask[r].astype(int), [0]])))
            for first, stop in zip(edges[::2], edges[1::2], strict=True):
                middle = top + right * pixel * (first + stop) / 2 - up * pixel * (r + 0.5)
                size = [pixel * (stop - first) / 2, pixel / 2, LIFT / 4]
                out.append(_Geom.of(BOX, size, middle, rot, DIGIT_RGBA))
        return out


@dataclass(frozen=True, eq=False)
class _Geom:
    """A user geom's parameters, ready for mjv_initGeom."""

    kind: int
    size: np.ndarray
    pos: np.ndarray
    mat: np.ndarray
    rgba: np.ndarray

    @classmethod
    def of(cls, kind: int, size, pos, mat, rgba) -> _Geom:
        return cls(
            kind,
            np.asarray(size, dtype=float),
            np.asarray(pos, dtype=float),
            np.asarray(mat, dtype=float).flatten(),
            np.asarray(rgba, dtype=np.float32),
        )

    def add(self, scn: mujoco.MjvScene) -> bool:
        """Append to `scn`; False when the scene is full."""
        if scn.ngeom >= scn.maxgeom:
            return False
        mujoco.mjv_initGeom(
            scn.geoms[scn.ngeom], self.kind, self.size, self.pos, self.mat, self.rgba
        )
        scn.ngeom += 1
        return True


def _add_line(scn: mujoco.MjvScene, width: float, a: np.ndarray, b: np.ndarray) -> bool:
    if scn.ngeom >= scn.maxgeom:
        return False
    g = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(g, LINE, _ZERO, _ZERO, _I9, _TRAIL)
    mujoco.mjv_connector(g, LINE, width, a, b)
    scn.ngeom += 1
    return True
