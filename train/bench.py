"""``python -m pipeline bench train``: env stepping alone, and a3c and savn training env steps/s
on the fast path (``train.precision: bfloat16``) and on float32, side by side in one run.

Runs on synthetic caches with the paper's RGB shape (512x7x7) keyed by one tiny-profile scene,
so it needs no featurize output. ``--quick`` for smoke runs.
"""

from __future__ import annotations

import atexit
import shutil
import tempfile
import time

import torch

from pipeline.bench import benchmark


def _setup(
    cfg, learner: str, num_envs: int, hidden: int, device: str, precision="float32",
    shape=(512, 7, 7),
):  # fmt: skip
    from pipeline.sim.store import get_scene
    from train.config import TrainConfig, VariantConfig
    from train.policy import build_model, load_split, target_table
    from train.synthetic import synthetic_config, write_synthetic_caches

    cfg = synthetic_config(cfg)
    scene = get_scene("FloorPlan401", cfg)
    root = tempfile.mkdtemp(prefix="bench-train-")
    atexit.register(shutil.rmtree, root, True)  # the split may read its caches until then
    write_synthetic_caches(
        root, "train", [scene], ("rgb",), shapes={"rgb": {"features": tuple(shape)}}
    )
    tc = TrainConfig(learner=learner, num_envs=num_envs, hidden_size=hidden, features=root,
                     device=device, precision=precision,
                     adapt=("processors", "target", "action", "fuse", "actor", "critic"))  # fmt: skip
    vc = VariantConfig(inputs=("rgb",))
    split = load_split(cfg, tc, vc, "train", device, [scene])
    split.targets = target_table(device)
    model, loss_net = build_model(vc, tc, {"rgb": {"features": list(shape)}})
    model.to(device)
    loss_net.to(device)
    return tc, split, model, loss_net


def _sync(device):
    if str(device).startswith("cuda"):
        torch.cuda.synchronize()


def env_steps_per_second(split, n: int, steps: int, device) -> float:
    env = split.env
    gen = torch.Generator(device=device).manual_seed(0)
    env.sample(n, 10**9, gen)
    actions = torch.randint(0, 5, (steps, n), device=device, generator=gen)  # no Done: all run
    env.step(actions[0])
    _sync(device)
    t = time.perf_counter()
    for a in actions:
        env.step(a)
    _sync(device)
    return n * steps / (time.perf_counter() - t)


def timed_update(tc, split, model, loss_net, opt, u: int, device) -> tuple[float, int]:
    """Seconds and env steps of one full update (sampling, stepping, gathering, loss,
    backward, Adam) seeded by ``u``."""
    from train.driver import update_step

    gen = torch.Generator(device=device).manual_seed(u)
    _sync(device)
    t = time.perf_counter()
    info = update_step(model, loss_net, opt, tc.learner, split, tc, gen)
    _sync(device)
    return time.perf_counter() - t, info["env_steps"]


def timed_run(cfg, learner: str, num_envs: int, device: str, precision: str) -> tuple:
    """(tc, split, model, loss_net, optimiser) of one timed training setup at hidden 512."""
    tc, split, model, loss_net = _setup(cfg, learner, num_envs, 512, device, precision)
    params = list(model.parameters()) + list(loss_net.parameters())
    return tc, split, model, loss_net, torch.optim.Adam(params, lr=tc.lr, eps=tc.adam_eps,
                                                         amsgrad=True)  # fmt: skip


def rates_in_turns(runs: dict, warm: int, rounds: int, device, before=None) -> dict:
    """Env steps/s of each of ``runs`` (key -> ``timed_run``), one update each per round so a
    busy machine slows them alike; ``warm`` rounds untimed; ``before(key)`` runs before each."""
    seconds = {k: 0.0 for k in runs}
    steps = {k: 0 for k in runs}
    for u in range(warm + rounds):
        for key, run in runs.items():
            if before is not None:
                before(key)
            dt, n = timed_update(*run, u, device)
            if u >= warm:
                seconds[key] += dt
                steps[key] += n
    return {k: steps[k] / seconds[k] for k in runs}


@benchmark("train")
def bench_train(args) -> dict:
    """a3c and savn env steps/s under ``train.precision: bfloat16`` (the fast path: bfloat16
    matrix products, on AMX or AVX-512 BF16 where the CPU has them) and float32, at the
    paper's shapes; per learner, the two precisions are timed in turns, one update each per
    round."""
    from pipeline.config import load_config

    cfg = load_config(args.profile, args.params)
    device = cfg.section("train").get("device", "cpu")
    threads = cfg.section("train").get("threads", 0)
    if threads:
        torch.set_num_threads(threads)
    quick = getattr(args, "quick", False)
    # 256 episodes per update: at 64 the per-step work that does not grow with the batch
    # (Python, small ops, the 30-step loop) held a3c to ~1,100 env steps/s here, at 256 ~1,650.
    # Warm-up rounds: bfloat16's oneDNN kernels are made per shape, and the number of running
    # episodes (a product's row count) changes every step, so the first updates of a process
    # are slower on that path.
    n_env, warm, rounds = (16, 1, 1) if quick else (256, 3, 8)
    stepping = _setup(cfg, "a3c", n_env, 512, device)[1]
    out = {
        "device": device,
        "threads": torch.get_num_threads(),
        "num_envs": n_env,
        "hidden_size": 512,
        "env_steps_per_s_stepping": env_steps_per_second(
            stepping, 4096 if quick else 65536, 20 if quick else 200, device
        ),
    }
    del stepping
    # One learner at a time, as a training process runs one: with savn's runs interleaved,
    # a3c's updates ran at about two thirds of their speed alone (allocator and oneDNN kernel caches
    # shared with savn's larger, per-episode tensors). The two precisions of a learner are
    # timed in turns, one update each per round, so a busy machine slows them alike.
    for learner in ("a3c", "savn"):
        runs = {p: timed_run(cfg, learner, n_env, device, p) for p in ("bfloat16", "float32")}
        rates = rates_in_turns(runs, warm, rounds, device)
        fast, fp32 = rates["bfloat16"], rates["float32"]
        out[f"{learner}_env_steps_per_s"] = fast
        out[f"{learner}_fp32_env_steps_per_s"] = fp32
        out[f"{learner}_speedup_vs_fp32"] = fast / fp32
        if learner == "savn":
            out["savn_adapted"] = list(runs["float32"][0].adapt)
        del runs
    out["fast_path"] = "train.precision: bfloat16"
    return {k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}


@benchmark("pretrain")
def bench_pretrain(args) -> dict:
    """Behaviour-cloning steps per second (``train.driver.pretrain_step``: 256 states under
    bfloat16 autocast, as the default profile runs them) with the feature store's bfloat16
    copy (``FeatureStore.converted``) and with every batch converted from the stored float16
    instead, in turns, one step each per round, on the same synthetic cache of
    EfficientNet-Lite0's map (1280x7x7). Both start from the same weights and draw the same
    batches, so they must end with the same weights (``same_weights``)."""
    import copy
    import dataclasses

    from pipeline.config import load_config
    from train.driver import pretrain_step

    cfg = load_config(args.profile, args.params)
    threads = cfg.section("train").get("threads", 0)
    if threads:
        torch.set_num_threads(threads)
    quick = getattr(args, "quick", False)
    warm, rounds = (1, 2) if quick else (3, 30)
    tc, split, model, _ = _setup(cfg, "a3c", 32, 128, "cpu", shape=(1280, 7, 7))
    tc = dataclasses.replace(tc, pretrain_batch=256, pretrain_precision="bfloat16")
    per_batch = copy.copy(split)
    per_batch.store = copy.copy(split.store)
    per_batch.store.converted, per_batch.store.convert_budget = {}, 0
    runs = {}
    for key, sp in (("copy", split), ("per_batch", per_batch)):
        m = copy.deepcopy(model)
        runs[key] = (m, torch.optim.Adam(m.parameters(), lr=tc.imitation_lr, amsgrad=True), sp)
    seconds = dict.fromkeys(runs, 0.0)
    for k in range(warm + rounds):
        for key, (m, opt, sp) in runs.items():
            gen = torch.Generator().manual_seed(k)
            torch.manual_seed(k)
            t = time.perf_counter()
            pretrain_step(m, opt, sp, tc, gen)
            if k >= warm:
                seconds[key] += time.perf_counter() - t
    a, b = (runs[k][0].state_dict() for k in ("copy", "per_batch"))
    fast, slow = rounds / seconds["copy"], rounds / seconds["per_batch"]
    return {
        "threads": torch.get_num_threads(),
        "batch": tc.pretrain_batch,
        "features": [1280, 7, 7],
        "steps_per_s": round(fast, 3),
        "per_batch_steps_per_s": round(slow, 3),
        "speedup": round(fast / slow, 3),
        "same_weights": all(torch.equal(a[n], b[n]) for n in a),
    }


LEARNING = {
    "learner": "a3c", "episodes": 6000, "num_envs": 32, "eval_every": 6000, "hidden_size": 128,
    "lr": 5e-4, "pretrain_updates": 300, "pretrain_batch": 128, "imitation_episodes": 3000,
    "imitation_lr": 2e-3, "val_per_room_type": 100, "normalize_features": True,
    "missing_features": "zero",
}  # fmt: skip
"""``bench train-learning``'s recipe: the default profile's (behaviour cloning, DAgger, then
a3c) scaled to minutes on generated caches, with 100 validation episodes per room type."""


PRECISIONS = {"bfloat16": "bf16", "float32": "fp32"}
"""The two numeric paths ``bench train-learning`` compares, with the prefixes of its figures."""


@benchmark("train-learning")
def bench_train_learning(args) -> dict:
    """Does the fast path learn as well as float32? ``LEARNING`` over the profile's ``train``
    section (``--profile tiny``: its scenes), on generated caches (``train.synthetic``) of the
    profile's train scenes, trained once per precision and seed (``--seeds N``: seeds 0 to
    N-1, the same seeds for both paths, so paired runs differ only by the numeric path). Each
    final policy plays the same ``val_per_room_type`` episodes per room type (drawn with seed
    0, actions sampled from seed 0), so the two paths are compared on identical episodes:
    per path the mean success with a 95 % interval over seeds and episodes, and bfloat16 minus
    float32 with its paired interval (``evaluate.stats``)."""
    import dataclasses
    import json
    from pathlib import Path

    from pipeline.config import load_config
    from pipeline.sim.episodes import sample_episodes
    from pipeline.sim.scene import scene_ids
    from pipeline.sim.store import get_scene
    from train.driver import train
    from train.policy import load_policy, policy_split, run_episodes
    from train.synthetic import synthetic_config, write_synthetic_caches

    cfg = synthetic_config(load_config(args.profile, args.params))
    quick = getattr(args, "quick", False)
    seeds = list(range(getattr(args, "seeds", None) or (1 if quick else 3)))
    root = Path(tempfile.mkdtemp(prefix="bench-train-learning-"))
    try:
        # Validated on the training scenes: at this scale the policy fits its scenes but does not
        # yet generalise to new ones, and the question is whether both paths learn alike.
        train_scenes = [get_scene(i.id, cfg) for i in scene_ids(cfg.scenes) if i.split == "train"]
        scenes = {"train": train_scenes, "val": train_scenes}
        for split, sc in scenes.items():
            write_synthetic_caches(root / "features", split, sc)
        variant = (cfg.section("train").get("variants") or ["baseline"])[0]
        extra = {**LEARNING, "episodes": 64, "eval_every": 64} if quick else LEARNING
        episodes = sample_episodes(scenes["val"], extra["val_per_room_type"], 0)
        success = {p: [] for p in PRECISIONS}
        spl = {p: [] for p in PRECISIONS}
        seconds = {p: 0.0 for p in PRECISIONS}
        for seed in seeds:
            for precision in PRECISIONS:
                sections = dict(cfg.sections)
                sections["train"] = {**sections["train"], "features": str(root / "features"),
                                     "precision": precision, **extra, "seed": seed}  # fmt: skip
                run = dataclasses.replace(cfg, sections=sections)
                out = root / f"{precision}-seed{seed}"
                t = time.perf_counter()
                train(run, variant, out, fresh=True, scenes=scenes, progress=False)
                seconds[precision] += time.perf_counter() - t
                policy = load_policy(out / "checkpoints" / "last.pt")
                data = policy_split(policy, run, "val", scenes["val"], name=str(out))
                batch = run_episodes(policy, data, episodes, seed=0)
                success[precision].append(batch.success.float().tolist())
                spl[precision].append(batch.spl.tolist())
        random = json.loads((out / "metrics.json").read_text())["random_val_success"]
    finally:
        shutil.rmtree(root, ignore_errors=True)
    figures = {"profile": cfg.profile, "variant": variant, "seeds": seeds,
               "val_episodes": len(episodes), "random_val_success": random}  # fmt: skip
    figures.update(compare_precisions(success, spl, seconds))
    return figures


def compare_precisions(success: dict, spl: dict, seconds: dict) -> dict:
    """``bench train-learning``'s figures from each path's (seeds, episodes) successes and SPL
    on shared episodes: per path the mean, its 95 % interval over seeds and episodes and the
    per-seed means; bfloat16 minus float32, paired on the episodes, with its interval (the
    seeds of the two paths resampled independently, as for two rows of the report, which
    over-covers for runs that share their seeds);
    ``bf16_not_shown_worse``: that interval reaches 0 or lies above it (with few seeds a wide
    interval, so read it beside the interval)."""
    from evaluate.stats import paired_difference, row_interval

    out = {}
    for precision, name in PRECISIONS.items():
        s = row_interval(success[precision])
        out[f"{name}_val_success"] = round(s.mean, 4)
        out[f"{name}_val_success_95"] = [round(s.low, 4), round(s.high, 4)]
        out[f"{name}_val_success_per_seed"] = [
            round(sum(r) / len(r), 4) for r in success[precision]
        ]
        out[f"{name}_val_spl"] = round(row_interval(spl[precision]).mean, 4)
        out[f"{name}_seconds"] = round(seconds[precision], 2)
    d = paired_difference(success["bfloat16"], success["float32"])
    out["bf16_minus_fp32"] = round(d.mean, 4)
    out["bf16_minus_fp32_95"] = [round(d.low, 4), round(d.high, 4)]
    out["bf16_not_shown_worse"] = d.high >= 0.0
    out["bf16_within_fp32_interval"] = (
        out["fp32_val_success_95"][0] <= out["bf16_val_success"] <= out["fp32_val_success_95"][1]
    )
    return out
