"""The training driver: episodes -> loss -> step, validation, checkpoints, curves.

Every update ``u`` seeds its own generators from (seed, rank, u) through
``pipeline.seeds.derive_seed``, so two runs of one config give the same checkpoints bit for bit
and a run resumed from a checkpoint continues exactly as if it had not stopped (CPU).
``last.pt`` is written after every validation, ``best.pt`` when the validation success is the
best so far (SAVN keeps the best checkpoint). A non-finite loss stops training before the step;
``last.pt`` stays the last good. Wall-clock figures go to ``timing.json`` beside the outputs,
never into the checkpoints, curves or metrics that DVC hashes (same inputs, same bytes).
"""

from __future__ import annotations

import dataclasses
import io
import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
from tqdm import tqdm

from pipeline.config import dumps
from pipeline.constants import TARGET_CLASSES
from pipeline.errors import UserError
from pipeline.outputs import (
    clean_stale_temporaries,
    output_lock,
    temporary_path,
    write_bytes,
    write_text,
)
from pipeline.protocol import max_steps
from pipeline.provenance import provenance
from pipeline.seeds import derive_seed
from pipeline.sim.episodes import sample_episodes
from pipeline.sim.scene import scene_ids
from pipeline.sim.store import get_scene
from train.config import INPUT_CACHE, TrainConfig, VariantConfig, train_config, variant_config
from train.env import TARGET_INDEX, GraphTables, NavEnv
from train.features import FeatureStore, array_shapes, fingerprints, open_split_caches
from train.learners import LEARNERS, a3c_loss, autocast, expert_nll, imitation_loss, rollout
from train.model import MVVIN, TARGET_DIM, InteractionLoss, feature_stats


class TrainingDiverged(UserError):
    """The loss became NaN or infinite; no step was taken with it."""


def target_table(device="cpu", source: str = "glove50") -> torch.Tensor:
    """(C, D) word vectors of every target class, in TARGET_CLASSES order (see
    ``TrainConfig.target_embedding``: GloVe 50-d, or a JSON table such as SAVN's 300-d)."""
    from pipeline.speech.embedding import target_embedding

    if source == "auto":
        from pipeline.savn_import.importer import GLOVE_TABLE
        from pipeline.sim.store import DEFAULT_STORE

        table = Path(DEFAULT_STORE) / GLOVE_TABLE
        source = str(table) if table.exists() else "glove50"
    if source == "glove50":
        rows = [target_embedding(t) for t in TARGET_CLASSES]
    else:
        path = Path(source)
        try:
            table = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise UserError(
                f"train.target_embedding: cannot read {path} ({e}); run `python -m pipeline "
                f"import-savn` with a release that has thor_glove, or set it to glove50"
            ) from None
        missing = [t for t in TARGET_CLASSES if t not in table]
        if missing:
            raise UserError(f"{path} has no vector for {missing}; it needs every target class")
        rows = [np.asarray(table[t], np.float32) for t in TARGET_CLASSES]
        if len({len(r) for r in rows}) != 1:
            raise UserError(f"{path}: the vectors differ in length")
    return torch.tensor(np.stack(rows), dtype=torch.float32, device=device)


@dataclass
class Split:
    """Scenes, graph tables and feature rows of one dataset split, on one device."""

    scenes: list
    env: NavEnv
    store: FeatureStore
    caches: dict
    targets: torch.Tensor | None = None
    """(C, 50) target-class embeddings."""


def load_split(cfg, tc: TrainConfig, vc: VariantConfig, split: str, device, scenes=None) -> Split:
    if scenes is None:
        scenes = [get_scene(i.id, cfg) for i in scene_ids(cfg.scenes) if i.split == split]
    if not scenes:
        raise UserError(f"no {split} scenes in profile {cfg.profile!r}")
    caches = open_split_caches(cfg, split, vc.caches, scenes, tc.features, tc.rollouts)
    tables = GraphTables.from_scenes(scenes).to(device)
    store = FeatureStore(caches, [s.id for s in scenes], device)
    store.coverage = store.check_states(tables.num_states, tc.missing_features)
    return Split(scenes, NavEnv(tables), store, caches)


def build_model(
    vc: VariantConfig, tc: TrainConfig, shapes: dict, target_dim: int = TARGET_DIM
) -> tuple[MVVIN, InteractionLoss]:
    model = MVVIN(vc.inputs, shapes, INPUT_CACHE, tc.hidden_size, tc.dropout,
                  tc.normalize_features, target_dim)  # fmt: skip
    return model, InteractionLoss(tc.inner_every)


def eval_caps(room_types: list[str]) -> list[int]:
    """SAVN's evaluation step caps (pipeline.protocol), the same as evaluation's."""
    return [max_steps(r) for r in room_types]


def reset_to(env: NavEnv, episodes, tc) -> NavEnv:
    """Reset ``env`` to ``episodes`` (pipeline.sim.episodes.Episode) with the evaluation caps."""
    ids = env.tables.scene_ids
    scene = [ids.index(e.scene_id) for e in episodes]
    start = [
        int(env.tables.offset[k]) + e.start_state for k, e in zip(scene, episodes, strict=True)
    ]
    target = [TARGET_INDEX[e.target] for e in episodes]
    env.reset(scene, target, start, eval_caps([e.room_type for e in episodes]))
    return env


def run_episodes(model, loss_net, split: Split, episodes, tc, learner, seed=0, greedy=False):
    """Run ``episodes`` (pipeline.sim.episodes.Episode) in one batch with the evaluation caps;
    ``savn`` adapts at test time with its learned loss (SAVN). Returns the env and rollout."""
    env = reset_to(split.env, episodes, tc)
    gen = torch.Generator(device=env.device).manual_seed(seed)
    model.eval()
    adaptive = LEARNERS[learner][1]
    # savn adapts at test time, so its forward passes keep a (short) graph; a3c needs none.
    with torch.set_grad_enabled(adaptive):
        ro = rollout(
            model, env, split.store, split.targets, tc, gen,
            loss_net=loss_net, adapt=adaptive, create_graph=False, greedy=greedy,
        )  # fmt: skip
    model.train()
    return env, ro


def validate(model, loss_net, split: Split, episodes, tc, learner) -> dict[str, float]:
    env, ro = run_episodes(model, loss_net, split, episodes, tc, learner, seed=tc.seed)
    return {
        "success": float(env.success.float().mean()),
        "spl": float(env.spl().mean()),
        "reward": float(ro.reward.sum(0).mean()),
        "length": float(env.length.float().mean()),
    }


def random_reference(split: Split, episodes, tc, seed: int = 0, repeats: int = 8) -> dict:
    """A uniformly random agent (Done included) on the validation episodes, with the same caps,
    averaged over ``repeats`` seeds: the bar the learning goal is measured against."""
    success = spl = 0.0
    for r in range(repeats):
        env = reset_to(split.env, episodes, tc)
        gen = torch.Generator(device=env.device).manual_seed(seed + r)
        while not bool(env.done.all()):
            env.step(torch.randint(0, 6, (len(episodes),), generator=gen, device=env.device))
        success += float(env.success.float().mean()) / repeats
        spl += float(env.spl().mean()) / repeats
    return {"success": success, "spl": spl}


def _world() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def average_gradients(params) -> None:
    """All-reduce the gradients over the processes (torchrun), as one synchronous A3C step.

    Written by hand rather than through ``DistributedDataParallel``: DDP all-reduces from
    hooks on each parameter's gradient accumulation while ``backward`` runs, and supports
    neither what savn's update is nor what the gates' gradient does here. savn runs the
    network through ``functional_call`` under ``vmap`` with per-episode copies of the weights
    (DDP's forward is never called) and takes its inner steps with ``autograd.grad``
    (``create_graph``), which DDP does not support; ``TimeBatchedGates`` writes the LSTM
    weights' gradient in a callback at the very end of the backward pass, after DDP's buckets
    would have been reduced. One all-reduce per parameter after ``backward``, before the clip,
    gives every process the same averaged gradient and so the same weights, as DDP would."""
    rank, world = _world()
    if world == 1:
        return
    for p in params:
        if p.grad is not None:
            dist.all_reduce(p.grad, op=dist.ReduceOp.SUM)
            p.grad /= world


def optimizer_step(opt, loss: torch.Tensor, tc, what: str) -> None:
    """Refuse a non-finite loss (before any weight changes), then backward, the all-reduce of
    the gradients over the processes, the norm clip and the Adam step."""
    if not torch.isfinite(loss):
        raise TrainingDiverged(f"{what} is {float(loss.detach())}")
    opt.zero_grad(set_to_none=True)
    loss.backward()
    params = [p for g in opt.param_groups for p in g["params"]]
    average_gradients(params)
    torch.nn.utils.clip_grad_norm_(params, tc.grad_clip)
    opt.step()


def pretrain_step(model, opt, split: Split, tc, gen) -> float:
    """One behaviour-cloning step on single states: ``pretrain_batch`` (scene, target, state)
    drawn uniformly (a scene, a target class present in it, any of its states), the LSTM state
    and previous action zero, loss -log P(any expert action) where an expert action exists."""
    env, t = split.env, split.env.tables
    n = tc.pretrain_batch
    env.sample(n, tc.max_steps, gen)
    ends = torch.cat([t.offset[1:], torch.tensor([t.num_states], device=t.offset.device)])
    size = (ends - t.offset)[env.scene]
    pick = (torch.rand(n, generator=gen, device=env.device) * size).long()
    env.reset(env.scene, env.target, t.offset[env.scene] + pick, tc.max_steps)
    label = env.expert()
    obs = split.store.gather(env.state)
    hx = torch.zeros(n, model.hidden_size, device=env.device)
    prev = torch.zeros(n, label.shape[1], device=env.device)
    with autocast(tc, env.device):
        logits = model(obs, split.targets[env.target], prev, hx, hx)[0]
    nll = expert_nll(torch.log_softmax(logits.float(), -1), label)
    loss = nll.sum() / label.any(-1).sum().clamp(min=1)
    optimizer_step(opt, loss, tc, "pretraining loss")
    return float(loss.detach())


def pretrain(model, opt, split: Split, tc, rank: int, start: int, progress: bool) -> list[float]:
    """``train.pretrain_updates`` behaviour-cloning steps (``pretrain_step``), seeded per step."""
    for group in opt.param_groups:
        group["lr"] = tc.imitation_lr or tc.lr
    losses = []
    bar = tqdm(range(start, tc.pretrain_updates), disable=not progress or rank > 0,
               desc="pretrain (behaviour cloning)", unit="upd")  # fmt: skip
    for k in bar:
        torch.manual_seed(derive_seed(tc.seed, rank, "pretrain", k))
        gen = torch.Generator(device=split.env.device).manual_seed(
            derive_seed(tc.seed, rank, "pretrain", k, "episodes")
        )
        losses.append(pretrain_step(model, opt, split, tc, gen))
        if k % 20 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}")
    return losses


def _save(path: Path, obj: dict) -> None:
    # Saved through a buffer: torch names the archive's records after the file, and the
    # temporary's name holds the process id, which would change the bytes from run to run.
    buf = io.BytesIO()
    torch.save(obj, buf)
    write_bytes(path, buf.getvalue())


def load_checkpoint(path: Path, device, mend: str) -> dict:
    """``torch.load`` of a checkpoint, with a clear error (naming ``mend``) for a file that is
    truncated, empty or not a checkpoint."""
    try:
        ck = torch.load(path, map_location=device, weights_only=False)
    except FileNotFoundError:
        raise UserError(f"{path} not found; {mend}") from None
    except Exception as e:  # torch raises several types for a damaged zip or pickle
        raise UserError(
            f"{path} is not a readable checkpoint ({type(e).__name__}: {e}); {mend}"
        ) from None
    missing = [k for k in ("config", "shapes", "inputs", "model", "state") if k not in ck]
    if not isinstance(ck, dict) or missing:
        raise UserError(f"{path} is not an MVV-IN checkpoint (lacks {missing}); {mend}")
    return ck


def update_step(
    model, loss_net, opt, learner, split: Split, tc, gen, imitate: bool = False
) -> dict[str, float]:
    """One update: N episodes, the A3C loss (through the inner steps for savn), Adam step.
    ``imitate``: the warm start's update instead (no adaptation, expert labels, imitation_loss)."""
    split.env.sample(tc.num_envs, tc.max_steps, gen)
    if imitate:
        ro = rollout(model, split.env, split.store, split.targets, tc, gen, expert=True)
        loss, info = imitation_loss(ro, tc)
    else:
        ro = LEARNERS[learner][0](model, loss_net, split.env, split.store, split.targets, tc, gen)
        loss, info = a3c_loss(ro, tc)
    optimizer_step(opt, loss, tc, "loss")
    env = split.env
    return {
        "loss": float(loss.detach()),
        **info,
        "success": float(env.success.float().mean()),
        "reward": float(ro.reward.sum(0).mean()),
        "env_steps": ro.env_steps,
    }


def train(
    cfg,
    variant: str,
    out: Path,
    fresh: bool = False,
    stop_after: int | None = None,
    scenes: dict[str, list] | None = None,
    progress: bool = True,
) -> dict:
    """Train ``variant`` into ``out``: checkpoints/{last,best}.pt, curves.json, curves.png and
    metrics.json (DVC tracks the checkpoints folder as an output, the rest as metrics/plots).
    ``stop_after`` ends this run after that many updates (tests of resuming)."""
    tc, vc = train_config(cfg), variant_config(cfg, variant)
    rank, world = _world()
    out = Path(out)
    if rank > 0:
        return _train(cfg, tc, vc, variant, out, fresh, stop_after, scenes, progress)
    with output_lock(out, f"train {variant}"):
        clean_stale_temporaries(out / "checkpoints" / "last.pt")
        clean_stale_temporaries(out / "checkpoints" / "best.pt")
        return _train(cfg, tc, vc, variant, out, fresh, stop_after, scenes, progress)


def _train(cfg, tc, vc, variant, out, fresh, stop_after, scenes, progress) -> dict:
    rank, world = _world()
    device = torch.device(tc.device)
    if device.type == "cuda" and world > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    if tc.threads:
        torch.set_num_threads(tc.threads)
    ckdir = out / "checkpoints"
    ckdir.mkdir(parents=True, exist_ok=True)
    train_split = load_split(cfg, tc, vc, "train", device, (scenes or {}).get("train"))
    val_split = load_split(cfg, tc, vc, "val", device, (scenes or {}).get("val"))
    targets = target_table(device, tc.target_embedding)
    train_split.targets = val_split.targets = targets
    shapes = array_shapes(train_split.caches)
    if shapes != array_shapes(val_split.caches):
        raise UserError(
            f"train and val caches differ in shape: {shapes} vs {array_shapes(val_split.caches)}"
        )
    resolved = {
        "profile": cfg.profile,
        "variant": variant,
        "train": dataclasses.asdict(tc),
        "variants": {variant: dataclasses.asdict(vc)},
        "world_size": world,
    }
    inputs = {"train": fingerprints(train_split.caches), "val": fingerprints(val_split.caches)}
    torch.manual_seed(tc.seed)
    model, loss_net = build_model(vc, tc, shapes, targets.shape[1])
    if tc.normalize_features:
        model.set_feature_stats(feature_stats(train_split.store.arrays))
    model.to(device)
    loss_net.to(device)
    learned = LEARNERS[tc.learner][1]
    params = list(model.parameters()) + (list(loss_net.parameters()) if learned else [])
    opt = torch.optim.Adam(
        params, lr=tc.lr, betas=(0.9, 0.999), eps=tc.adam_eps, amsgrad=tc.amsgrad
    )
    val_episodes = sample_episodes(val_split.scenes, tc.val_per_room_type, tc.seed)
    updates = math.ceil(tc.episodes / (tc.num_envs * world))
    eval_every = max(1, round(tc.eval_every / (tc.num_envs * world)))
    state = {"update": 0, "env_steps": 0, "best_success": -1.0, "curves": []}
    timing = {"seconds": 0.0, "curve_seconds": []}
    last = ckdir / "last.pt"
    if last.exists() and not fresh:
        ck = load_checkpoint(last, device, "pass --fresh to start over")
        if dumps(ck["config"]) != dumps(resolved) or ck["shapes"] != shapes:
            raise UserError(f"{last} was made with other settings; pass --fresh to start over")
        if dumps(ck["inputs"]) != dumps(inputs):
            raise UserError(
                f"{last} was trained on other feature caches ({_changed(ck['inputs'], inputs)}); "
                f"pass --fresh to start over on the current ones"
            )
        model.load_state_dict(ck["model"])
        loss_net.load_state_dict(ck["interaction_loss"])
        opt.load_state_dict(ck["optimizer"])
        state = ck["state"]
        timing = _read_timing(out, state)
    if "random_val" not in state:  # once per run, not again on resuming
        state["random_val"] = random_reference(val_split, val_episodes, tc, tc.seed)

    def checkpoint(path: Path) -> None:
        _save(path, {
            "config": resolved, "shapes": shapes, "inputs": inputs, "state": state,
            "targets": targets.cpu(),
            "model": model.state_dict(), "interaction_loss": loss_net.state_dict(),
            "optimizer": opt.state_dict(),
            "provenance": provenance(cfg, stage="train", inputs={"caches": dumps(inputs)}),
        })  # fmt: skip

    def diverged(step, *args):
        """``step(*args)``; a non-finite loss becomes an error that says what is kept."""
        try:
            return step(*args)
        except TrainingDiverged as e:
            kept = (
                f"{last} (update {state['update']}) is the last good checkpoint"
                if last.exists()
                else "no checkpoint was written yet"
            )
            raise TrainingDiverged(
                f"training of {variant} diverged: {e}, at update {state['update']} (pretraining "
                f"step {state.get('pretrain', 0)}); {kept}. Check the feature caches "
                f"(`dvc repro featurize@M`) and lower train.lr, then resume, or pass --fresh"
            ) from None

    bar = tqdm(total=updates, initial=state["update"], disable=not progress or rank > 0,
               desc=f"train {variant}", unit="upd")  # fmt: skip
    if state.setdefault("pretrain", 0) < tc.pretrain_updates:
        t0 = time.perf_counter()
        losses = diverged(pretrain, model, opt, train_split, tc, rank, state["pretrain"], progress)
        state["pretrain"] = tc.pretrain_updates
        timing["seconds"] += time.perf_counter() - t0
        if rank == 0:
            val = validate(model, loss_net, val_split, val_episodes, tc, tc.learner)
            # No training episodes ran in this phase: their reward and success are not
            # measured (null), not zero.
            state["curves"].append({
                "update": 0, "episodes": 0, "env_steps": 0, "train_reward": None,
                "train_success": None, "loss": float(np.mean(losses[-50:])), "phase": "pretrain",
                **{f"val_{k}": v for k, v in val.items()},
            })  # fmt: skip
            timing["curve_seconds"].append(round(timing["seconds"], 2))
            state["best_success"] = val["success"]
            checkpoint(ckdir / "best.pt")
            checkpoint(last)
    start_update, t0, window = state["update"], time.perf_counter(), []
    while state["update"] < updates:
        u = state["update"]
        if stop_after is not None and u - start_update >= stop_after:
            break
        torch.manual_seed(derive_seed(tc.seed, rank, "update", u))
        gen = torch.Generator(device=device).manual_seed(
            derive_seed(tc.seed, rank, "update", u, "episodes")
        )
        imitate = u * tc.num_envs * world < tc.imitation_episodes
        for group in opt.param_groups:
            group["lr"] = (tc.imitation_lr or tc.lr) if imitate else tc.lr
        info = diverged(
            update_step, model, loss_net, opt, tc.learner, train_split, tc, gen, imitate
        )
        window.append(info)
        state["update"] = u + 1
        state["env_steps"] += info["env_steps"] * world
        bar.update(1)
        if state["update"] % eval_every == 0 or state["update"] == updates:
            timing["seconds"] += time.perf_counter() - t0
            t0 = time.perf_counter()
            if rank == 0:
                val = validate(model, loss_net, val_split, val_episodes, tc, tc.learner)
                point = {
                    "update": state["update"],
                    "episodes": state["update"] * tc.num_envs * world,
                    "env_steps": state["env_steps"],
                    "train_reward": float(np.mean([w["reward"] for w in window])),
                    "train_success": float(np.mean([w["success"] for w in window])),
                    "loss": float(np.mean([w["loss"] for w in window])),
                    "phase": "imitation" if imitate else tc.learner,
                    **{f"val_{k}": v for k, v in val.items()},
                }
                state["curves"].append(point)
                timing["curve_seconds"].append(round(timing["seconds"], 2))
                bar.set_postfix(val_success=f"{val['success']:.2f}", loss=f"{point['loss']:.3f}")
                if val["success"] > state["best_success"]:
                    state["best_success"] = val["success"]
                    checkpoint(ckdir / "best.pt")
                checkpoint(last)
                _write_timing(out, state, timing)
            window = []
    bar.close()
    timing["seconds"] += time.perf_counter() - t0
    if rank == 0:
        _write_timing(out, state, timing)
    if rank == 0 and state["update"] == updates:
        write_reports(out, variant, state, resolved)
    return {**state, "seconds": timing["seconds"]}


def _changed(old: dict, new: dict) -> str:
    """The first differing fingerprint between two ``inputs`` records, as ``split/m/key``."""
    for split in sorted(set(old) | set(new)):
        for m in sorted(set(old.get(split, {})) | set(new.get(split, {}))):
            a, b = old.get(split, {}).get(m, {}), new.get(split, {}).get(m, {})
            for k in sorted(set(a) | set(b)):
                if a.get(k) != b.get(k):
                    return f"{split}/{m} {k}: {a.get(k)!r} then, {b.get(k)!r} now"
    return "?"


TIMING = "timing.json"
"""Wall-clock seconds of a training run, beside (not inside) the outputs DVC hashes."""


def _write_timing(out: Path, state: dict, timing: dict) -> None:
    write_text(out / TIMING, json.dumps({**timing, "update": state["update"]}, indent=1))


def _read_timing(out: Path, state: dict) -> dict:
    """The timing of the run being resumed (zeros when it is missing or from another run)."""
    try:
        t = json.loads((out / TIMING).read_text())
        if t.get("update") == state["update"] and len(t["curve_seconds"]) == len(state["curves"]):
            return {"seconds": float(t["seconds"]), "curve_seconds": list(t["curve_seconds"])}
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return {"seconds": 0.0, "curve_seconds": [None] * len(state["curves"])}


def write_reports(out: Path, variant: str, state: dict, resolved: dict) -> None:
    curves, end = state["curves"], state["curves"][-1] if state["curves"] else {}
    _atomic_text(out / "curves.json", json.dumps(curves, indent=1))
    metrics = {
        "variant": variant,
        "trained": True,
        "learner": resolved["train"]["learner"],
        "world_size": resolved["world_size"],
        "updates": state["update"],
        "env_steps": state["env_steps"],
        "best_val_success": state["best_success"],
        "random_val_success": state.get("random_val", {}).get("success"),
        "random_val_spl": state.get("random_val", {}).get("spl"),
        "final": end,
    }
    _atomic_text(out / "metrics.json", json.dumps(metrics, indent=1))
    plot_curves(curves, out / "curves.png", variant, state.get("random_val"))


def _atomic_text(path: Path, text: str) -> None:
    write_text(path, text)


def plot_curves(curves: list[dict], path: Path, title: str, random: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(11, 3))
    x = [c["episodes"] for c in curves]
    for ax, key in zip(axes, ("val_success", "val_spl", "train_reward"), strict=True):
        ax.plot(x, [math.nan if c[key] is None else c[key] for c in curves], marker=".")
        ref = (random or {}).get(key.removeprefix("val_")) if key.startswith("val_") else None
        if ref is not None:
            ax.axhline(ref, color="grey", linestyle="--", label="random agent")
            ax.legend(loc="best", fontsize=7)
        ax.set_title(key)
        ax.set_xlabel("training episodes")
    fig.suptitle(title)
    fig.tight_layout()
    tmp = temporary_path(path, ".png")
    fig.savefig(tmp, dpi=80, metadata={"Software": None})
    plt.close(fig)
    os.replace(tmp, path)
