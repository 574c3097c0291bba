"""The training driver: a loop of phases, each validated and checkpointed the same way.

    pretrain        behaviour cloning on single states       (train.pretrain_updates)
    imitation       DAgger on the policy's own episodes        (train.imitation_episodes)
    a3c / savn      the configured learner                     (until train.episodes)

Every ``eval_every`` episodes (and at the end of pretraining and of training) the model is
validated on the seeded validation episodes (``train.policy.run_episodes``, the evaluation's
own path), a curve point is added, ``best.pt`` is written when the validation success is the
best so far (SAVN keeps the best checkpoint) and ``last.pt`` always.

Every update ``u`` seeds its own generators from (seed, rank, u) through
``pipeline.seeds.derive_seed``, so two runs of one config give the same checkpoints bit for bit
and a run resumed from a checkpoint continues exactly as if it had not stopped (CPU). A
non-finite loss stops training before the step; ``last.pt`` stays the last good. Wall-clock
figures go to ``timing.json`` beside the outputs, never into the checkpoints, curves or metrics
that DVC hashes (same inputs, same bytes).
"""

from __future__ import annotations

import dataclasses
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
from pipeline.errors import UserError
from pipeline.hardware import warn_slow_bfloat16
from pipeline.outputs import clean_stale_temporaries, output_lock
from pipeline.provenance import provenance
from pipeline.runs import run_name
from pipeline.seeds import derive_seed
from pipeline.sim.episodes import sample_episodes
from train.checkpoint import check_resumable, load_checkpoint, save_checkpoint
from train.config import TrainConfig, train_config, variant_config
from train.curves import curve_point, read_timing, write_reports, write_timing
from train.features import array_shapes, fingerprints
from train.learners import (
    LEARNERS,
    a3c_loss,
    expert_nll,
    imitation_loss,
    rollout,
    sample_from,
)
from train.model import KEEP, feature_stats
from train.policy import (
    Policy,
    Split,
    build_model,
    load_split,
    reset_to,
    run_episodes,
    target_table,
)
from train.search import SearchExpert, SearchTables

__all__ = ["TrainingDiverged", "train"]

RUN_LISTS = ("variants", "seeds")
"""``train`` keys naming the other runs of a profile: not part of one run's record."""


class TrainingDiverged(UserError):
    """The loss became NaN or infinite; no step was taken with it."""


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
    bf16 = "bfloat16" in (tc.precision, tc.pretrain_precision)
    obs = split.store.gather(env.state, torch.bfloat16 if bf16 else torch.float32)
    keep = model.draw_keep(n, env.device, torch.float32)  # modality dropout, per state
    if keep is not None:
        obs[KEEP] = keep
    hx = torch.zeros(n, model.hidden_size, device=env.device)
    prev = torch.zeros(n, label.shape[1], device=env.device)
    with torch.autocast(env.device.type, torch.bfloat16, enabled=bf16):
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


def random_reference(split: Split, episodes, seed: int = 0, repeats: int = 8) -> dict:
    """A uniformly random agent (Done included) on the validation episodes, with the same caps,
    averaged over ``repeats`` seeds: the bar the learning goal is measured against."""
    success = spl = 0.0
    for r in range(repeats):
        env = reset_to(split.env, episodes)
        gen = torch.Generator(device=env.device).manual_seed(seed + r)
        while not bool(env.done.all()):
            env.step(torch.randint(0, 6, (len(episodes),), generator=gen, device=env.device))
        success += float(env.success.float().mean()) / repeats
        spl += float(env.spl().mean()) / repeats
    return {"success": success, "spl": spl}


def update_step(
    model, loss_net, opt, learner, split: Split, tc, gen, imitate: bool = False
) -> dict[str, float]:
    """One update: N episodes, the A3C loss (through the inner steps for savn), Adam step.
    ``imitate``: the warm start's update instead (no adaptation, expert labels, imitation_loss)."""
    split.env.sample(tc.num_envs, tc.max_steps, gen)
    if imitate:
        ro = rollout(
            model, split.env, split.store, split.targets, tc, sample_from(gen), expert=True
        )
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


@dataclass
class Run:
    """One training run: its data, the policy being trained, the optimizer and the loop state
    (``state`` goes into every checkpoint; ``timing`` into timing.json)."""

    cfg: object
    out: Path
    rank: int
    world: int
    train: Split
    val: Split
    val_episodes: list
    policy: Policy
    opt: torch.optim.Optimizer
    resolved: dict
    state: dict
    timing: dict

    @property
    def tc(self) -> TrainConfig:
        return self.policy.train

    @property
    def last(self) -> Path:
        return self.out / "checkpoints" / "last.pt"

    def save(self, path: Path) -> None:
        p = self.policy
        save_checkpoint(path, {
            "config": self.resolved, "shapes": p.shapes, "inputs": p.inputs, "state": self.state,
            "targets": p.targets.cpu(),
            "model": p.model.state_dict(), "interaction_loss": p.interaction_loss.state_dict(),
            "optimizer": self.opt.state_dict(),
            "provenance": provenance(self.cfg, stage=f"train@{self.resolved['run']}",
                                     inputs={"caches": dumps(p.inputs)}),
        })  # fmt: skip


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
    vc = variant_config(cfg, variant)
    tc = train_config(cfg, vc)
    rank, _ = _world()
    out = Path(out)
    if rank > 0:
        return _train(start_run(cfg, tc, vc, variant, out, fresh, scenes), stop_after, progress)
    with output_lock(out, f"train {variant}"):
        clean_stale_temporaries(out / "checkpoints" / "last.pt")
        clean_stale_temporaries(out / "checkpoints" / "best.pt")
        return _train(start_run(cfg, tc, vc, variant, out, fresh, scenes), stop_after, progress)


def start_run(cfg, tc, vc, variant, out, fresh, scenes) -> Run:
    """Load the splits, build the model and optimizer, and resume from ``last.pt`` unless
    ``fresh`` (refusing one made with other settings or caches)."""
    rank, world = _world()
    device = torch.device(tc.device)
    if device.type == "cuda" and world > 1:
        device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0)))
    if tc.threads:
        torch.set_num_threads(tc.threads)
    if rank == 0:
        bf16 = ["train.precision"] if tc.precision == "bfloat16" else []
        if tc.pretrain_precision == "bfloat16" and tc.pretrain_updates and not bf16:
            bf16.append("train.pretrain_precision")
        warn_slow_bfloat16(bf16, device)
    (out / "checkpoints").mkdir(parents=True, exist_ok=True)
    train_split = load_split(cfg, tc, vc, "train", device, (scenes or {}).get("train"))
    train_split.env.failed_done_reward = tc.failed_done_reward
    val_split = load_split(cfg, tc, vc, "val", device, (scenes or {}).get("val"), appearance=0)
    targets = target_table(device, tc.target_embedding)
    train_split.targets = val_split.targets = targets
    shapes = array_shapes(train_split.caches)
    if shapes != array_shapes(val_split.caches):
        raise UserError(
            f"train and val caches differ in shape: {shapes} vs {array_shapes(val_split.caches)}"
        )
    # What made this run, not which other runs the profile has (the lists of variants and
    # seeds it trains) nor the profile's name, so that adding a run, or composing the same
    # settings under another name, leaves this one's bytes alone.
    train_settings = {k: v for k, v in dataclasses.asdict(tc).items() if k not in RUN_LISTS}
    resolved = {
        "variant": variant,
        "run": run_name(variant, tc.seed),
        "train": train_settings,
        "variants": {variant: vc.record()},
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
    state = {"update": 0, "env_steps": 0, "best_success": -1.0, "curves": []}
    timing = {"seconds": 0.0, "curve_seconds": []}
    last = out / "checkpoints" / "last.pt"
    if last.exists() and not fresh:
        ck = load_checkpoint(last, device, "pass --fresh to start over")
        check_resumable(ck, last, resolved, shapes, inputs)
        model.load_state_dict(ck["model"])
        loss_net.load_state_dict(ck["interaction_loss"])
        opt.load_state_dict(ck["optimizer"])
        state = ck["state"]
        timing = read_timing(out, state)
    if "random_val" not in state:  # once per run, not again on resuming
        state["random_val"] = random_reference(val_split, val_episodes, tc.seed)
    state.setdefault("pretrain", 0)
    warm = state["pretrain"] < tc.pretrain_updates or imitating(state["update"], tc, world)
    if tc.expert == "search" and warm:  # a resumed run past the warm start needs no tables
        tables = SearchTables.from_scenes(train_split.scenes, cfg.render, cfg.visibility)
        train_split.env.use_search(SearchExpert(tables.to(device)))
    policy = Policy(model, loss_net, tc, vc, variant, shapes, inputs, targets)
    return Run(cfg, out, rank, world, train_split, val_split, val_episodes, policy, opt,
               resolved, state, timing)  # fmt: skip


def imitating(update: int, tc, world: int) -> bool:
    """Whether update ``update`` (counted from 0, over ``world`` processes) is one of the warm
    start's DAgger updates: its episodes come before ``tc.imitation_episodes``."""
    return update * tc.num_envs * world < tc.imitation_episodes


def _train(run: Run, stop_after: int | None, progress: bool) -> dict:
    """The loop: pretraining, then updates (imitation, then the learner), each validated and
    checkpointed by ``validate_and_checkpoint``."""
    tc, state, timing, world = run.tc, run.state, run.timing, run.world
    model, loss_net = run.policy.model, run.policy.interaction_loss
    updates = math.ceil(tc.episodes / (tc.num_envs * world))
    eval_every = max(1, round(tc.eval_every / (tc.num_envs * world)))
    bar = tqdm(total=updates, initial=state["update"], disable=not progress or run.rank > 0,
               desc=f"train {run.policy.variant_name}", unit="upd")  # fmt: skip
    t0 = time.perf_counter()
    if state["pretrain"] < tc.pretrain_updates:
        losses = guarded(run, pretrain, model, run.opt, run.train, tc, run.rank,
                         state["pretrain"], progress)  # fmt: skip
        state["pretrain"] = tc.pretrain_updates
        run.train.store.drop_converted()  # the bfloat16 copy the cloning steps read
        t0 = validate_and_checkpoint(run, t0, "pretrain", losses[-50:], [], bar)
    start_update, window = state["update"], []
    while state["update"] < updates:
        u = state["update"]
        if stop_after is not None and u - start_update >= stop_after:
            break
        torch.manual_seed(derive_seed(tc.seed, run.rank, "update", u))
        gen = torch.Generator(device=run.train.env.device).manual_seed(
            derive_seed(tc.seed, run.rank, "update", u, "episodes")
        )
        imitate = imitating(u, tc, world)
        if not imitate and run.train.env.searcher is not None:
            run.train.env.use_search(None)  # the learner's episodes keep no expert memory
        for group in run.opt.param_groups:
            group["lr"] = (tc.imitation_lr or tc.lr) if imitate else tc.lr
        info = guarded(run, update_step, model, loss_net, run.opt, tc.learner, run.train, tc,
                       gen, imitate)  # fmt: skip
        window.append(info)
        state["update"] = u + 1
        state["env_steps"] += info["env_steps"] * world
        bar.update(1)
        if state["update"] % eval_every == 0 or state["update"] == updates:
            phase = "imitation" if imitate else tc.learner
            t0 = validate_and_checkpoint(run, t0, phase, [w["loss"] for w in window], window, bar)
            window = []
    bar.close()
    timing["seconds"] += time.perf_counter() - t0
    if run.rank == 0:
        write_timing(run.out, state, timing)
        if state["update"] == updates:
            write_reports(run.out, run.policy.variant_name, state, run.resolved)
    return {**state, "seconds": timing["seconds"]}


def validate_and_checkpoint(run: Run, t0: float, phase: str, losses, window, bar) -> float:
    """The end of a training interval (on rank 0): validate, add the curve point, write
    ``best.pt`` when the validation success is the best so far and ``last.pt``. Returns the
    clock of the next interval (validation counts towards it)."""
    state, timing = run.state, run.timing
    timing["seconds"] += time.perf_counter() - t0
    t0 = time.perf_counter()
    if run.rank > 0:
        return t0
    val = run_episodes(run.policy, run.val, run.val_episodes, seed=run.tc.seed).summary()
    episodes = state["update"] * run.tc.num_envs * run.world
    point = curve_point(state, episodes, phase, losses, window, val)
    state["curves"].append(point)
    timing["curve_seconds"].append(round(timing["seconds"], 2))
    bar.set_postfix(val_success=f"{val['success']:.2f}", loss=f"{point['loss']:.3f}")
    if val["success"] > state["best_success"]:
        state["best_success"] = val["success"]
        run.save(run.out / "checkpoints" / "best.pt")
    run.save(run.last)
    write_timing(run.out, state, timing)
    return t0


def guarded(run: Run, step, *args):
    """``step(*args)``; a non-finite loss becomes an error that says what is kept."""
    try:
        return step(*args)
    except TrainingDiverged as e:
        state = run.state
        kept = (
            f"{run.last} (update {state['update']}) is the last good checkpoint"
            if run.last.exists()
            else "no checkpoint was written yet"
        )
        raise TrainingDiverged(
            f"training of {run.policy.variant_name} diverged: {e}, at update {state['update']} "
            f"(pretraining step {state.get('pretrain', 0)}); {kept}. Check the feature caches "
            f"(`dvc repro featurize@M`) and lower train.lr, then resume, or pass --fresh"
        ) from None
