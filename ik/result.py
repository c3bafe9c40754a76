"""The outcome of one IK solve, scored by forward kinematics of the returned joint angles.

Both solvers report through `score`, so `error_mm` and `tilt_deg` always mean the same
thing: what the arm would do with `q`, never a solver's internal estimate.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ik.kinematics import Kinematics

DEFAULT_TOL_M = 1e-4  # both solvers stop once the tip is this close (metres)
DEFAULT_MAX_TILT_DEG = 5.0  # pointer-down solves must keep the pointer this close to vertical


@dataclass(frozen=True, eq=False)
class IKResult:
    q: np.ndarray
    converged: bool
    iterations: int
    error_mm: float
    tilt_deg: float
    time_ms: float

    def to_json(self, target: np.ndarray) -> dict[str, object]:
        return {
            "target": [float(v) for v in target],
            "q": [float(v) for v in self.q],
            "converged": self.converged,
            "iterations": self.iterations,
            "error_mm": self.error_mm,
            "tilt_deg": self.tilt_deg,
            "time_ms": self.time_ms,
        }


def score(
    kin: Kinematics,
    q: np.ndarray,
    target: np.ndarray,
    *,
    iterations: int,
    started: float,
    tol_m: float,
    pointer_down: bool,
    max_tilt_deg: float = DEFAULT_MAX_TILT_DEG,
) -> IKResult:
    """Score `q` with forward kinematics; `started` is a `time.perf_counter()` reading."""
    elapsed_ms = (time.perf_counter() - started) * 1e3
    pos, rot = kin.fk_pose(q)
    error = float(np.linalg.norm(pos - target))
    tilt = float(np.degrees(np.arccos(np.clip(-rot[2, 2], -1.0, 1.0))))
    converged = (
        error <= tol_m and kin.within_limits(q) and (not pointer_down or tilt <= max_tilt_deg)
    )
    return IKResult(
        q=np.array(q, dtype=float),
        converged=bool(converged),
        iterations=int(iterations),
        error_mm=error * 1e3,
        tilt_deg=tilt,
        time_ms=elapsed_ms,
    )
