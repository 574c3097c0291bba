"""First-person renderer: Embree ray casting, flat shading, procedural textures.

One primary ray per pixel through a pinhole camera at the agent's eye. Ray directions are built
with a unit forward component, so Embree's hit distance ``tfar`` is the z-depth (distance along
the optical axis) directly; the ray length is ``tfar * |d|``. The depth image is z-depth in
metres, like AI2-THOR's depth frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from pipeline.config import RenderConfig
from pipeline.constants import CLASS_INDEX
from pipeline.sim.geometry import CHECKER, PLAIN, SPECKLE, STRIPES, TILES, WOOD, scene_triangles

AMBIENT = 0.38
DIFFUSE = 0.75
SHADE_CHUNK = 8192


@dataclass
class Frame:
    """Everything rendered from one state."""

    rgb: np.ndarray
    """(H, W, 3) uint8."""
    depth: np.ndarray
    """(H, W) float32 z-depth in metres."""
    instance: np.ndarray
    """(H, W) uint16 instance id (0: nothing)."""
    semantic: np.ndarray
    """(H, W) uint8 class id (``constants.CLASSES``)."""
    boxes: np.ndarray
    """(K, 4) int32 pixel boxes (x0, y0, x1, y1), inclusive, one per instance in view."""
    box_instances: np.ndarray
    """(K,) instance id of each box."""
    pixels: np.ndarray
    """(K,) pixel count of each box's instance."""
    distance: np.ndarray
    """(K,) ray length in metres to the instance's nearest pixel."""


def camera_directions(
    rotation: float, horizon: float, width: int, height: int, fov_deg: float
) -> np.ndarray:
    """Un-normalised ray directions (H*W, 3) with unit forward component."""
    yaw, pitch = np.deg2rad(rotation), np.deg2rad(horizon)
    f0 = np.array([np.sin(yaw), 0.0, np.cos(yaw)])
    right = np.array([np.cos(yaw), 0.0, -np.sin(yaw)])
    up0 = np.array([0.0, 1.0, 0.0])
    forward = np.cos(pitch) * f0 - np.sin(pitch) * up0  # horizon > 0 looks down
    up = np.sin(pitch) * f0 + np.cos(pitch) * up0
    tx = np.tan(np.deg2rad(fov_deg) / 2)
    ty = tx * height / width
    xs = ((np.arange(width) + 0.5) / width * 2 - 1) * tx
    ys = (1 - (np.arange(height) + 0.5) / height * 2) * ty
    gx, gy = np.meshgrid(xs, ys)
    d = forward + gx[..., None] * right + gy[..., None] * up
    return d.reshape(-1, 3).astype(np.float32)


class Renderer:
    """Renders a scene from agent poses. Build once per scene and process (Embree is not picklable)."""

    def __init__(
        self,
        parts,
        materials,
        instance_classes: np.ndarray,
        light: np.ndarray,
        config: RenderConfig,
        diffuse_gain: float = 1.0,
        ambient_gain: float = 1.0,
    ):
        self.config = config
        # Lighting strengths (appearance samples scale them: ``pipeline.sim.appearance``).
        self.diffuse, self.ambient = DIFFUSE * diffuse_gain, AMBIENT * ambient_gain
        tris, owner = scene_triangles(parts)
        self._embree = rtcore_scene.EmbreeScene()
        TriangleMesh(self._embree, tris)
        e1, e2 = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
        n = np.cross(e1, e2)
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        self.tri_normal = n.astype(np.float32)
        self.tri_axis = np.argmax(np.abs(n), axis=1).astype(np.int8)
        mat = np.array([p.material for p in parts])[owner]
        self.tri_instance = np.array([p.instance for p in parts], dtype=np.uint16)[owner]
        self.instance_class = np.asarray(instance_classes, dtype=np.uint8)
        self.num_instances = len(self.instance_class)
        color = np.array([m.color for m in materials], np.float32)
        color2 = np.array([m.color2 for m in materials], np.float32)
        self.tri_color, self.tri_color2 = color[mat], color2[mat]
        self.tri_pattern = np.array([m.pattern for m in materials], np.int8)[mat]
        self.tri_scale = np.array([m.scale for m in materials], np.float32)[mat]
        self.tri_emissive = np.array([m.emissive for m in materials], np.float32)[mat]
        self.light = np.asarray(light, np.float32)
        # Everything shading needs per triangle, packed so one gather fetches it per pixel:
        # normal (3), colour (3), colour2 - colour (3), pattern scale, emissive.
        self.tri_pack = np.concatenate(
            [
                self.tri_normal,
                self.tri_color,
                self.tri_color2 - self.tri_color,
                self.tri_scale[:, None],
                self.tri_emissive[:, None],
            ],
            1,
        ).astype(np.float32)
        self.patterns_present = [int(k) for k in np.unique(self.tri_pattern) if k != PLAIN]
        self._origins: dict[int, np.ndarray] = {}
        self._dirs: dict[tuple, np.ndarray] = {}
        self.num_triangles = len(tris)

    @classmethod
    def for_scene(cls, scene, config: RenderConfig, appearance: int = 0, seed: int = 0) -> Renderer:
        """For a Scene, or a layout still being built (anything with parts, materials,
        instances and light); ``appearance`` > 0: one of its appearance samples
        (``pipeline.sim.appearance``, drawn from ``seed``)."""
        from pipeline.sim.appearance import sample_appearance

        look = sample_appearance(scene, appearance, seed)
        classes = np.array([0] + [CLASS_INDEX[i.cls] for i in scene.instances])
        return cls(scene.parts, look["materials"], classes, look["light"], config,
                   look["diffuse_gain"], look["ambient_gain"])  # fmt: skip

    def directions(self, rotation: int, horizon: int, width: int, height: int) -> np.ndarray:
        key = (rotation, horizon, width, height)
        if key not in self._dirs:
            self._dirs[key] = camera_directions(
                rotation, horizon, width, height, self.config.fov_deg
            )
        return self._dirs[key]

    def eye(self, x: float, z: float) -> np.ndarray:
        return np.array([x, self.config.camera_height, z], np.float32)

    def cast(
        self,
        x: float,
        z: float,
        rotation: int,
        horizon: int,
        width: int | None = None,
        height: int | None = None,
    ):
        """Bare first-hit ray casting: (primitive ids, z-depth), each (H*W,)."""
        w, h = width or self.config.width, height or self.config.height
        d = self.directions(rotation, horizon, w, h)
        hit = self._embree.run(self._origins_at(x, z, len(d)), d, output=1)
        return hit["primID"], hit["tfar"]

    def _origins_at(self, x: float, z: float, n: int) -> np.ndarray:
        """A reused (n, 3) buffer filled with the eye position (Embree wants full arrays)."""
        origins = self._origins.get(n)
        if origins is None:
            origins = self._origins[n] = np.empty((n, 3), np.float32)
        origins[:] = self.eye(x, z)
        return origins

    def cast_many(self, poses: list[tuple[float, float, int, int]], width: int, height: int):
        """Ray cast several poses in one Embree call: instance ids and ray lengths, (N, H*W)."""
        dirs = np.concatenate([self.directions(r, hz, width, height) for _, _, r, hz in poses])
        norms = np.concatenate(
            [self.direction_norms(r, hz, width, height) for _, _, r, hz in poses]
        )
        eyes = np.repeat(
            np.array([[x, self.config.camera_height, z] for x, z, _, _ in poses], np.float32),
            width * height,
            0,
        )
        hit = self._embree.run(eyes, dirs, output=1)
        prim, tfar = hit["primID"], hit["tfar"]
        inst = np.where(prim >= 0, self.tri_instance[np.maximum(prim, 0)], 0)
        n = len(poses)
        return inst.reshape(n, -1), (tfar * norms).reshape(n, -1)

    def direction_norms(self, rotation: int, horizon: int, width: int, height: int) -> np.ndarray:
        key = ("norm", rotation, horizon, width, height)
        if key not in self._dirs:
            d = self.directions(rotation, horizon, width, height)
            self._dirs[key] = np.sqrt(np.einsum("ij,ij->i", d, d))
        return self._dirs[key]

    def render(
        self,
        x: float,
        z: float,
        rotation: int,
        horizon: int,
        width: int | None = None,
        height: int | None = None,
    ) -> Frame:
        w, h = width or self.config.width, height or self.config.height
        d = self.directions(rotation, horizon, w, h)
        eye = self.eye(x, z)
        hit = self._embree.run(self._origins_at(x, z, len(d)), d, output=1)
        prim, tfar = hit["primID"], hit["tfar"]
        miss = prim < 0
        tri = np.maximum(prim, 0)
        if miss.any():  # only possible if a ray escapes the room
            tfar = np.where(miss, 0.0, tfar).astype(np.float32)
        inst = np.take(self.tri_instance, tri)
        inst[miss] = 0
        rgb = np.empty((len(tri), 3), np.uint8)
        # Shade in chunks that stay in cache: at 224x224 this is markedly faster than one pass.
        for a in range(0, len(tri), SHADE_CHUNK):
            b = a + SHADE_CHUNK
            rgb[a:b] = self._shade(eye, d[a:b], tri[a:b], tfar[a:b])
        rgb[miss] = 0
        length = tfar * self.direction_norms(rotation, horizon, w, h)
        inst = inst.reshape(h, w)
        boxes, ids, pixels, dist = instance_boxes(inst, length.reshape(h, w), self.num_instances)
        return Frame(
            rgb=rgb.reshape(h, w, 3),
            depth=tfar.reshape(h, w),
            instance=inst,
            semantic=np.take(self.instance_class, inst),
            boxes=boxes,
            box_instances=ids,
            pixels=pixels,
            distance=dist,
        )

    def _shade(
        self, eye: np.ndarray, d: np.ndarray, tri: np.ndarray, tfar: np.ndarray
    ) -> np.ndarray:
        """Lambert shading from a ceiling point light plus ambient, on a procedural texture."""
        g = np.take(self.tri_pack, tri, axis=0)
        p = d * tfar[:, None]
        p += eye
        to_light = self.light - p
        dist2 = np.einsum("ij,ij->i", to_light, to_light)
        # |n . l|: faces are lit from whichever side the camera sees them (winding-free).
        ndl = np.abs(np.einsum("ij,ij->i", g[:, 0:3], to_light))
        light = ndl / (np.sqrt(dist2) * (1.0 + 0.04 * dist2))
        light *= self.diffuse
        light += self.ambient
        light += 0.08 * np.abs(g[:, 1])
        emissive = g[:, 10]
        light += emissive * (1.2 - light)
        albedo = g[:, 3:6]
        if self.patterns_present:
            t = np.zeros(len(tri), np.float32)
            pattern = np.take(self.tri_pattern, tri)
            axis = np.take(self.tri_axis, tri)
            # Texture plane of the face's dominant axis: x-faces use (z, y), y-faces (x, z), z-faces (x, y).
            u = np.where(axis == 0, p[:, 2], p[:, 0])
            v = np.where(axis == 1, p[:, 2], p[:, 1])
            for kind in self.patterns_present:
                idx = np.flatnonzero(pattern == kind)
                if len(idx):
                    sc = np.take(g[:, 9], idx)
                    t[idx] = _pattern(kind, np.take(u, idx) * sc, np.take(v, idx) * sc)
            albedo = albedo + g[:, 6:9] * t[:, None]
        out = albedo * (light * 255.0)[:, None]
        np.minimum(out, 255.0, out=out)
        return out.astype(np.uint8)


def _pattern(kind: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    if kind == STRIPES:
        return (np.floor(u) % 2).astype(np.float32) * 0.6
    if kind == CHECKER:
        return ((np.floor(u) + np.floor(v)) % 2).astype(np.float32) * 0.7
    if kind == WOOD:
        return (0.5 + 0.5 * np.sin(u * 6.283 + 1.7 * np.sin(v * 0.9))).astype(np.float32)
    if kind == SPECKLE:
        iu, iv = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
        h = (iu * 73856093) ^ (iv * 19349663)
        return ((h & 1023) / 1023.0).astype(np.float32)
    if kind == TILES:
        fu, fv = u - np.floor(u), v - np.floor(v)
        return ((fu < 0.06) | (fv < 0.06)).astype(np.float32)
    raise ValueError(f"unknown texture pattern {kind}")


def instance_boxes(inst: np.ndarray, length: np.ndarray, num_instances: int):
    """Per instance in view: box (x0, y0, x1, y1), pixel count and nearest ray length."""
    h, w = inst.shape
    n = num_instances
    flat = inst.ravel().astype(np.int64)
    counts = np.bincount(flat, minlength=n)
    ids = np.nonzero(counts[1:])[0] + 1
    cols = np.bincount(flat * w + np.tile(np.arange(w), h), minlength=n * w).reshape(n, w)[ids] > 0
    rows = (
        np.bincount(flat * h + np.repeat(np.arange(h), w), minlength=n * h).reshape(n, h)[ids] > 0
    )
    x0, x1 = cols.argmax(1), w - 1 - cols[:, ::-1].argmax(1)
    y0, y1 = rows.argmax(1), h - 1 - rows[:, ::-1].argmax(1)
    nearest = np.full(n, np.inf, np.float32)
    np.minimum.at(nearest, flat, length.ravel().astype(np.float32))
    boxes = np.stack([x0, y0, x1, y1], 1).astype(np.int32)
    return boxes, ids.astype(np.int32), counts[ids].astype(np.int32), nearest[ids]
