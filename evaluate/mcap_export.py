"""An evaluation episode as MCAP for Foxglove: frames re-rendered from the logged actions (the
renderer is deterministic), objects in view, the agent's pose, the top-down map with the path,
and, for a policy with region self-attention, its top-3 attention boxes with their scores.

Schemas and topics are those of :mod:`pipeline.rollouts.mcap_export`, plus
``/camera/attention`` (``foxglove.ImageAnnotations``).
"""

from __future__ import annotations

import base64
import io
from pathlib import Path

import numpy as np

from pipeline.constants import CLASSES
from pipeline.rollouts import mcap_export as fox

TOPICS = {**fox.TOPICS, "/camera/attention": "foxglove.ImageAnnotations"}
WHITE = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}
GREEN = {"r": 0.25, "g": 0.9, "b": 0.25, "a": 1.0}
CLEAR = {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.0}


def _boxes(ts: dict, boxes, labels, color) -> dict:
    points, texts = [], []
    for (x0, y0, x1, y1), label in zip(boxes, labels, strict=True):
        corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        points.append(
            {
                "timestamp": ts,
                "type": fox.LINE_LOOP,
                "points": [{"x": float(x), "y": float(y)} for x, y in corners],
                "outline_color": color,
                "outline_colors": [],
                "fill_color": CLEAR,
                "thickness": 1.5,
            }
        )
        texts.append(
            {
                "timestamp": ts,
                "position": {"x": float(x0), "y": float(y0)},
                "text": label,
                "font_size": 8.0,
                "text_color": color,
                "background_color": {"r": 0.0, "g": 0.0, "b": 0.0, "a": 0.5},
            }
        )
    return {"circles": [], "points": points, "texts": texts}


def export_evaluation_episode(
    cfg, record: dict, scene, out: Path, attention=None, fps: int = 5
) -> dict[str, int]:
    """Write one logged episode to ``out``. ``attention(states) -> (weights (N,7), boxes (N,7,4)
    normalised x, y, w, h, mask (N,7))`` adds the policy's attention, or None."""
    import matplotlib.pyplot as plt

    from evaluate.figures import episode_states
    from pipeline.sim.topdown import draw_topdown

    states = episode_states(scene, record)
    renderer = scene.renderer(cfg.render)
    palette = fox._label_colors(256)
    att = attention(states) if attention else None
    dt = 1_000_000_000 // fps
    with fox.FoxgloveWriter(out, TOPICS) as w:
        put = w.put
        verdict = "success" if record["success"] else "failure"
        fig = draw_topdown(
            scene,
            path_states=states,
            target=record["target"],
            title=f"{record['episode_id']}: {record['target']} ({verdict})",
        )
        buf = io.BytesIO()
        fig.savefig(buf, format="png")
        plt.close(fig)
        put(
            "/map",
            0,
            {
                "timestamp": fox._stamp(0),
                "frame_id": "map",
                "format": "png",
                "data": base64.b64encode(buf.getvalue()).decode(),
            },
        )
        for n, s in enumerate(states):
            t_ns, ts = n * dt, fox._stamp(n * dt)
            x, z, rot, hor = scene.graph.pose(s)
            fr = renderer.render(x, z, rot, hor)
            h, wd = fr.depth.shape
            put(
                "/camera/rgb",
                t_ns,
                {"timestamp": ts, "frame_id": "camera", "format": "png", "data": fox._png(fr.rgb)},
            )
            put(
                "/camera/semantic",
                t_ns,
                {
                    "timestamp": ts,
                    "frame_id": "camera",
                    "format": "png",
                    "data": fox._png(palette[fr.semantic.astype(np.int64)]),
                },
            )
            put(
                "/camera/depth",
                t_ns,
                {
                    "timestamp": ts,
                    "frame_id": "camera",
                    "width": wd,
                    "height": h,
                    "encoding": "32FC1",
                    "step": 4 * wd,
                    "data": base64.b64encode(fr.depth.astype(np.float32).tobytes()).decode(),
                },
            )
            objects = [
                (b, scene.instances[i - 1].cls)
                for b, i in zip(fr.boxes, fr.box_instances, strict=True)
                if scene.instances[i - 1].category != "structure"
            ]
            put(
                "/camera/objects",
                t_ns,
                _boxes(
                    ts,
                    [(b[0], b[1], b[2] + 1, b[3] + 1) for b, _ in objects],
                    [c for _, c in objects],
                    WHITE,
                ),
            )
            if att is not None:
                weights, boxes, mask = att[0][n], att[1][n], att[2][n]
                top = [i for i in np.argsort(-weights) if mask[i]][:3]
                rects = [
                    (
                        boxes[i][0] * wd,
                        boxes[i][1] * h,
                        (boxes[i][0] + boxes[i][2]) * wd,
                        (boxes[i][1] + boxes[i][3]) * h,
                    )
                    for i in top
                ]
                put(
                    "/camera/attention",
                    t_ns,
                    _boxes(ts, rects, [f"{weights[i]:.2f}" for i in top], GREEN),
                )
            put(
                "/tf",
                t_ns,
                {
                    "timestamp": ts,
                    "parent_frame_id": "world",
                    "child_frame_id": "agent",
                    "translation": {"x": x, "y": z, "z": 0.0},
                    "rotation": fox._yaw_quat(90.0 - rot),
                },
            )
            put(
                "/tf",
                t_ns,
                {
                    "timestamp": ts,
                    "parent_frame_id": "agent",
                    "child_frame_id": "camera",
                    "translation": {"x": 0.0, "y": 0.0, "z": float(cfg.render.camera_height)},
                    "rotation": fox._pitch_quat(hor),
                },
            )
    return w.counts


def policy_attention(agent, scene, split: str, scenes):
    """``attention(states)`` for a policy with region self-attention, or None. States without
    region features get all-masked rows (no boxes drawn)."""
    from evaluate.attention import attention_input, attention_weights

    procs = agent.policy.model.processors
    found = attention_input(procs)
    if found is None:
        return None
    proc = procs[found[0]]
    cache = agent.data(scenes, split).caches[found[1]]
    rows_of = cache.rows_for(scene.id)

    def attention(states):
        n = len(states)
        weights, boxes, mask = np.zeros((n, 7)), np.zeros((n, 7, 4)), np.zeros((n, 7), bool)
        have = [k for k, s in enumerate(states) if rows_of[s] >= 0]
        if have:
            rows = cache.gather(scene.id, np.array([states[k] for k in have]))
            weights[have] = attention_weights(proc, rows["features"], rows["mask"])
            boxes[have], mask[have] = rows["boxes"], rows["mask"]
        return weights, boxes, mask

    return attention


__all__ = ["CLASSES", "export_evaluation_episode", "policy_attention"]
