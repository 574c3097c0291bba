"""What a profile costs (``python -m pipeline estimate``): its time, disk and peak memory per
stage on this CPU and on GPU nodes. Units come from the resolved config, their costs from ``unit_costs.json`` (CPU
figures measured, each with its source; GPU figures assumed, each with its reason)."""

from __future__ import annotations

import dataclasses
import inspect
import json
import math
import tempfile
from pathlib import Path

from featurize.config import featurize_config
from perception.config import perception_config
from pipeline.caches import featurized_modalities, reads_perception
from pipeline.config import ConfigError, compose, conf_dir_of, dump_params, load_config, read_params
from pipeline.constants import SPLITS, TARGETS
from pipeline.errors import UserError
from pipeline.protocol import max_steps
from pipeline.rollouts.config import rollouts_config
from pipeline.sim.scene import scene_ids
from pipeline.speech.config import speech_config
from pipeline.speech.keywords import VALIDATION_SHARE
from train.config import train_config, variant_config

UNIT_COSTS = Path(__file__).with_name("unit_costs.json")
COSTS = json.loads(UNIT_COSTS.read_text())
CPU_CORES = 2  # the machine the cpu figures were measured on


def load(profile: str | None, params: str, overrides: list[str]):
    """The profile's config as the stages see it; overrides compose it from conf/ again."""
    if not overrides:
        return load_config(profile, params)
    name = profile or read_params(params).get("profile")
    data = compose(name, conf_dir_of(params), overrides)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "params.yaml"
        path.write_text(dump_params(data))
        try:
            return load_config(None, path)
        except ConfigError as e:  # name the composition, not the temporary file
            raise ConfigError(str(e).replace(str(path), f"{name} {' '.join(overrides)}")) from None


def cache_of(fc, name: str) -> dict:
    """A modality's cache row and cost key, from its encoder built on the meta device."""
    import torch

    from featurize import registry
    from featurize.encoders import Encoder, storage_dtype

    spec = fc.modality(name)
    cls = registry.load(name).encoder_class(spec)
    fake = {"weights": "random", "backbone_weights": "random", "precision": "float32"}
    spec_meta = dataclasses.replace(spec, **{k: fake[k] for k in fake if hasattr(spec, k)})
    with torch.device("meta"):
        enc = cls(spec_meta, "meta")
    inner = [v for v in vars(enc).values() if isinstance(v, Encoder)]  # a region's backbone
    nets = [v for e in (enc, *inner) for v in vars(e).values() if isinstance(v, torch.nn.Module)]
    key = f"{cls.name}/{spec.precision}" if cls.source == "model" else cls.name
    if cls.source == "sensor" and getattr(spec, "backbone", ""):
        cached = spec.backbone.startswith("cache:")
        key = f"{cls.name}/cache" if cached else f"{spec.backbone}/{spec.precision}"
    out = [(math.prod(s), storage_dtype(d, fc.dtype).itemsize) for s, d in enc.outputs.values()]
    return {"key": key, "shapes": {a: list(s) for a, (s, _) in enc.outputs.items()},
            "bytes_per_row": sum(k * i for k, i in out), "floats_per_row": sum(k for k, _ in out),
            "input": list(cls.input_size_of(spec_meta)) if cls.source == "model" or inner else None,
            "weights": sum(p.numel() for m in nets for p in m.parameters())}  # fmt: skip


def run_of(cfg, tc, name: str, u: dict) -> dict:
    """A variant's learner, weights (all, those savn adapts) and peak memory: caches on the device
    (FeatureStore preloads a split's up to preload_bytes), Adam, savn's copies, rollout rows."""
    import torch

    from train.features import FeatureStore
    from train.learners import adapted_names
    from train.policy import build_model

    vc = variant_config(cfg, name)
    tc = dataclasses.replace(tc, learner=vc.learner or tc.learner)
    feats = [u["featurize"][c] for c in vc.caches]
    shapes = {c: u["featurize"][c]["shapes"] for c in vc.caches}
    with torch.device("meta"):
        model, loss = build_model(vc, tc, shapes, 50 if tc.target_embedding == "glove50" else 300)
        reference = set(variant_config(cfg, COSTS["train"]["processors"]["reference"]).inputs)
        extra = sum(f for i, f in processor_flops(model, shapes).items() if i not in reference)
    keep = set(adapted_names(model, tuple(tc.adapt)))
    adapted = sum(p.numel() for k, p in model.named_parameters() if k in keep)
    total = sum(p.numel() for p in [*model.parameters(), *loss.parameters()])
    preload = inspect.signature(FeatureStore).parameters["preload_bytes"].default
    split = [sum(f["rows"][s] * f["bytes_per_row"] for f in feats) for s in ("train", "val")]
    copies = adapted * tc.num_envs * 4 * tc.inner_max if tc.learner == "savn" else 0
    rollout = tc.num_envs * tc.max_steps * sum(f["floats_per_row"] for f in feats) * 8
    memory = sum(b for b in split if b <= preload) + copies + rollout
    if "bfloat16" in (tc.precision, tc.pretrain_precision) and 2 * split[0] <= preload:
        memory += split[0]  # the training split's bfloat16 copy (FeatureStore's converted)
    memory += total * COSTS["train_state_bytes_per_param"]["value"]
    return {"variant": name, "learner": tc.learner, "weights": total, "adapted": adapted,
            "memory": int(memory), "extra_flops_per_state": extra}  # fmt: skip


def processor_flops(model, shapes: dict) -> dict[str, float]:
    """Forward FLOPs of each input's processor for one state (a meta-device model: counted,
    not run)."""
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    out = {}
    for name, proc in model.processors.items():
        cache = model.input_cache[name]
        arrays = {k: torch.empty(1, *s, dtype=torch.bool if k == "mask" else torch.float32)
                  for k, s in shapes[cache].items()}  # fmt: skip
        with FlopCounterMode(display=False) as counter:
            proc(arrays if getattr(proc, "reads_arrays", False) else arrays["features"])
        out[name] = float(counter.get_total_flops())
    return out


def units(cfg, rc, fc, tc) -> dict:
    """What the profile makes: scenes, states, frames, rows and bytes, runs, clips, episodes."""
    sc, S = speech_config(cfg), COSTS["states_per_scene"]
    k = math.log(S["size_scale_1.0"] / S["size_scale_0.6"]) / math.log(1 / 0.6)
    per_scene = S["size_scale_0.6"] * (cfg.scenes.size_scale / 0.6) ** k
    ids = [i for i in scene_ids(cfg.scenes) if not rc.scenes or i.id in rc.scenes]
    scenes = {s: sum(i.split == s for i in ids) for s in SPLITS}
    states = {s: count * per_scene for s, count in scenes.items()}
    cov = COSTS["coverage_frames_per_state"]["value"]  # every state, and the walk's revisits
    walk = {s: states[s] * cov if rc.policy == "coverage" else scenes[s] * rc.random_steps
            for s in SPLITS}  # fmt: skip
    frames = {s: walk[s] * rc.episodes_per_scene * (s in rc.splits) for s in SPLITS}
    looks = {s: rc.appearances if s == "train" else 1 for s in SPLITS}
    cap = {s: (fc.max_frames or math.inf) * (s in fc.splits) for s in SPLITS}
    rows = {s: min(states[s], frames[s], cap[s]) * looks[s] for s in SPLITS}
    conditions = 1 + len(sc.noises) * len(sc.snrs_db) + bool(sc.reverb)
    per_clip = sum(len(TARGETS[r]) for r in sc.room_types) * conditions
    clips = {"dev": sc.dev_per_target * per_clip, "test": sc.test_per_target * per_clip}
    warm = tc.pretrain_updates > 0 or tc.imitation_episodes > 0
    heard = sum(min(clips[s], sc.max_eval_per_split or math.inf) for s in sc.eval_splits)
    u = {"scenes": scenes, "states_per_scene": round(per_scene, 1), "states": states,
         "frames": {s: frames[s] * looks[s] for s in SPLITS},
         "render": [cfg.render.height, cfg.render.width],
         "featurize": {m: {**cache_of(fc, m), "rows": rows}
                       for m in featurized_modalities(cfg.to_dict())},
         "episode_length": COSTS["warm_start_episode_length"]["value"] if warm else tc.max_steps,
         "speech_clips": sum(clips.values()), "speech_recognised": heard,
         "speech_backends": list(sc.backends),
         "keyword_clips": sc.keyword_clips if sc.keyword_model else 0,
         "keyword_epochs": sc.keyword_epochs,
         "eval_episodes": cfg.episodes.per_room_type * len(cfg.scenes.room_types)}  # fmt: skip
    runs = [run_of(cfg, tc, v, u) for v in tc.variants or cfg.section("variants")]
    return {**u, "runs": [r for r in runs for _ in tc.seeds]}


def train_s(cfg, tc, u: dict, run: dict, dev: str, ranks: int) -> float:
    """One run: sequential and env steps over its ranks; behaviour cloning, validation on one."""
    a3c, own = COSTS["train"]["a3c"], COSTS["train"][run["learner"]]
    c0, c1 = a3c[f"{dev}_step_ms"] / 1e3, a3c[f"{dev}_env_step_ms"] / 1e3
    l0, l1 = own[f"{dev}_step_ms"] / 1e3, own[f"{dev}_env_step_ms"] / 1e3
    if run["learner"] == "savn":  # its episodes' copies of the adapted weights, read every step
        per_weight = COSTS["savn_bytes_per_adapted_weight"]["value"]
        l1 += run["adapted"] * per_weight / (COSTS["memory_bandwidth_gb_s"][dev] * 1e9)
    imitation = min(tc.imitation_episodes, tc.episodes)
    phases = ((imitation, c0, c1), (tc.episodes - imitation, l0, l1))
    steps = sum(math.ceil(e / tc.num_envs) * tc.max_steps * s0 + e * u["episode_length"] * s1
                for e, s0, s1 in phases)  # fmt: skip
    clone = tc.pretrain_updates * (c0 + tc.pretrain_batch * c1)
    rooms = cfg.scenes.room_types
    val = tc.val_per_room_type * len(rooms) * COSTS["evaluate"]["steps_per_episode"]
    evals = (math.ceil(tc.episodes / tc.eval_every) + 1) * COSTS["inference_fraction"]["value"]
    # Inputs beyond the reference row's (the rate above) cost their processors' FLOPs: forward
    # and backward (3x forward) per state trained, forward per state validated.
    flop_s = (
        3
        * run["extra_flops_per_state"]
        / (COSTS["train"]["processors"][f"{dev}_gflop_per_s"] * 1e9)
    )
    env_steps = tc.episodes * u["episode_length"]
    extra = flop_s * (env_steps / ranks + tc.pretrain_updates * tc.pretrain_batch + evals * val)
    return steps / ranks + clone + evals * (max(map(max_steps, rooms)) * c0 + val * c1) + extra


def stages(cfg, rc, fc, tc, u: dict, cols: dict) -> list[dict]:
    """Each stage: units, seconds per column (``cols``: name -> (GPUs, CPU cores)), disk, memory."""
    (h, w), runs, episodes = u["render"], u["runs"], u["eval_episodes"]
    pix, C = h * w / 128**2, COSTS
    states, frames = sum(u["states"].values()), sum(u["frames"].values())
    out = []

    def add(stage, text, seconds, disk=0, memory=0):
        time_s = {c: float(seconds(g, cores)) for c, (g, cores) in cols.items()}
        out.append(dict(stage=stage, units=text, time_s=time_s, disk_bytes=int(disk),
                        peak_memory_bytes=int(memory)))  # fmt: skip

    per_state = C["scenes_core_ms_per_state"]["cpu"] / 1e3  # `generate`: 2 workers at most
    add("scenes", f"{sum(u['scenes'].values())} scenes, {n(states)} states",
        lambda g, c: states * per_state / min(2, c),
        states * C["scenes_bytes_per_state"]["value"])  # fmt: skip
    render = C["render_core_ms_per_frame_128"]["cpu"] / 1e3 * pix
    write = C["writer_core_ms_per_frame_128"]["cpu"] / 1e3 * pix  # one writing process
    chunk = rc.chunk_frames * h * w * C["rollouts_bytes_per_pixel_in_memory"]["value"]
    add("rollouts", f"{n(frames)} frames {w}x{h} ({rc.policy})",
        lambda g, c: frames * max(render / max(c - 1, 1), write),
        frames * pix * C["rollouts_bytes_per_frame_128"]["value"],
        chunk * max(2 * rc.workers, 4))  # fmt: skip
    if reads_perception(cfg.to_dict()):  # as dvc.yaml has it
        pc, P = perception_config(cfg), C["perception"]
        per = pc.batch_size / 16 * (math.prod(pc.input_size) / 128**2 if pc.input_size else pix)
        steps = {t: pc.steps_of(t) for t in pc.tasks}
        read_s = P["read_ms_per_frame"] / 1e3
        trained = read_s * (pc.train_frames or u["states"]["train"]) + 2 * read_s * (
            pc.eval_frames or u["states"]["val"]
        )
        add("perception", ", ".join(f"{t} {n(s)} steps" for t, s in steps.items()),
            lambda g, c: trained + P["scoring_s"] + sum(
                s * per * P[f"{'cpu' if g == 0 else 'gpu'}_s_per_step_16_128"][t]
                for t, s in steps.items()))  # fmt: skip
    host, act = C["featurize_host"], C["featurize_activation_factor"]["value"]
    for m, f in u["featurize"].items():
        if f["key"] not in C["featurize_fps"]:
            raise UserError(f"{UNIT_COSTS} has no featurize_fps entry {f['key']!r} (featurize.{m})")
        unit = C["featurize_fps"][f["key"]]
        ref, size = unit.get("ref_input", [224, 224]), f["input"] or [h, w]
        scale = {"input": ref[0] * ref[1] / (size[0] * size[1]), "render": 1 / pix, "none": 1}
        cpu = unit["cpu"] * scale[unit["scale"]]
        # A rank on a GPU: the network's rate, or its decoding and storing threads' if slower.
        store = host["store_ms_per_125kb_row"] * f["bytes_per_row"] / 125_440
        cap = 1e3 / max(host["decode_ms_per_frame_128"] * pix, store)
        rank = cpu if unit["gpu"] is None else min(unit["gpu"] * scale[unit["scale"]], cap)
        rows, row = sum(f["rows"].values()), f["bytes_per_row"]
        memory = f["weights"] * 4 + fc.batch_size * 3 * size[0] * size[1] * 4 * act
        add(f"featurize@{m}", f"{n(rows)} rows x {b(row)} ({f['key']})",
            lambda g, c, rows=rows, cpu=cpu, rank=rank: rows / (cpu if g == 0 else rank * g),
            rows * row, memory + fc.shard_size * f["floats_per_row"] * 4)  # fmt: skip
    sp, clips, heard = C["speech"], u["speech_clips"], u["speech_recognised"]
    recognise = sum(sp["recognise_s_per_clip"].get(k, 0.0) for k in u["speech_backends"])
    speech = clips * sp["synth_s_per_clip"] + heard * recognise
    if u["keyword_clips"]:
        kc, kw = u["keyword_clips"], C["speech_keywords"]
        fit = kc * (1 - VALIDATION_SHARE) * u["keyword_epochs"]  # the clips trained on
        keywords = kc * kw["s_per_clip"] + fit * kw["train_s_per_clip_epoch"]
        add("speech_keywords", f"{n(kc)} commands x {u['keyword_epochs']} epochs",
            lambda g, c: keywords, kw["bytes"])  # fmt: skip
    add("speech", f"{n(clips)} clips, {n(heard)} recognised", lambda g, c: speech,
        clips * sp["bytes_per_clip"])  # fmt: skip

    def training(g, c):  # runs in turn here; on GPUs side by side, spare GPUs as DDP ranks
        if g == 0 or not runs:
            return sum(train_s(cfg, tc, u, r, "cpu", 1) for r in runs)
        waves, ranks = (math.ceil(len(runs) / g), 1) if len(runs) >= g else (1, g // len(runs))
        return waves * max(train_s(cfg, tc, u, r, "gpu", ranks) for r in runs)

    learners = "/".join(dict.fromkeys(r["learner"] for r in runs))
    nrun = f"{len(runs)} run{'s' * (len(runs) != 1)}"
    steps = n(tc.episodes * u["episode_length"])
    add("train", f"{nrun} x {n(tc.episodes)} episodes, {steps} env steps ({learners})",
        training, sum(r["weights"] for r in runs) * C["checkpoint_bytes_per_param"]["value"],
        max((r["memory"] for r in runs), default=0))  # fmt: skip
    add("commands", f"{n(episodes)} episodes",
        lambda g, c: episodes * C["commands_s_per_episode"]["value"])  # fmt: skip
    ev = C["evaluate"]
    row = episodes * ev["steps_per_episode"] * ev["ms_per_step"] / 1e3 + ev["row_overhead_s"]
    add("evaluate", f"{nrun} + 2 reference agents x {n(episodes)} episodes",
        lambda g, c: row * (len(runs) if g == 0 else math.ceil(len(runs) / g)),
        (len(runs) + 2) * episodes * ev["bytes_per_episode"])  # fmt: skip
    add("report", "1", lambda g, c: C["report_s"]["value"])
    return out


def estimate(cfg, gpus: list[int], cores: int) -> dict:
    conf = rollouts_config(cfg), featurize_config(cfg), train_config(cfg)
    cols = {"cpu": (0, CPU_CORES), **{f"gpu{g}": (g, g * cores) for g in dict.fromkeys(gpus)}}
    u = units(cfg, *conf)
    rows = stages(cfg, *conf, u, cols)
    total = {"time_s": {c: sum(r["time_s"][c] for r in rows) for c in cols},
             "disk_bytes": sum(r["disk_bytes"] for r in rows),
             "peak_memory_bytes": max(r["peak_memory_bytes"] for r in rows)}  # fmt: skip
    label = {c: f"{g} GPU{'s' * (g > 1)}, {k} cores" for c, (g, k) in cols.items()}
    return {"profile": cfg.profile, "source": cfg.source, "unit_costs": str(UNIT_COSTS),
            "columns": {**label, "cpu": f"this CPU, {CPU_CORES} cores"}, "units": u,
            "stages": rows, "total": total, "assumptions": assumptions(u)}  # fmt: skip


def assumptions(u: dict) -> dict:
    """The assumed figures this estimate uses, by name."""
    found = {k: e.get("source", "") for k, e in COSTS.items() if isinstance(e, dict)}
    out = {**COSTS["assumptions"], **{k: v for k, v in found.items() if v.startswith("ASSUMED")}}
    fps = COSTS["featurize_fps"]
    for key in dict.fromkeys(f["key"] for f in u["featurize"].values()):
        if fps[key]["gpu"] is not None:
            out[f"gpu featurize {key}"] = f"{fps[key]['gpu']} frames/s: {fps[key]['gpu_note']}"
    for learner in dict.fromkeys(["a3c", *(r["learner"] for r in u["runs"])]):  # savn's uses a3c's
        out[f"gpu train {learner}"] = COSTS["train"][learner]["gpu_note"]
    if any(r["extra_flops_per_state"] for r in u["runs"]):
        out["gpu train processors"] = COSTS["train"]["processors"]["gpu_note"]
    out["gpu evaluate"] = COSTS["evaluate"]["gpu_note"]
    return {k: v.replace("ASSUMED: ", "") for k, v in out.items()}


def n(x: float) -> str:
    return f"{x / 1e6:.3g}M" if x >= 1e6 else f"{x / 1e3:.3g}k" if x >= 1e3 else f"{x:.0f}"


def b(x: float) -> str:
    unit, div = next((u, d) for u, d in (("TB", 1e12), ("GB", 1e9), ("MB", 1e6), ("KB", 1e3),
                                         ("B", 1), ("", 0)) if x >= d)  # fmt: skip
    return f"{x / div:.3g} {unit}" if div else "-"


def t(s: float) -> str:
    spans = (("s", 1, 90), ("min", 60, 5400), ("h", 3600, 172800), ("d", 86400, math.inf))
    unit, div, _ = next(x for x in spans if s < x[2])
    return f"{s / div:{'.2g' if s / div < 10 else '.0f'}} {unit}"


def render_text(est: dict) -> str:
    """A Markdown table, a paragraph for the README, and the assumptions."""
    cols, tot, rows = est["columns"], est["total"], est["stages"]
    head = ["stage", "units", *cols.values(), "disk", "peak memory"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in [*rows, {"stage": "**total**", "units": "", **tot}]:
        cells = [r["stage"], r["units"], *(t(r["time_s"][c]) for c in cols)]
        cells += [b(r["disk_bytes"]), b(r["peak_memory_bytes"])]
        lines.append("| " + " | ".join(cells) + " |")
    big = max(rows, key=lambda r: r["time_s"]["cpu"])
    where = "; ".join(f"{t(tot['time_s'][c])} on {label}" for c, label in cols.items())
    lines += ["", f"Profile `{est['profile']}`, estimated by `python -m pipeline estimate` from "
              "per-unit costs (`pipeline/unit_costs.json`: CPU figures measured on the 2-core "
              f"machine, GPU figures assumed): {where}. The largest stage on the CPU is "
              f"{big['stage']} ({t(big['time_s']['cpu'])}); the outputs take "
              f"{b(tot['disk_bytes'])}, and a stage peaks at {b(tot['peak_memory_bytes'])} of "
              "memory.", "", "Assumptions:"]  # fmt: skip
    return "\n".join([*lines, *(f"- {k}: {v}" for k, v in est["assumptions"].items())])
