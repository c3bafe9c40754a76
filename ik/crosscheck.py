"""Score IK solvers side by side: tip error, pointer tilt and limit compliance by forward
kinematics of the returned joint angles. Joint vectors are never compared: the arm is
redundant, so two correct solvers legitimately return different angles."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal, Protocol

import numpy as np

from ik.kinematics import Kinematics
from ik.result import IKResult

SeedMode = Literal["home", "warm", "random"]
SEED_MODES: tuple[str, ...] = ("home", "warm", "random")


class Solver(Protocol):
    kin: Kinematics

    @property
    def pointer_down(self) -> bool: ...

    def solve(self, target: np.ndarray, seed: np.ndarray | None = None) -> IKResult: ...


def solve_all(
    solver: Solver,
    targets: np.ndarray,
    seed: SeedMode = "home",
    rng: np.random.Generator | None = None,
) -> list[IKResult]:
    """Solve every target with one solver (the CLI's path)."""
    return run_interleaved({"solver": solver}, targets, seed, rng)["solver"]


def run_interleaved(
    solvers: Mapping[str, Solver],
    targets: np.ndarray,
    seed: SeedMode = "home",
    rng: np.random.Generator | None = None,
) -> dict[str, list[IKResult]]:
    """Solve each target with every solver in turn, so timings share the machine's state.

    Seeds: `home` (the model's home pose), `warm` (each solver's previous answer), `random`
    (one uniform draw inside the limits per target, the same for every solver).
    """
    if seed not in SEED_MODES:
        raise ValueError(f"seed must be one of {SEED_MODES}, got {seed!r}")
    if seed == "random" and rng is None:
        rng = np.random.default_rng(0)
    results: dict[str, list[IKResult]] = {name: [] for name in solvers}
    for target in np.asarray(targets, dtype=float):
        q_random = None
        if seed == "random":
            kin = next(iter(solvers.values())).kin
            q_random = kin.random_q(rng)  # type: ignore[arg-type]
        for name, solver in solvers.items():
            previous = results[name][-1].q if results[name] else None
            q_seed = {"home": None, "warm": previous, "random": q_random}[seed]
            results[name].append(solver.solve(target, q_seed))
    return results


def summarize(
    kin: Kinematics, results: Sequence[IKResult], tol_mm: float, max_tilt_deg: float | None
) -> dict[str, float]:
    """Success rate (error <= tol_mm, within limits, tilt <= max_tilt_deg when given) and
    error, tilt, iteration and time statistics."""
    err = np.array([r.error_mm for r in results])
    tilt = np.array([r.tilt_deg for r in results])
    within = np.array([kin.within_limits(r.q) for r in results])
    ok = (err <= tol_mm) & within
    if max_tilt_deg is not None:
        ok &= tilt <= max_tilt_deg
    return {
        "n": len(results),
        "success_rate": float(ok.mean()),
        "converged_rate": float(np.mean([r.converged for r in results])),
        "error_mm_median": float(np.median(err)),
        "error_mm_p95": float(np.percentile(err, 95)),
        "error_mm_max": float(err.max()),
        "tilt_deg_median": float(np.median(tilt)),
        "tilt_deg_max": float(tilt.max()),
        "limit_violations": int((~within).sum()),
        "iterations_median": float(np.median([r.iterations for r in results])),
        "iterations_max": int(max(r.iterations for r in results)),
        "time_ms_median": float(np.median([r.time_ms for r in results])),
    }
