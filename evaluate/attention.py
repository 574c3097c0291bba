"""The paper's Fig. 6: frames of an episode with the top-3 self-attention regions and scores.

The attention over regions depends only on the current state's region features (Sec. III.D:
a scorer on the FC-processed regions, softmax over the valid ones), so it is computed from the
checkpoint's region processor and the region cache for the states the episode visited. A
``savn`` policy adapts its processors during an episode; the picture shows the weights before
adaptation.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

TOP = 3
COLOURS = [(60, 220, 60), (255, 190, 40), (80, 160, 255)]  # best first (the paper: light green)


def attention_input(processors) -> tuple[str, str] | None:
    """(training input, the cache it reads) of a policy's region self-attention input
    (``region_attention``, or an estimated modality's ``est_region_attention``), or None."""
    from featurize import registry

    for name in processors:
        if name.endswith("region_attention") and getattr(processors[name], "attention", False):
            return name, registry.input_cache(name)
    return None


def attention_weights(processor, features: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(N, 7) attention of ``processor`` (a RegionProcessor with attention) over N states,
    through the policy's own code path (the feature standardisation folded into its first
    layer included)."""
    import torch

    with torch.no_grad():
        f = torch.as_tensor(np.asarray(features, np.float32))
        m = torch.as_tensor(np.asarray(mask, bool))
        return processor.values_and_weights({"features": f, "mask": m})[1].numpy()


def draw_attention(
    agent, scene, record: dict, split: str, scenes, render_cfg, path: Path, frames: int = 4
) -> Path | None:
    """Draw up to ``frames`` frames of ``record``'s episode; None if the policy has no attention."""
    import cv2

    from evaluate.figures import episode_states

    processors = agent.policy.model.processors
    found = attention_input(processors)
    if found is None:
        return None
    proc = processors[found[0]]
    data = agent.data(scenes, split)
    cache = data.caches[found[1]]
    rows_of = cache.rows_for(scene.id)
    # Only states that have region features (a profile may featurize a subset of states).
    steps = [(i, s) for i, s in enumerate(episode_states(scene, record)) if rows_of[s] >= 0]
    if not steps:
        return None
    idx = sorted({int(round(x)) for x in np.linspace(0, len(steps) - 1, min(frames, len(steps)))})
    picks, chosen = [steps[i][0] for i in idx], [steps[i][1] for i in idx]
    rows = cache.gather(scene.id, np.array(chosen))
    weights = attention_weights(proc, rows["features"], rows["mask"])
    renderer = scene.renderer(render_cfg)
    tiles = []
    for k, (s, w, boxes, mask) in enumerate(
        zip(chosen, weights, rows["boxes"], rows["mask"], strict=True)
    ):
        frame = renderer.render(*scene.graph.pose(s)).rgb.copy()
        h, wd = frame.shape[:2]
        scale = max(1, 320 // max(h, wd))
        img = cv2.resize(frame, (wd * scale, h * scale), interpolation=cv2.INTER_NEAREST)
        order = [i for i in np.argsort(-w) if mask[i]][:TOP]
        for rank, i in enumerate(order):
            x, y, bw, bh = boxes[i]
            p0 = (int(x * wd * scale), int(y * h * scale))
            p1 = (int((x + bw) * wd * scale), int((y + bh) * h * scale))
            cv2.rectangle(img, p0, p1, COLOURS[rank], 2)
            cv2.putText(
                img,
                f"{w[i]:.2f}",
                (p0[0] + 2, max(12, p0[1] - 3)),
                cv2.FONT_HERSHEY_SIMPLEX,
                0.45,
                COLOURS[rank],
                1,
                cv2.LINE_AA,
            )
        cv2.putText(
            img,
            f"step {picks[k]}",
            (4, img.shape[0] - 6),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            (255, 255, 255),
            1,
            cv2.LINE_AA,
        )
        tiles.append(img)
    strip = np.concatenate(tiles, 1)
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), strip[..., ::-1])
    return path
