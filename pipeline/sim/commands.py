"""Simulator sub-commands: generate, scenes, info, render, topdown, export-savn, episodes."""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import shutil
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from pipeline.cli import add_profile_args
from pipeline.config import ConfigError, RenderConfig, load_config
from pipeline.constants import CLASSES, SPLITS
from pipeline.errors import UserError
from pipeline.outputs import (
    clean_stale_temporaries,
    output_lock,
    replace,
    temporary_path,
    write_text,
)
from pipeline.provenance import provenance
from pipeline.sim.graph import UNREACHABLE
from pipeline.sim.graph import shortest_path as graph_shortest_path
from pipeline.sim.scene import SAVN_FILES, check_room_type, parse_scene_id, scene_ids
from pipeline.sim.store import DEFAULT_STORE, get_scene, save_scene

MANIFEST = "manifest.json"
"""The scene store's index: every scene's figures and the provenance of the run."""


def positive_int(text: str) -> int:
    """argparse type: a whole number of at least 1."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {n}")
    return n


def register(sub) -> None:
    p = sub.add_parser("generate", help="generate the profile's scenes into a folder")
    add_profile_args(p)
    p.add_argument("--out", type=Path, default=DEFAULT_STORE)
    p.add_argument("--workers", type=positive_int, default=min(2, os.cpu_count() or 1))
    p.set_defaults(func=cmd_generate)

    p = sub.add_parser("scenes", help="list the profile's scene ids with split and room type")
    add_profile_args(p)
    p.add_argument("--json", action="store_true", help="print a JSON list: id, room_type, split")
    p.add_argument("--room-type", help="only this room type")
    p.add_argument("--split", help="only this split (train, val, test)")
    p.set_defaults(func=cmd_scenes)

    p = sub.add_parser("info", help="print a scene's figures (size, states, objects, path lengths)")
    add_profile_args(p)
    add_scene_args(p)
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser(
        "render", help="render a state to a PNG: RGB, depth and segmentation side by side"
    )
    add_profile_args(p)
    add_scene_args(p)
    p.add_argument(
        "--state", help="state key x|z|rotation|horizon; write --state=KEY when x is negative"
    )
    p.add_argument("--target", help="pick a state from which this target is visible")
    p.add_argument(
        "--out", type=Path, default=None, help="PNG path (default: out/render_SCENE.png)"
    )
    p.add_argument("--width", type=int, help="image width (default: render.width; 8..2048)")
    p.add_argument("--height", type=int, help="image height (default: render.height; 8..2048)")
    p.set_defaults(func=cmd_render)

    p = sub.add_parser("topdown", help="draw a scene from above: grid, furniture, objects, a path")
    add_profile_args(p)
    add_scene_args(p)
    p.add_argument("--target", help="mark where this target is visible")
    p.add_argument(
        "--path-from", metavar="KEY", help="draw the shortest path from this state to --target"
    )
    p.add_argument("--out", type=Path, default=None)
    p.set_defaults(func=cmd_topdown)

    p = sub.add_parser(
        "export-savn", help="write SAVN's graph.json, grid.json, visible_object_map.json"
    )
    add_profile_args(p)
    add_scene_args(p)
    p.add_argument("out_dir", type=Path)
    p.add_argument("--overwrite", action="store_true", help="replace SAVN files already in OUT_DIR")
    p.set_defaults(func=cmd_export_savn)

    p = sub.add_parser("episodes", help="the seeded evaluation episodes (SAVN's protocol) as JSONL")
    add_profile_args(p)
    add_store_arg(p)
    p.add_argument("--split", default=None, choices=SPLITS, help="default: episodes.split")
    p.add_argument("--out", type=Path, default=None, help="JSONL path (default: stdout)")
    p.set_defaults(func=cmd_episodes)


def add_store_arg(p) -> None:
    p.add_argument(
        "--scenes",
        type=Path,
        default=DEFAULT_STORE,
        help="stored scenes to use when they match (else generated)",
    )


def add_scene_args(p) -> None:
    """The scene id, and where stored scenes are."""
    add_store_arg(p)
    p.add_argument("scene", help="scene id, e.g. FloorPlan201 (`scenes` lists them)")


def _generate_one(args: tuple[str, str, str, str]) -> dict:
    scene_id, profile, params, out = args
    cfg = load_config(profile, params)
    from pipeline.sim.scene import generate_scene

    scene = generate_scene(scene_id, cfg)
    save_scene(scene, Path(out), cfg)
    return scene.figures()


def cmd_generate(args) -> int:
    from tqdm import tqdm

    cfg = load_config(args.profile, args.params)
    if cfg.scenes.source == "savn":  # SAVN's released scenes, imported instead of generated
        from pipeline.savn_import.importer import scenes_stage

        return print(f"{len(scenes_stage(cfg, args.out)['scenes'])} scenes in {args.out}") or 0
    ids = [s.id for s in scene_ids(cfg.scenes)]
    out = args.out
    with output_lock(out, "python -m pipeline generate"):
        clean_stale_temporaries(out)
        check_scene_store(out)
        tmp = temporary_path(out)
        tmp.mkdir(parents=True)
        try:
            jobs = [(i, cfg.profile, args.params, str(tmp)) for i in ids]
            progress = {"total": len(jobs), "desc": "scenes", "file": sys.stderr}
            if args.workers > 1:
                with ProcessPoolExecutor(min(args.workers, len(jobs) or 1)) as pool:
                    figures = list(tqdm(pool.map(_generate_one, jobs), **progress))
            else:
                figures = [_generate_one(j) for j in tqdm(jobs, **progress)]
            manifest = {"scenes": figures, "provenance": provenance(cfg, stage="scenes")}
            (tmp / MANIFEST).write_text(json.dumps(manifest, indent=1))
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        replace(tmp, out)
    retried = [f["id"] for f in figures if f["attempts"] > 1]
    print(f"{len(figures)} scenes in {out} ({len(retried)} needed more than one seed: {retried})")
    return 0


def check_scene_store(out: Path) -> None:
    """``generate`` replaces ``out`` whole: refuse anything there that is not a scene store."""
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} is a file; the scene store is a folder: choose another --out")
    if out.is_dir() and any(out.iterdir()) and not (out / MANIFEST).exists():
        raise UserError(
            f"--out {out} holds files but no {MANIFEST}, so it is not a scene store that "
            "`generate` wrote, and generating would replace it: choose an empty or new folder, "
            "or remove it first"
        )


def cmd_scenes(args) -> int:
    cfg = load_config(args.profile, args.params)
    if args.room_type:
        check_room_type(args.room_type)
    if args.split and args.split not in SPLITS:
        raise UserError(f"unknown split {args.split!r}; valid: {list(SPLITS)}")
    rows = [
        {"id": s.id, "room_type": s.room_type, "split": s.split}
        for s in scene_ids(cfg.scenes)
        if (args.room_type in (None, s.room_type)) and (args.split in (None, s.split))
    ]
    if args.json:
        print(json.dumps(rows))
    else:
        for r in rows:
            print(f"{r['id']:<14} {r['split']:<6} {r['room_type']}")
    return 0


def _scene(args, cfg=None):
    cfg = cfg or load_config(args.profile, args.params)
    parse_scene_id(args.scene)
    return cfg, get_scene(args.scene, cfg, args.scenes)


def cmd_info(args) -> int:
    _, scene = _scene(args)
    fig = scene.figures()
    if args.json:
        print(json.dumps(fig))
    else:
        for k, v in fig.items():
            print(f"{k:>20}: {v}")
    return 0


def colorize_depth(depth: np.ndarray) -> np.ndarray:
    """Near is red, far is blue (turbo), scaled to the frame's own depth range."""
    import cv2

    d = np.clip(depth / max(float(depth.max()), 1e-3), 0, 1)
    return cv2.applyColorMap((40 + 215 * (1 - d)).astype(np.uint8), cv2.COLORMAP_TURBO)[..., ::-1]


def colorize_labels(labels: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(7)
    palette = rng.integers(40, 255, size=(max(len(CLASSES), int(labels.max()) + 1), 3)).astype(
        np.uint8
    )
    palette[0] = 0
    return palette[labels]


def pick_state(scene, state: str | None, target: str | None, renderer=None) -> int:
    """The state to render: the given key, or a good view of ``target``, or state 0."""
    if state:
        return scene.graph.index(state)
    if not target:
        return 0
    if renderer is None:
        candidates = np.nonzero(scene.target_visible(target))[0]
        return int(candidates[len(candidates) // 2])
    # A view that shows the target in its surroundings: it fills a fair part of the picture
    # but not all of it, from wherever that is (not only from where it counts as visible).
    ids = [i.id for i in scene.instances_of(target)]
    objects = np.array(
        [0] + [i.category in ("target", "distractor", "furniture") for i in scene.instances]
    )
    candidates = np.arange(0, scene.graph.num_states, max(1, scene.graph.num_states // 800))
    inst, _ = renderer.cast_many([scene.graph.pose(int(s)) for s in candidates], 48, 48)
    share = np.isin(inst, ids).mean(1)
    # Score: many objects in view (context), the target clearly there but not filling the frame.
    in_view = np.array([objects[np.unique(row)].sum() for row in inst])
    score = np.where((share >= 0.01) & (share <= 0.15), in_view + 10 * share, -1)
    if score.max() < 0:
        return int(np.nonzero(scene.target_visible(target))[0][0])
    return int(candidates[int(np.argmax(score))])


def render_config(render: RenderConfig, width: int | None, height: int | None) -> RenderConfig:
    """The profile's camera at the size asked for, checked by :class:`RenderConfig` as
    params.yaml is (one definition of the bounds)."""
    width = render.width if width is None else width
    height = render.height if height is None else height
    try:
        return dataclasses.replace(render, width=width, height=height)
    except ConfigError as e:
        raise UserError(f"--width {width} --height {height}: {e}") from None


def png_path(out: Path | None, default: Path) -> Path:
    """Where a command writes its picture: a ``.png`` file, not a folder."""
    out = default if out is None else out
    if out.is_dir():
        raise UserError(f"--out {out} is a folder: give a file name, e.g. {out / default.name}")
    if out.suffix.lower() != ".png":
        raise UserError(f"--out {out}: the picture is written as PNG, name it *.png")
    return out


def check_target(scene, target: str | None) -> None:
    if target is not None:
        scene.target_visible(target)  # refuses a class that is not one of the scene's targets


def cmd_render(args) -> int:
    import cv2

    cfg = load_config(args.profile, args.params)
    render = render_config(cfg.render, args.width, args.height)
    out = png_path(args.out, Path("out") / f"render_{args.scene}.png")
    cfg, scene = _scene(args, cfg)
    check_target(scene, args.target)
    renderer = scene.renderer(render)
    s = pick_state(scene, args.state, args.target, renderer)
    frame = renderer.render(*scene.graph.pose(s))
    seg = colorize_labels(frame.semantic)
    for (x0, y0, x1, y1), iid in zip(frame.boxes, frame.box_instances, strict=True):
        inst = scene.instances[iid - 1]
        if inst.category in ("target", "distractor"):
            cv2.rectangle(seg, (int(x0), int(y0)), (int(x1), int(y1)), (255, 255, 255), 1)
    panel = np.concatenate([frame.rgb, colorize_depth(frame.depth), seg], 1)
    scale = max(1, 384 // frame.rgb.shape[0])
    panel = cv2.resize(panel, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), panel[..., ::-1]):
        raise UserError(f"--out {out}: could not write the PNG there")
    seen = sorted(
        {
            scene.instances[i - 1].cls
            for i in frame.box_instances
            if scene.instances[i - 1].category != "structure"
        }
    )
    print(f"{out}: {scene.id} state {scene.graph.key(s)}; in view: {', '.join(seen)}")
    return 0


def cmd_topdown(args) -> int:
    from pipeline.sim.topdown import draw_topdown

    out = png_path(args.out, Path("out") / f"topdown_{args.scene}.png")
    _, scene = _scene(args)
    check_target(scene, args.target)
    path = None
    if args.path_from:
        if not args.target:
            raise UserError("--path-from needs --target")
        path = shortest_path(scene, scene.graph.index(args.path_from), args.target)
    fig = draw_topdown(scene, path_states=path, target=args.target)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    print(f"{out}: {scene.id}" + (f", path of {len(path)} states" if path else ""))
    return 0


def shortest_path(scene, start: int, target: str) -> list[int]:
    """States along the shortest path ``pipeline.sim.graph.shortest_path`` walks from ``start``
    to a state where ``target`` is visible."""
    lengths = scene.optimal[target]
    if lengths[start] == UNREACHABLE:
        raise UserError(f"{target} cannot be reached from {scene.graph.key(start)}")
    return graph_shortest_path(scene.graph.next_state, lengths, start)


def cmd_export_savn(args) -> int:
    _, scene = _scene(args)
    out_dir = args.out_dir
    if out_dir.exists() and not out_dir.is_dir():
        raise UserError(f"{out_dir} is a file: export-savn writes into a folder")
    there = [n for n in SAVN_FILES if (out_dir / n).exists()]
    if there and not args.overwrite:
        raise UserError(
            f"{out_dir} already holds {', '.join(there)} (an earlier export, perhaps of another "
            "scene): pass --overwrite to replace them, or choose an empty folder"
        )
    for p in scene.export_savn(out_dir):
        print(p)
    return 0


def cmd_episodes(args) -> int:
    cfg = load_config(args.profile, args.params)
    from pipeline.sim.episodes import sample_episodes

    split = args.split or cfg.episodes.split
    scenes = [get_scene(s.id, cfg, args.scenes) for s in scene_ids(cfg.scenes) if s.split == split]
    if not scenes:
        raise UserError(f"profile {cfg.profile!r} has no {split} scenes")
    episodes = sample_episodes(scenes, cfg.episodes.per_room_type, cfg.episodes.seed)
    lines = "\n".join(json.dumps(e.to_dict()) for e in episodes) + "\n"
    if args.out:
        if args.out.is_dir():
            raise UserError(f"--out {args.out} is a folder: give a file name, e.g. episodes.jsonl")
        write_text(args.out, lines)
        hard = sum(e.hard for e in episodes)
        print(f"{args.out}: {len(episodes)} episodes, {hard} with L >= 5")
    else:
        sys.stdout.write(lines)
    return 0
