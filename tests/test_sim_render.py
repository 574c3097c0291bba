"""Renderer: determinism, depth convention, boxes, and visibility that agrees with the images."""

from __future__ import annotations

import numpy as np

from pipeline.config import RenderConfig, VisibilityConfig
from pipeline.constants import CLASS_INDEX, CLASSES
from pipeline.sim.render import Renderer, camera_directions
from pipeline.sim.scene import visibility_from_render


def test_render_is_deterministic(tiny_scene, tiny_cfg):
    scene = tiny_scene("FloorPlan1")
    pose = scene.graph.pose(scene.graph.num_states // 3)
    a = scene.renderer(tiny_cfg.render).render(*pose)
    b = Renderer.for_scene(scene, tiny_cfg.render).render(*pose)
    for name in ("rgb", "depth", "instance", "semantic", "boxes", "pixels", "distance"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name


def test_frame_types_and_shapes(tiny_scene):
    scene = tiny_scene("FloorPlan301")
    f = scene.renderer(RenderConfig(width=80, height=48)).render(*scene.graph.pose(5))
    assert f.rgb.shape == (48, 80, 3) and f.rgb.dtype == np.uint8
    assert f.depth.shape == (48, 80) and f.depth.dtype == np.float32
    assert f.instance.dtype == np.uint16 and f.semantic.dtype == np.uint8
    assert (f.depth > 0).all() and np.isfinite(f.depth).all()
    # Lit and textured: not a flat image.
    assert f.rgb.reshape(-1, 3).std(0).mean() > 5


def test_depth_is_z_depth(tiny_scene, tiny_cfg):
    """Facing a wall square on, z-depth is constant along a row while ray length grows."""
    scene = tiny_scene("FloorPlan401")
    r = scene.renderer(RenderConfig(width=64, height=64))
    g = scene.graph
    # Find a state where the middle row hits only the wall.
    wall = next(i.id for i in scene.instances if i.cls == "Wall")
    for s in range(0, g.num_states, 2):
        x, z, rot, hz = g.pose(s)
        if rot % 90 or hz:
            continue
        f = r.render(x, z, rot, hz)
        row = f.instance[32, 16:48]
        if (row == wall).all():
            d = f.depth[32, 16:48]
            assert np.ptp(d) < 1e-4
            dirs = camera_directions(rot, hz, 64, 64, 90.0).reshape(64, 64, 3)[32, 16:48]
            length = d * np.linalg.norm(dirs, axis=1)
            assert length[0] > length[16] + 1e-3
            return
    raise AssertionError("no state faces a wall square on")


def test_semantic_matches_instances(tiny_scene, tiny_cfg):
    scene = tiny_scene("FloorPlan201")
    f = scene.renderer(tiny_cfg.render).render(*scene.graph.pose(100))
    for iid in np.unique(f.instance):
        cls = scene.instances[iid - 1].cls
        assert (f.semantic[f.instance == iid] == CLASS_INDEX[cls]).all()
    assert CLASSES[0] == "None"


def test_boxes_bound_instance_pixels(tiny_scene, tiny_cfg):
    scene = tiny_scene("FloorPlan1")
    f = scene.renderer(tiny_cfg.render).render(*scene.graph.pose(200))
    assert len(f.boxes) == len(np.unique(f.instance))
    for (x0, y0, x1, y1), iid, n in zip(f.boxes, f.box_instances, f.pixels, strict=True):
        ys, xs = np.nonzero(f.instance == iid)
        assert (xs.min(), ys.min(), xs.max(), ys.max()) == (x0, y0, x1, y1)
        assert len(xs) == n


def test_visibility_agrees_with_segmentation_and_depth(tiny_scene, tiny_cfg):
    """The stored visibility map equals what the segmentation and depth images say."""
    vis_cfg: VisibilityConfig = tiny_cfg.visibility
    for scene_id in ("FloorPlan1", "FloorPlan401"):
        scene = tiny_scene(scene_id)
        r = scene.renderer(tiny_cfg.render)
        rng = np.random.default_rng(0)
        states = list(rng.choice(scene.graph.num_states, 40, replace=False))
        # Include states where targets are visible, so the positive case is exercised.
        for t in scene.targets:
            states.append(int(np.nonzero(scene.target_visible(t))[0][0]))
        dirs_norm = None
        for s in states:
            x, z, rot, hz = scene.graph.pose(int(s))
            f = r.render(x, z, rot, hz, width=vis_cfg.resolution, height=vis_cfg.resolution)
            dirs_norm = np.linalg.norm(
                camera_directions(rot, hz, vis_cfg.resolution, vis_cfg.resolution, 90.0), axis=1
            )
            length = f.depth.ravel() * dirs_norm
            expected = set()
            for iid in np.unique(f.instance):
                mask = f.instance.ravel() == iid
                if mask.sum() >= vis_cfg.min_pixels and length[mask].min() <= vis_cfg.max_distance:
                    expected.add(int(iid))
            stored = set(np.nonzero(scene.visible[int(s)])[0].tolist())
            assert stored == expected, (scene_id, scene.graph.key(int(s)))
            # The frame's own per-instance figures say the same.
            from_boxes = {
                int(i)
                for i, n, d in zip(f.box_instances, f.pixels, f.distance, strict=True)
                if n >= vis_cfg.min_pixels and d <= vis_cfg.max_distance
            }
            assert from_boxes == expected


def test_visibility_rule_thresholds():
    cfg = VisibilityConfig(resolution=16, min_pixels=3, max_distance=1.0)
    inst = np.zeros((1, 6), np.int64)
    inst[0, :] = [1, 1, 1, 2, 2, 3]
    length = np.array([[0.9, 2.0, 2.0, 0.5, 0.5, 0.2]])
    vis = visibility_from_render(inst, length, 3, cfg)[0]
    # 1: 3 pixels, nearest 0.9 m -> visible; 2: only 2 pixels; 3: 1 pixel.
    assert vis.tolist() == [False, True, False, False]
    far = visibility_from_render(inst, length + 0.2, 3, cfg)[0]
    assert far.tolist() == [False, False, False, False]
