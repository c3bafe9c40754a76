"""The checkerboard task with the simulated MiniARM as the real agent.

`ArmEnv` implements the lean `learning.environment.Environment` protocol: every `step` is a
physical move of the arm, and the next state comes from what the contact sensors saw, not
from the action. With the touched cell `t` and the pointer's previous cell `p`:
- a touch of a black cell: reward -sq_dist(p, t) (the step actually travelled), t turns
  white on the board and in the scene;
- a touch of a white cell: reward -v_b;
- a wrong cell is scored like any touch of that cell (the learner sees (s, a) -> t);
- a miss (no cell touched): the state does not change (the pointer still counts as being
  on p, nothing is recoloured) and the move costs -v_b, like any wasted move.
`reset` is free, as on the paper's robot: the arm is put at rest above the start cell with
a full physics reset, so every episode is bitwise reproducible from its start state.

`ArmCheckerboardEnv` is `learning.gym_env.CheckerboardEnv` (same spaces, options and info) on this
back end, with `render_mode="rgb_array"`; registered as "minarm/ArmCheckerboard-v0".
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import mujoco
import numpy as np

from learning.board import Board, BoardSpecError, State
from learning.gym_env import CheckerboardEnv
from learning.reward import default_v_b
from minarm_mj.render import make_renderer, render_rgb
from minarm_mj.scene import BoardLayout, Scene, build_scene
from minarm_mj.simulator import DEFAULT_CONTROL_HZ, DEFAULT_MOVE_TIME, CellMove, Simulator, Tick

ENV_ID = "minarm/ArmCheckerboard-v0"
MoveCallback = Callable[[CellMove], None]


class ArmEnv:
    """A board back end whose transitions are simulated arm moves."""

    def __init__(
        self,
        board: Board,
        v_b: float | None = None,
        *,
        scene: Scene | None = None,
        move_time: float = DEFAULT_MOVE_TIME,
        control_hz: float = DEFAULT_CONTROL_HZ,
        on_move: MoveCallback | None = None,
    ) -> None:
        self.board = board
        self.v_b = default_v_b(board) if v_b is None else float(v_b)
        if not (math.isfinite(self.v_b) and self.v_b >= 0):
            raise ValueError(f"v_b must be >= 0, got {self.v_b}")
        if scene is None:
            scene = build_scene(BoardLayout(board.rows, board.cols))
        if (scene.layout.rows, scene.layout.cols) != (board.rows, board.cols):
            raise BoardSpecError(
                f"the scene's board is {scene.layout.rows}x{scene.layout.cols}, "
                f"the task's {board.rows}x{board.cols}"
            )
        self.scene = scene
        self.sim = Simulator(scene, control_hz=control_hz, move_time=move_time)
        self.on_move = on_move
        self.on_tick: Tick | None = None  # runs every control period (video frames)
        self._sq = board.sq_dist.tolist()
        self._n = board.n_cells
        self.state = board.reset(0)
        self.last_move: CellMove | None = None
        self.sim_time = 0.0  # simulated seconds of all moves so far (resets are free)
        self.reset(self.state)

    def reset(self, state: State) -> State:
        if not (0 <= state.position < self._n and 0 <= state.black < 1 << self._n):
            raise ValueError(
                f"state {state} does not fit the {self.board.rows}x{self.board.cols} board"
            )
        self.state = State(state.position, state.black)
        self.scene.set_board(state.black)
        self.sim.rest_above(state.position)
        self.last_move = None
        return self.state

    def step(self, action: int) -> tuple[State, float, bool]:
        if not 0 <= action < self._n:
            raise ValueError(f"action {action} is not a cell of the board")
        move = self.sim.execute_cell(action, on_tick=self.on_tick)
        self.last_move = move
        self.sim_time += move.move_time
        p, black = self.state
        t = move.touched
        if t is None:
            r = -self.v_b
        else:
            bit = 1 << t
            if black & bit:
                r = -self._sq[p][t]
                black &= ~bit
                self.scene.set_cell_black(t, False)
            else:
                r = -self.v_b
            self.state = State(t, black)
        if self.on_move is not None:
            self.on_move(move)
        return self.state, r, black == 0


class ArmCheckerboardEnv(CheckerboardEnv):
    """`CheckerboardEnv` on the simulated arm; `render()` gives the overview camera's image."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 30}  # noqa: RUF012

    def __init__(
        self,
        board: str | Board | None = "BW/WB/BW/WB",
        start: str | tuple[int, int] | None = "3,0",
        *,
        random_starts: bool = False,
        v_b: float | None = None,
        move_time: float = DEFAULT_MOVE_TIME,
        control_hz: float = DEFAULT_CONTROL_HZ,
        render_mode: str | None = None,
        width: int = 640,
        height: int = 480,
    ) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        geometry = board if isinstance(board, Board) else Board.from_spec(board or "")
        core = ArmEnv(geometry, v_b, move_time=move_time, control_hz=control_hz)
        super().__init__(
            geometry,
            None if random_starts else start,
            random_starts=random_starts,
            core=core,
            render_mode=render_mode,
        )
        self.arm = core
        self._size = (width, height)
        self._renderer: mujoco.Renderer | None = None

    def render(self) -> np.ndarray | None:  # type: ignore[override]
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None:
            self._renderer = make_renderer(self.arm.scene, *self._size)
        return render_rgb(self.arm.scene, self._renderer)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()
