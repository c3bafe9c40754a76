"""The arm's kinematic chain read from a compiled MuJoCo model: the one source of geometry.

Everything downstream (MMC, mink, cell tables, the hardware bridge and its emulator) takes
joint names, limits, servo speeds, the home pose and forward kinematics from `Kinematics`,
so no figure is typed twice. Forward kinematics replays MuJoCo's own body/joint transform
rules in numpy, so it needs no MjData and agrees with `site_xpos` to rounding error.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

TIP_SITE = "tip"
HOME_KEY = "home"
VELOCITY_LIMIT_NUMERIC = "velocity_limit"
LIMIT_TOL = 1e-6  # rad: a joint counts as within its range up to this slack


def _quat_to_mat(quat: np.ndarray) -> np.ndarray:
    mat = np.zeros(9)
    mujoco.mju_quat2Mat(mat, np.asarray(quat, dtype=float))
    return mat.reshape(3, 3)


@dataclass(frozen=True, eq=False)
class _Link:
    """One body on the chain from the world to the tip site, with its hinge (if any)."""

    pos: np.ndarray  # body position in the parent frame
    rot: np.ndarray  # body orientation in the parent frame
    joint: int  # index into the chain's joints, or -1 for a welded body
    axis: np.ndarray  # hinge axis in the body frame
    anchor: np.ndarray  # hinge position in the body frame


@dataclass(frozen=True, eq=False)
class Kinematics:
    """Joint names, limits, servo speeds, home pose and forward kinematics of the arm.

    Joints are the hinges on the path from the world to the tip site, in model order; `q`
    vectors everywhere use that order. `qpos_adr`/`dof_adr` map them into MjData.
    """

    joint_names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity_limit: np.ndarray
    home: np.ndarray
    tip_site: str
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    _links: tuple[_Link, ...]
    _site_pos: np.ndarray
    _site_rot: np.ndarray

    def __post_init__(self) -> None:
        links = self._links
        axes = np.array([link.axis for link in links])
        skew = np.zeros((len(links), 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
        skew -= skew.transpose(0, 2, 1)
        stacked = {
            "_pos": np.array([link.pos for link in links]),
            "_rot": np.array([link.rot for link in links]),
            "_anchor": np.array([link.anchor for link in links]),
            "_skew": skew,
            "_outer": axes[:, :, None] * axes[:, None, :],
            "_link_has_joint": np.array([link.joint >= 0 for link in links]),
            "_link_joint": np.array([link.joint for link in links if link.joint >= 0], dtype=int),
        }
        for name, value in stacked.items():
            object.__setattr__(self, name, value)

    @classmethod
    def from_xml(cls, path: str | Path, tip_site: str = TIP_SITE) -> Kinematics:
        return cls.from_model(mujoco.MjModel.from_xml_path(str(path)), tip_site)

    @classmethod
    def from_model(cls, model: mujoco.MjModel, tip_site: str = TIP_SITE) -> Kinematics:
        site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, tip_site)
        if site < 0:
            raise ValueError(f"model has no site named {tip_site!r}")
        bodies = []
        body = int(model.site_bodyid[site])
        while body != 0:
            bodies.append(body)
            body = int(model.body_parentid[body])
        bodies.reverse()
        links: list[_Link] = []
        joints: list[int] = []
        for b in bodies:
            body_joints = [
                int(j)
                for j in range(model.body_jntadr[b], model.body_jntadr[b] + model.body_jntnum[b])
            ]
            if len(body_joints) > 1 or any(
                model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE for j in body_joints
            ):
                raise ValueError(f"body {b} on the tip chain must have at most one hinge joint")
            jid = body_joints[0] if body_joints else -1
            links.append(
                _Link(
                    pos=model.body_pos[b].copy(),
                    rot=_quat_to_mat(model.body_quat[b]),
                    joint=len(joints) if jid >= 0 else -1,
                    axis=model.jnt_axis[jid].copy() if jid >= 0 else np.zeros(3),
                    anchor=model.jnt_pos[jid].copy() if jid >= 0 else np.zeros(3),
                )
            )
            if jid >= 0:
                joints.append(jid)
        if not joints:
            raise ValueError("no hinge joints between the world and the tip site")
        if any(not model.jnt_limited[j] for j in joints):
            raise ValueError("every arm joint needs a range in the model")
        names = tuple(mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in joints)
        return cls(
            joint_names=names,
            lower=model.jnt_range[joints, 0].copy(),
            upper=model.jnt_range[joints, 1].copy(),
            velocity_limit=_velocity_limit(model, len(joints)),
            home=_home(model, joints),
            tip_site=tip_site,
            qpos_adr=model.jnt_qposadr[joints].copy(),
            dof_adr=model.jnt_dofadr[joints].copy(),
            _links=tuple(links),
            _site_pos=model.site_pos[site].copy(),
            _site_rot=_quat_to_mat(model.site_quat[site]),
        )

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    def _local_transforms(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every link's rotation and translation in its parent's frame, batched."""
        angles = np.zeros(len(self._links))
        angles[self._link_has_joint] = np.asarray(q, dtype=float)[self._link_joint]
        c, s = np.cos(angles)[:, None, None], np.sin(angles)[:, None, None]
        hinge = c * np.eye(3) + s * self._skew + (1.0 - c) * self._outer  # Rodrigues
        rot = self._rot @ hinge
        offset = self._anchor - (hinge @ self._anchor[:, :, None])[:, :, 0]
        trans = self._pos + (self._rot @ offset[:, :, None])[:, :, 0]
        return rot, trans

    def fk_pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World position and orientation (3x3) of the tip site for joint angles `q`."""
        rots, trans = self._local_transforms(q)
        pos = trans[0]
        rot = rots[0]
        for i in range(1, len(rots)):
            pos = pos + rot @ trans[i]
            rot = rot @ rots[i]
        return pos + rot @ self._site_pos, rot @ self._site_rot

    def fk(self, q: np.ndarray) -> np.ndarray:
        """World position of the tip site."""
        return self.fk_pose(q)[0]

    def joint_anchors(self, q: np.ndarray) -> np.ndarray:
        """World position of every joint's anchor, (n_joints, 3): the arm's skeleton."""
        rots, trans = self._local_transforms(q)
        out = np.zeros((self.n_joints, 3))
        pos = np.zeros(3)
        rot = np.eye(3)
        for i, link in enumerate(self._links):
            if link.joint >= 0:
                # the anchor is fixed by the hinge, so the pre-rotation frame locates it
                out[link.joint] = pos + rot @ (link.pos + link.rot @ link.anchor)
            pos = pos + rot @ trans[i]
            rot = rot @ rots[i]
        return out

    def tilt_deg(self, q: np.ndarray) -> float:
        """Angle between the pointer (the tip site's +z) and straight down, degrees."""
        axis = self.fk_pose(q)[1][:, 2]
        return float(np.degrees(np.arccos(np.clip(-axis[2], -1.0, 1.0))))

    def within_limits(self, q: np.ndarray, tol: float = LIMIT_TOL) -> bool:
        q = np.asarray(q)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    def clip(self, q: np.ndarray) -> np.ndarray:
        return np.clip(q, self.lower, self.upper)

    def random_q(self, rng: np.random.Generator) -> np.ndarray:
        """A uniformly random joint vector inside the limits."""
        return rng.uniform(self.lower, self.upper)

    def fingerprint(self) -> bytes:
        """Bytes that change whenever the geometry, limits or home pose change (cache keys)."""
        parts = [self.lower, self.upper, self.home, self._site_pos, self._site_rot]
        for link in self._links:
            parts += [link.pos, link.rot, link.axis, link.anchor, np.array([link.joint])]
        return b"".join(np.ascontiguousarray(p, dtype=float).tobytes() for p in parts)


def _velocity_limit(model: mujoco.MjModel, n: int) -> np.ndarray:
    idx = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_NUMERIC, VELOCITY_LIMIT_NUMERIC)
    if idx < 0:
        raise ValueError(f"model has no <numeric name={VELOCITY_LIMIT_NUMERIC!r}>")
    adr, size = model.numeric_adr[idx], model.numeric_size[idx]
    if size != n:
        raise ValueError(f"{VELOCITY_LIMIT_NUMERIC} has {size} values for {n} joints")
    data = model.numeric_data[adr : adr + size].copy()
    if np.any(data <= 0):
        raise ValueError(f"{VELOCITY_LIMIT_NUMERIC} must be positive")
    return data


def _home(model: mujoco.MjModel, joints: list[int]) -> np.ndarray:
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, HOME_KEY)
    if key < 0:
        raise ValueError(f"model has no keyframe named {HOME_KEY!r}")
    return model.key_qpos[key][model.jnt_qposadr[joints]].copy()
