"""Minimum-jerk joint trajectories: the one interpolation profile shared by the simulator,
the device emulator and replay, so their trajectories compare point by point."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def min_jerk(tau: np.ndarray | float) -> np.ndarray:
    """Normalised minimum-jerk position s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5, tau in [0, 1]."""
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return t**3 * (10.0 + t * (-15.0 + 6.0 * t))


def min_jerk_velocity(tau: np.ndarray | float) -> np.ndarray:
    """ds/dtau; its peak is 1.875 at tau = 0.5."""
    t = np.clip(np.asarray(tau, dtype=float), 0.0, 1.0)
    return 30.0 * t**2 * (1.0 - t) ** 2


PEAK_VELOCITY_FACTOR = 1.875  # max ds/dtau of the minimum-jerk profile


@dataclass(frozen=True)
class Segment:
    """One minimum-jerk segment from q0 to q1 over `duration` seconds."""

    q0: np.ndarray
    q1: np.ndarray
    duration: float

    def __post_init__(self) -> None:
        if not self.duration > 0.0:
            raise ValueError(f"segment duration must be positive, got {self.duration}")
        if np.shape(self.q0) != np.shape(self.q1):
            raise ValueError("segment end points have different shapes")

    def position(self, t: float) -> np.ndarray:
        return self.q0 + (self.q1 - self.q0) * min_jerk(t / self.duration)

    def velocity(self, t: float) -> np.ndarray:
        return (self.q1 - self.q0) * min_jerk_velocity(t / self.duration) / self.duration


def stretched_duration(
    q0: np.ndarray, q1: np.ndarray, duration: float, velocity_limit: np.ndarray
) -> float:
    """The shortest duration >= `duration` that keeps every joint under its velocity limit."""
    peak = PEAK_VELOCITY_FACTOR * np.abs(np.asarray(q1) - np.asarray(q0))
    needed = float(np.max(peak / np.asarray(velocity_limit))) if peak.size else 0.0
    return max(float(duration), needed)


class Trajectory:
    """Consecutive minimum-jerk segments through joint-space waypoints."""

    def __init__(self, waypoints: np.ndarray, durations: np.ndarray) -> None:
        points = np.asarray(waypoints, dtype=float)
        times = np.asarray(durations, dtype=float)
        if points.ndim != 2 or len(points) < 2:
            raise ValueError("a trajectory needs at least two waypoints")
        if times.shape != (len(points) - 1,):
            raise ValueError("need one duration per segment")
        self.segments = [
            Segment(points[i], points[i + 1], float(times[i])) for i in range(len(times))
        ]
        self.starts = np.concatenate([[0.0], np.cumsum(times)])

    @property
    def duration(self) -> float:
        return float(self.starts[-1])

    def _locate(self, t: float) -> tuple[Segment, float]:
        i = int(
            np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.segments) - 1)
        )
        return self.segments[i], t - self.starts[i]

    def position(self, t: float) -> np.ndarray:
        seg, local = self._locate(t)
        return seg.position(local)

    def velocity(self, t: float) -> np.ndarray:
        seg, local = self._locate(t)
        return seg.velocity(local)

    def sample(self, times: np.ndarray) -> np.ndarray:
        """Positions at many times at once, (len(times), n_joints): a controller's whole
        setpoint stream in one vectorised call instead of a Python call per tick."""
        t = np.clip(np.asarray(times, dtype=float), 0.0, self.duration)
        i = np.clip(np.searchsorted(self.starts, t, side="right") - 1, 0, len(self.segments) - 1)
        q0 = np.stack([s.q0 for s in self.segments])[i]
        q1 = np.stack([s.q1 for s in self.segments])[i]
        lengths = np.array([s.duration for s in self.segments])[i]
        s = min_jerk((t - self.starts[i]) / lengths)
        return q0 + (q1 - q0) * s[:, None]


CELL_MOVE_PHASES = (0.2, 0.6, 0.2)  # shares of a cell move's time: lift, transfer, press
STILL = 1e-9  # rad: a leg shorter than this is left out


def cell_move_legs(
    points: Sequence[np.ndarray], move_time: float, phases: Sequence[float] = CELL_MOVE_PHASES
) -> list[tuple[int, np.ndarray, float]]:
    """(phase index, end point, nominal duration) of the legs between `points` that move.

    The one cell-move rule of simulator and replay: a leg that would not move is left out
    and its share of the move time goes to the others, so both send the same setpoints.
    """
    legs = [
        (i, np.asarray(b, dtype=float), share)
        for i, (a, b, share) in enumerate(zip(points[:-1], points[1:], phases, strict=True))
        if np.abs(np.asarray(b) - a).max() > STILL
    ]
    if not legs:
        return [(len(phases) - 1, np.asarray(points[-1], dtype=float), move_time)]
    total = sum(share for _, _, share in legs)
    return [(i, q, move_time * share / total) for i, q, share in legs]
