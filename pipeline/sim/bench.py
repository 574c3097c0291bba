"""Simulator benchmarks: rendering throughput and scene build time."""

from __future__ import annotations

import os
import time

import numpy as np

from pipeline.bench import benchmark
from pipeline.config import RenderConfig, load_config


def _one_core() -> int | None:
    """Pin this process to one core, so frames/s is per core."""
    try:
        core = min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {core})
        return core
    except (AttributeError, OSError):
        return None


@benchmark("render")
def bench_render(args) -> dict:
    """Frames/s of the full render (RGB, depth, segmentation, boxes) and of bare first-hit ray
    casting of the same rays, interleaved in one run, at 224x224 and 128x128 on one core; and
    the time to build one scene's graph, visibility map and shortest-path tables."""
    from pipeline.sim.graph import build_graph, optimal_lengths
    from pipeline.sim.layout import build_room
    from pipeline.sim.render import Renderer
    from pipeline.sim.scene import compute_visibility, generate_scene

    core = _one_core()
    cfg = load_config(args.profile or "paper", args.params)
    scene_id = "FloorPlan201"  # a living room: the largest rooms and most objects
    scene = generate_scene(scene_id, cfg)
    rng = np.random.default_rng(0)
    n = 40 if args.quick else 300
    states = rng.choice(scene.graph.num_states, size=n, replace=True)
    poses = [scene.graph.pose(int(s)) for s in states]
    out: dict = {
        "scene": scene_id,
        "states_in_scene": scene.graph.num_states,
        "frames": n,
        "core": core,
    }
    for size in (224, 128):
        r = scene.renderer(RenderConfig(width=size, height=size))
        r.render(*poses[0])  # build direction tables outside the timing
        for rot in (0, 45, 90, 135, 180, 225, 270, 315):
            for hz in (0, 30):
                r.directions(rot, hz, size, size)
                r.direction_norms(rot, hz, size, size)
        full = bare = 0.0
        for p in poses:  # interleaved, so both see the same machine noise
            t0 = time.perf_counter()
            r.render(*p)
            t1 = time.perf_counter()
            r.cast(*p)
            t2 = time.perf_counter()
            full += t1 - t0
            bare += t2 - t1
        out[f"full_fps_{size}"] = round(n / full, 1)
        out[f"raycast_fps_{size}"] = round(n / bare, 1)
        out[f"full_over_raycast_{size}"] = round(full / bare, 3)
    out["triangles"] = r.num_triangles
    # Build time of the tables for one accepted layout (the retries of generation excluded).
    seed = scene.seed
    room = build_room(scene.room_type, np.random.default_rng(seed), cfg.scenes.size_scale)
    t0 = time.perf_counter()
    graph = build_graph(room.cells, room.origin, room.blocking, cfg.scenes.agent_radius)
    t1 = time.perf_counter()
    from pipeline.constants import TARGETS

    renderer = Renderer.for_scene(room, cfg.render)
    visible = compute_visibility(renderer, graph, len(room.instances), cfg.visibility)
    t2 = time.perf_counter()
    for t in TARGETS[scene.room_type]:
        cols = [i.id for i in room.instances if i.cls == t]
        optimal_lengths(graph.next_state, visible[:, cols].any(1))
    t3 = time.perf_counter()
    out.update(
        build_graph_s=round(t1 - t0, 3),
        build_visibility_s=round(t2 - t1, 3),
        build_shortest_paths_s=round(t3 - t2, 3),
        build_total_s=round(t3 - t0, 3),
        build_states=graph.num_states,
    )
    for k, v in out.items():
        print(f"{k:>28}: {v}")
    return out
