"""Which part of a video frame has to be rendered again: damage tracking for `mjvScene`s.

Between two frames of a video the floor, the table, the board and the marks drawn so far stay
where they are; what moves is the arm, the pointer's trail and, with shadows, the arm's
shadow. On a CPU renderer every pixel costs, so a frame is rendered again only inside the
rectangle that holds every change: each geom that changed (appeared, moved, changed colour or
went away), at its old and its new place, and, with shadows, the ground its shadow can reach.
Everything outside keeps what the last render left in the offscreen buffer.

A geom's place is its bounding box (from its type and size, oriented by its frame) projected
by the scene camera; its shadow's reach is that box swept away from each shadow-casting light
down to the lowest surface of the scene (every receiver lies between the caster and that
floor, so the hull holds the shadow), padded by a few shadow-map texels for the filtered edge.
Whatever this cannot bound (a mesh or plane that moved, a geom behind the camera, a light or
camera that moved, a light below a caster) asks for the whole frame.
"""

from __future__ import annotations

import struct
from collections import Counter
from dataclasses import dataclass

import mujoco
import numpy as np

Rect = tuple[
    int, int, int, int
]  # x0, y0, x1, y1 in GL pixels (origin bottom left), x1, y1 excluded

G = mujoco.mjtGeom
# Half extents of each bounded type's box in its own frame, from its size.
_HALF = {
    int(G.mjGEOM_SPHERE): lambda s: (s[0], s[0], s[0]),
    int(G.mjGEOM_CAPSULE): lambda s: (s[0], s[0], s[2] + s[0]),
    int(G.mjGEOM_ELLIPSOID): lambda s: (s[0], s[1], s[2]),
    int(G.mjGEOM_CYLINDER): lambda s: (s[0], s[0], s[2]),
    int(G.mjGEOM_BOX): lambda s: (s[0], s[1], s[2]),
}
_CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float)
_HEAD = struct.Struct("<7i4fB")  # the key's fixed part, see _key
MARGIN_PX = 2  # around the changed rectangle: rasterisation rounding
SHADOW_TEXELS = 4  # shadow-map texels of padding around a shadow's reach (filtered edges)


@dataclass(frozen=True)
class Shadows:
    """What sets a shadow-map texel's size, as a render context has it: the map's size in
    texels, the share of a spotlight's cone it covers, and the half width (m) that a
    directional light's map covers."""

    size: int
    scale: float
    clip: float

    @classmethod
    def of(cls, con: mujoco.MjrContext) -> Shadows | None:
        """None where the context has no shadow map (then no shadow is drawn)."""
        if not con.shadowFBO:
            return None
        return cls(con.shadowSize, con.shadowScale, con.shadowClip)


def _key(g: mujoco.MjvGeom) -> bytes:
    """Everything of a geom that its pixels depend on (mjr_render sets `transparent` and
    `camdist` itself, from these)."""
    head = _HEAD.pack(
        g.type,
        g.dataid,
        g.category,
        g.matid,
        g.texid,
        g.texuniform,
        g.texcoord,
        g.emission,
        g.specular,
        g.shininess,
        g.reflectance,
        g.castshadow,
    )
    return b"".join((head, g.size.tobytes(), g.pos.tobytes(), g.mat.tobytes(), g.rgba.tobytes()))


def _unpack(key: bytes) -> tuple[int, int, np.ndarray, np.ndarray, np.ndarray]:
    """(type, category, size, pos, mat) of a key."""
    fields = _HEAD.unpack_from(key)
    rest = np.frombuffer(key, dtype=np.float32, offset=_HEAD.size).astype(float)
    return fields[0], fields[2], rest[:3], rest[3:6], rest[6:15].reshape(3, 3)


def _hull(key: bytes) -> tuple[np.ndarray, float, bool] | None:
    """Points whose convex hull holds the geom, its extra width in pixels (lines), and
    whether it casts a shadow; None where the geom cannot be bounded."""
    kind, category, size, pos, mat = _unpack(key)
    if kind in _HALF:
        points = pos + (_CORNERS * _HALF[kind](size)) @ mat.T
        width = 0.0
    elif kind == G.mjGEOM_LINE:  # from pos along its z axis; size[0] is a width in pixels
        points, width = np.stack([pos, pos + mat[:, 2] * size[2]]), float(size[0])
    elif kind == G.mjGEOM_TRIANGLE:  # pos, pos + size[0] x, pos + size[1] y (any shear)
        points = np.stack([pos, pos + mat[:, 0] * size[0], pos + mat[:, 1] * size[1]])
        width = 0.0
    elif kind == G.mjGEOM_PLANE and size[0] > 0 and size[1] > 0:
        points, width = pos + (_CORNERS * (size[0], size[1], 0.0)) @ mat.T, 0.0
    else:
        return None
    # what mjr_render leaves out of the shadow map (it does not read `castshadow`)
    casts = kind != G.mjGEOM_LINE and category != mujoco.mjtCatBit.mjCAT_DECOR
    return points, width, casts


class Damage:
    """Compares each frame's scene with the last one; `rect` says what to render again."""

    def __init__(self, width: int, height: int, shadows: Shadows | None = None) -> None:
        self.width, self.height, self.shadows = width, height, shadows
        self._keys: Counter[bytes] = Counter()
        self._global: bytes | None = None
        self._floor = -np.inf  # lowest surface of the last whole frame (shadow receivers)

    @property
    def whole(self) -> Rect:
        return (0, 0, self.width, self.height)

    def rect(self, scn: mujoco.MjvScene) -> Rect | None:
        """What of the frame `scn` differs from the last frame: a rectangle to render again,
        the whole frame, or None when nothing changed. Call it once per frame."""
        keys = Counter(_key(scn.geoms[i]) for i in range(scn.ngeom))
        glob = self._global_key(scn)
        before, self._keys = self._keys, keys
        first = self._global is None or glob != self._global or scn.nskin or scn.nflex
        self._global = glob
        if first:
            return self._reset(keys)
        changed = [k for k in (keys - before) + (before - keys)]
        if not changed:
            return None
        hulls = [_hull(k) for k in changed]
        if any(h is None for h in hulls):
            return self._reset(keys)
        bounded = [h for h in hulls if h is not None]
        points = np.vstack([h[0] for h in bounded])
        pads = np.concatenate([np.full(len(h[0]), h[1] / 2 + 1) for h in bounded])
        self._floor = min(self._floor, float(points[:, 2].min()))
        casters = [h[0] for h in bounded if h[2]]
        if casters and self.shadows is not None and scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW]:
            reach = self._shadow_reach(np.vstack(casters), scn)
            if reach is None:
                return self._reset(keys)
            points, pads = np.vstack([points, reach]), np.concatenate([pads, np.ones(len(reach))])
        box = self._project(points, pads, scn)
        if box is None:
            return self._reset(keys)
        (x0, y0), (x1, y1) = np.floor(box[0]) - MARGIN_PX, np.ceil(box[1]) + MARGIN_PX
        x0, y0 = max(0, int(x0)), max(0, int(y0))
        x1, y1 = min(self.width, int(x1)), min(self.height, int(y1))
        return (x0, y0, x1, y1) if x1 > x0 and y1 > y0 else None

    def _reset(self, keys: Counter[bytes]) -> Rect:
        """The whole frame; and the floor shadows fall on, from every geom it shows."""
        hulls = [_hull(k) for k in keys]
        zs = [h[0][:, 2].min() for h in hulls if h is not None]
        self._floor = -np.inf if any(h is None for h in hulls) or not zs else float(min(zs))
        return self.whole

    @staticmethod
    def _global_key(scn: mujoco.MjvScene) -> bytes:
        """Camera, lights and rendering flags: when any of them changes, every pixel may."""
        parts = [
            bytes(scn.flags),
            struct.pack("<3i", scn.stereo, scn.enabletransform, scn.framewidth),
        ]
        for cam in scn.camera:
            parts += [cam.pos.tobytes(), cam.forward.tobytes(), cam.up.tobytes()]
            parts.append(
                struct.pack(
                    "<6fi",
                    cam.frustum_center,
                    cam.frustum_width,
                    cam.frustum_bottom,
                    cam.frustum_top,
                    cam.frustum_near,
                    cam.frustum_far,
                    cam.orthographic,
                )
            )
        for i in range(scn.nlight):
            light = scn.lights[i]
            parts += [
                light.pos.tobytes(),
                light.dir.tobytes(),
                light.attenuation.tobytes(),
                light.ambient.tobytes(),
                light.diffuse.tobytes(),
                light.specular.tobytes(),
                struct.pack(
                    "<2i2f2B",
                    light.type,
                    light.texid,
                    light.cutoff,
                    light.exponent,
                    light.headlight,
                    light.castshadow,
                ),
            ]
        return b"".join(parts)

    def _shadow_reach(self, points: np.ndarray, scn: mujoco.MjvScene) -> np.ndarray | None:
        """The points swept from each shadow-casting light down to the floor, padded."""
        assert self.shadows is not None
        out = []
        for i in range(scn.nlight):
            light = scn.lights[i]
            if not light.castshadow:
                continue
            if not np.isfinite(self._floor):
                return None
            pos, direction = light.pos.astype(float), light.dir.astype(float)
            if light.type == mujoco.mjtLightType.mjLIGHT_SPOT:
                height = pos[2] - points[:, 2]
                if np.any(height <= 1e-6):
                    return None
                ground = pos + (points - pos) * ((pos[2] - self._floor) / height)[:, None]
                cone = min(2 * light.cutoff * self.shadows.scale, 160.0)
                reach = np.linalg.norm(ground - pos, axis=1).max()
                texel = 2 * reach * np.tan(np.radians(cone) / 2) / self.shadows.size
            elif light.type == mujoco.mjtLightType.mjLIGHT_DIRECTIONAL:
                if direction[2] >= -1e-6:
                    return None
                drop = (self._floor - points[:, 2]) / direction[2]
                ground = points + direction * drop[:, None]
                texel = 2 * self.shadows.clip / self.shadows.size  # an orthographic map
            else:
                continue  # MuJoCo's renderer casts no shadow from other kinds
            pad = SHADOW_TEXELS * texel * _CORNERS
            out.append((np.vstack([points, ground])[:, None, :] + pad[None]).reshape(-1, 3))
        return np.vstack(out) if out else np.zeros((0, 3))

    def _project(self, points: np.ndarray, pad: np.ndarray, scn: mujoco.MjvScene):
        """((x0, y0), (x1, y1)): the pixel box of `points`, each padded by `pad` pixels; None
        if any lies behind the camera's near plane."""
        cam = mujoco.mjv_averageCamera(*scn.camera)  # what mjr_render draws a mono view with
        pos, forward, up = (np.asarray(v, dtype=float) for v in (cam.pos, cam.forward, cam.up))
        rel = points - pos
        x, y, depth = rel @ np.cross(forward, up), rel @ up, rel @ forward
        if not cam.orthographic:
            if np.any(depth <= cam.frustum_near):
                return None
            x, y = x * cam.frustum_near / depth, y * cam.frustum_near / depth
        left, half, bottom, top = frustum(cam, self.width, self.height)
        px = (x - left) / (2 * half) * self.width
        py = (y - bottom) / (top - bottom) * self.height
        return (np.min(px - pad), np.min(py - pad)), (np.max(px + pad), np.max(py + pad))


def frustum(cam: mujoco.MjvGLCamera, width: int, height: int) -> tuple[float, float, float, float]:
    """(left, half width, bottom, top) of the near plane, as mjr_render sets it."""
    top, bottom = cam.frustum_top, cam.frustum_bottom
    half = cam.frustum_width or 0.5 * width / height * (top - bottom)
    return cam.frustum_center - half, half, bottom, top


def narrow(scn: mujoco.MjvScene, rect: Rect, width: int, height: int) -> list[tuple]:
    """Narrow the scene's cameras to the part of the frame in `rect` (rendered into a viewport
    of that rectangle it lands where the whole frame would put it); returns what `widen`
    restores."""
    x0, y0, x1, y1 = rect
    saved = []
    for cam in scn.camera:
        saved.append((cam.frustum_center, cam.frustum_width, cam.frustum_bottom, cam.frustum_top))
        left, half, bottom, top = frustum(cam, width, height)
        a, b = left + 2 * half * x0 / width, left + 2 * half * x1 / width
        cam.frustum_center, cam.frustum_width = (a + b) / 2, (b - a) / 2
        cam.frustum_bottom = bottom + (top - bottom) * y0 / height
        cam.frustum_top = bottom + (top - bottom) * y1 / height
    return saved


def widen(scn: mujoco.MjvScene, saved: list[tuple]) -> None:
    for cam, values in zip(scn.camera, saved, strict=True):
        cam.frustum_center, cam.frustum_width, cam.frustum_bottom, cam.frustum_top = values
