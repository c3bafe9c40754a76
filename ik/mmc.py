"""Mean of Multiple Computation (MMC) inverse kinematics, vector form (design/MMC.md).

The chain is the redundant set of six vectors L1, L2, L3 (segments), D1 = L1 + L2,
D2 = L2 + L3 and R = L1 + L2 + L3, bound by four triangles. One iteration replaces every
vector by the damped mean of its two computations (one fixed 6x6 matrix times the 6x3
state), clamps the target (and the pointer), rescales the segments to their lengths and
turns them back into the joint-limit cones. There is no Jacobian, gradient or inversion:
joint angles are only read back from the vectors (S-R-S layout, so the read-back is exact).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np

from ik.kinematics import Kinematics
from ik.result import DEFAULT_MAX_TILT_DEG, DEFAULT_TOL_M, IKResult, score

PointerMode = Literal["hard", "soft", "free"]
POINTER_MODES: tuple[str, ...] = ("hard", "soft", "free")

# Rows: L1, L2, L3, D1, D2, R. Each row sums the two computations of that variable.
TRIANGLES = np.array(
    [
        [0, -1, 0, 1, -1, 1],  # L1 = D1 - L2 ; R - D2
        [-1, 0, -1, 1, 1, 0],  # L2 = D1 - L1 ; D2 - L3
        [0, -1, 0, -1, 1, 1],  # L3 = D2 - L2 ; R - D1
        [1, 1, -1, 0, 0, 1],  # D1 = L1 + L2 ; R - L3
        [-1, 1, 1, 0, 0, 1],  # D2 = L2 + L3 ; R - L1
        [1, 0, 1, 1, 1, 0],  # R  = L1 + D2 ; D1 + L3
    ],
    dtype=float,
)
STALL_WINDOW = 100  # iterations between progress checks
STALL_PROGRESS = 0.05  # less than 5 % error reduction over a window is a stall
ROLL_EPS = 1e-9  # below this |sin(pitch)| a roll angle is undefined: keep the previous one
_DOWN = np.array([0.0, 0.0, -1.0])
_UP = -_DOWN


def mean_matrix(damping: float) -> np.ndarray:
    """The fixed damped-mean matrix: X(t+1) = (c1 + c2 + d X(t)) / (2 + d)."""
    if not damping >= 0.0:
        raise ValueError(f"MMC damping must be >= 0 (negative damping diverges), got {damping}")
    return (TRIANGLES + damping * np.eye(6)) / (2.0 + damping)


def _swing(roll: float, pitch: float) -> np.ndarray:
    """Rz(roll) @ Ry(pitch) in closed form (the read-back runs every few iterations)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    return np.array([[cr * cp, -sr, cr * sp], [sr * cp, cr, sr * sp], [-sp, 0.0, cp]])


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class SRSChain:
    """The S-R-S reading of a `Kinematics`: shoulder point, three lengths, roll-pitch pairs.

    Pairs (0, 1), (2, 3), (4, 5) are (roll about the segment before, pitch about local y);
    joint 6 rolls the pointer about its own axis. The layout is verified against the
    model's own forward kinematics, so a model the read-back cannot invert is refused.
    """

    def __init__(self, kin: Kinematics) -> None:
        if kin.n_joints != 7:
            raise ValueError(f"MMC needs the 7-joint S-R-S arm, model has {kin.n_joints} joints")
        self.kin = kin
        self._lo, self._hi = kin.lower.tolist(), kin.upper.tolist()
        zero = np.zeros(7)
        anchors = kin.joint_anchors(zero)
        self.shoulder = anchors[0].copy()
        elbow, wrist = anchors[3], anchors[5]
        tip = kin.fk(zero)
        self.lengths = np.array(
            [
                np.linalg.norm(elbow - self.shoulder),
                np.linalg.norm(wrist - elbow),
                np.linalg.norm(tip - wrist),
            ]
        )
        rng = np.random.default_rng(0)
        for q in [zero, kin.home, *(kin.random_q(rng) for _ in range(5))]:
            if (
                np.linalg.norm(self.tip(q) - kin.fk(q)) > 1e-9
                or np.linalg.norm(self.skeleton(q)[1] - kin.joint_anchors(q)[5]) > 1e-9
            ):
                raise ValueError(
                    "MMC read-back needs an S-R-S chain (yaw/pitch, roll/pitch, roll/pitch, roll "
                    "about +z/+y, arm straight up at q = 0); this model is not one"
                )

    def frames(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Orientations after the shoulder, elbow and wrist pitch joints."""
        ra = _swing(q[0], q[1])
        rb = ra @ _swing(q[2], q[3])
        return ra, rb, rb @ _swing(q[4], q[5])

    def segments(self, q: np.ndarray) -> np.ndarray:
        """L1, L2, L3 as rows of a 3x3 array."""
        frames = self.frames(q)
        return np.array([self.lengths[i] * frames[i][:, 2] for i in range(3)])

    def skeleton(self, q: np.ndarray) -> np.ndarray:
        """World elbow, wrist and tip points."""
        return self.shoulder + np.cumsum(self.segments(q), axis=0)

    def tip(self, q: np.ndarray) -> np.ndarray:
        return self.skeleton(q)[2]

    def read_back(self, segs: np.ndarray, seed: np.ndarray) -> tuple[np.ndarray, bool]:
        """Joint angles whose segments point along `segs`, and whether any had to be clipped.

        Each pair picks, of its two branch candidates, the one within limits closest to the
        seed; an undefined roll keeps the seed's value; the pointer roll is free (seed).
        Plain floats: on 3-vectors they are several times faster than numpy calls.
        """
        q = [float(v) for v in seed]
        lo, hi = self._lo, self._hi
        frame = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        clipped = False
        for pair, (vx, vy, vz) in enumerate(segs.tolist()):
            i = 2 * pair
            (a, b, c), (d, e, f), (g, h, k) = frame
            dx, dy, dz = (
                a * vx + d * vy + g * vz,
                b * vx + e * vy + h * vz,
                c * vx + f * vy + k * vz,
            )
            roll, pitch, outside = self._pair(dx, dy, dz, q[i], q[i + 1], i)
            clipped |= outside
            q[i], q[i + 1] = roll, pitch
            cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
            # frame @ (Rz(roll) @ Ry(pitch))
            frame = tuple(
                (
                    u * cr * cp + v * sr * cp - w * sp,
                    v * cr - u * sr,
                    u * cr * sp + v * sr * sp + w * cp,
                )
                for u, v, w in frame
            )
        if not lo[6] - 1e-6 <= q[6] <= hi[6] + 1e-6:
            q[6] = min(max(q[6], lo[6]), hi[6])
            clipped = True
        return np.array(q), clipped

    def _pair(
        self, dx: float, dy: float, dz: float, roll_seed: float, pitch_seed: float, i: int
    ) -> tuple[float, float, bool]:
        lo, hi = self._lo, self._hi
        if math.hypot(dx, dy) <= ROLL_EPS * math.sqrt(dx * dx + dy * dy + dz * dz):
            rolls = (roll_seed,)
        else:
            r = math.atan2(dy, dx)
            rolls = (r, _wrap(r + math.pi))
        candidates = []
        for r in rolls:
            p = math.atan2(dx * math.cos(r) + dy * math.sin(r), dz)
            violation = max(lo[i] - r, 0.0, r - hi[i]) + max(lo[i + 1] - p, 0.0, p - hi[i + 1])
            distance = abs(r - roll_seed) + abs(p - pitch_seed)
            candidates.append((violation > 1e-6, violation, distance, r, p))
        outside, _, _, r, p = min(candidates)
        return min(max(r, lo[i]), hi[i]), min(max(p, lo[i + 1]), hi[i + 1]), outside


def _into_cone(v: np.ndarray, axis: np.ndarray, cos_max: float, sin_max: float) -> bool:
    """Turn `v` (in place) onto the cone of half-angle acos(cos_max) around unit `axis`."""
    norm = math.sqrt(float(v @ v))
    along = float(v @ axis)
    if along >= cos_max * norm:
        return False
    perp = v - along * axis
    pn = math.sqrt(float(perp @ perp))
    if pn < 1e-12 * norm:  # exactly opposite: any perpendicular will do
        perp = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
        pn = math.sqrt(float(perp @ perp))
    v[:] = norm * (cos_max * axis + (sin_max / pn) * perp)
    return True


@dataclass(frozen=True)
class MMCConfig:
    damping: float = 0.5
    tol_m: float = DEFAULT_TOL_M
    max_iterations: int = 1000  # per attempt (seed, then one restart from home)
    readback_every: int = 10
    pointer: PointerMode = "hard"
    cone_deg: float = 3.0  # soft pointer cone half-angle around straight down
    max_tilt_deg: float = DEFAULT_MAX_TILT_DEG


class MMCSolver:
    """Vector MMC for the 7-joint S-R-S MiniARM; `solve` returns an `IKResult`."""

    def __init__(self, kin: Kinematics, config: MMCConfig | None = None) -> None:
        self.config = cfg = config or MMCConfig()
        if cfg.pointer not in POINTER_MODES:
            raise ValueError(f"pointer mode must be one of {POINTER_MODES}, got {cfg.pointer!r}")
        if cfg.readback_every < 1 or cfg.max_iterations < 1 or not cfg.tol_m > 0:
            raise ValueError("readback_every and max_iterations must be >= 1, tol_m > 0")
        self.matrix = mean_matrix(cfg.damping)
        self.kin = kin
        self.chain = SRSChain(kin)
        self._lengths = self.chain.lengths[:, None]
        # Pitch-like limits that are angles between vectors: shoulder pitch ~ angle(L1, +z),
        # elbow ~ angle(L1, L2), wrist pitch ~ angle(L2, L3). Cones need symmetric ranges,
        # so the narrower side is used; the read-back clips anything the cones miss.
        half = np.minimum(-kin.lower[[1, 3, 5]], kin.upper[[1, 3, 5]])
        self._cone = [(math.cos(a), math.sin(a)) for a in half]
        cone = math.radians(cfg.cone_deg)
        self._pointer_cone = (math.cos(cone), math.sin(cone))
        self._down = _DOWN * self.chain.lengths[2]

    @property
    def pointer_down(self) -> bool:
        return self.config.pointer != "free"

    def solve(self, target: np.ndarray, seed: np.ndarray | None = None) -> IKResult:
        """Joint angles that put the tip site at world `target`; seed defaults to home."""
        started = time.perf_counter()
        target = np.asarray(target, dtype=float)
        kin = self.kin
        q0 = kin.home if seed is None else kin.clip(np.asarray(seed, dtype=float))
        q, iterations, done = self._relax(target, q0)
        if not done and not np.array_equal(q0, kin.home):
            q_restart, more, _ = self._relax(target, kin.home)
            iterations += more
            if np.linalg.norm(kin.fk(q_restart) - target) < np.linalg.norm(kin.fk(q) - target):
                q = q_restart
        return score(
            kin,
            q,
            target,
            iterations=iterations,
            started=started,
            tol_m=self.config.tol_m,
            pointer_down=self.pointer_down,
            max_tilt_deg=self.config.max_tilt_deg,
        )

    def _relax(
        self,
        target: np.ndarray,
        seed: np.ndarray,
        observe: Callable[[np.ndarray], None] | None = None,
    ) -> tuple[np.ndarray, int, bool]:
        """One MMC attempt from `seed`: (joint angles, iterations, converged).

        `observe`, if given, sees the 6x3 state after every iteration (tests check the
        invariants on it).

        Per iteration: the damped-mean product, the clamps, one Gram product x @ x.T from
        which the segment lengths, cone cosines and the tip error all follow as scalars.
        """
        cfg, chain = self.config, self.chain
        r = target - chain.shoulder
        x = np.empty((6, 3))
        y = np.empty_like(x)
        gram = np.empty((6, 6))
        scale = np.empty((3, 1))
        q = seed.copy()
        self._rebuild(x, q, r)
        matrix = self.matrix
        hard, soft = cfg.pointer == "hard", cfg.pointer == "soft"
        tol2 = cfg.tol_m**2
        l1, l2, l3 = (float(v) for v in chain.lengths)
        len2 = l1 * l1 + l2 * l2 + l3 * l3
        (cs, _), (ce, _), (cw, _) = self._cone
        cp = self._pointer_cone[0]
        down = self._down
        window_error = math.inf
        for it in range(1, cfg.max_iterations + 1):
            np.dot(matrix, x, out=y)
            x, y = y, x
            x[5] = r
            if hard:
                x[2] = down
            np.dot(x, x.T, out=gram)
            g0, g1, g2, _, _, g5 = gram.tolist()
            n0, n1, n2 = math.sqrt(g0[0]), math.sqrt(g1[1]), math.sqrt(g2[2])
            if (
                x[0, 2] < cs * n0  # shoulder pitch: angle(L1, +z)
                or g0[1] < ce * n0 * n1  # elbow: angle(L1, L2)
                or g1[2] < cw * n1 * n2  # wrist pitch: angle(L2, L3)
                or (soft and -x[2, 2] < cp * n2)  # pointer cone around straight down
            ):
                err2 = self._constrain(x)
            else:
                s0, s1, s2 = l1 / n0, l2 / n1, l3 / n2
                scale[0, 0], scale[1, 0], scale[2, 0] = s0, s1, s2
                x[:3] *= scale
                # |L1 + L2 + L3 - R|^2 from the Gram entries of the unscaled vectors.
                err2 = (
                    len2
                    + 2.0 * (g0[1] * s0 * s1 + g0[2] * s0 * s2 + g1[2] * s1 * s2)
                    - 2.0 * (g0[5] * s0 + g1[5] * s1 + g2[5] * s2)
                    + g5[5]
                )
            if observe is not None:
                observe(x)
            if err2 < tol2 or it % cfg.readback_every == 0:
                q, clipped = chain.read_back(x[:3], q)
                if clipped:
                    self._rebuild(x, q, r)
                elif err2 < tol2:
                    return q, it, True
            if it % STALL_WINDOW == 0:
                err = math.sqrt(max(err2, 0.0))
                if err > (1.0 - STALL_PROGRESS) * window_error:
                    return q, it, False
                window_error = err
        return chain.read_back(x[:3], q)[0], cfg.max_iterations, False

    def _constrain(self, x: np.ndarray) -> float:
        """The slow path when a cone is active: pointer cone, lengths, joint-limit cones.

        Returns the squared tip error."""
        hard = self.config.pointer == "hard"
        (cs, ss), (ce, se), (cw, sw) = self._cone
        if self.config.pointer == "soft":
            _into_cone(x[2], _DOWN, *self._pointer_cone)
        segs = x[:3]
        segs *= self._lengths / np.sqrt((segs * segs).sum(axis=1, keepdims=True))
        _into_cone(x[0], _UP, cs, ss)
        _into_cone(x[1], x[0] / self.chain.lengths[0], ce, se)
        if hard:  # L3 is clamped: turn L2 onto the wrist cone around it instead
            _into_cone(x[1], _DOWN, cw, sw)
        else:
            _into_cone(x[2], x[1] / self.chain.lengths[1], cw, sw)
        e = segs.sum(axis=0) - x[5]
        return float(e @ e)

    def _rebuild(self, x: np.ndarray, q: np.ndarray, r: np.ndarray) -> None:
        """Reset the six vectors from joint angles (the target stays clamped)."""
        segs = self.chain.segments(q)
        x[:3] = segs
        x[3] = segs[0] + segs[1]
        x[4] = segs[1] + segs[2]
        x[5] = r
