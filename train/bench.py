"""``python -m pipeline bench train``: env stepping alone, a3c and savn training env steps/s, and
the ratio of a bare model forward + backward to full training on the same batch.

Runs on synthetic caches with the paper's RGB shape (512x7x7) keyed by one tiny-profile scene,
so it needs no featurize output. ``--quick`` for smoke runs.
"""

from __future__ import annotations

import tempfile
import time

import torch

from pipeline.bench import benchmark


def _setup(cfg, learner: str, num_envs: int, hidden: int, device: str, precision="float32"):
    from pipeline.sim.store import get_scene
    from train.config import TrainConfig, VariantConfig
    from train.driver import build_model, load_split, target_table
    from train.synthetic import synthetic_config, write_synthetic_caches

    cfg = synthetic_config(cfg)
    scene = get_scene("FloorPlan401", cfg)
    root = tempfile.mkdtemp(prefix="bench-train-")
    write_synthetic_caches(
        root, "train", [scene], ("rgb",), shapes={"rgb": {"features": (512, 7, 7)}}
    )
    tc = TrainConfig(learner=learner, num_envs=num_envs, hidden_size=hidden, features=root,
                     device=device, precision=precision,
                     adapt=("processors", "target", "action", "fuse", "actor", "critic"))  # fmt: skip
    vc = VariantConfig(inputs=("rgb",))
    split = load_split(cfg, tc, vc, "train", device, [scene])
    split.targets = target_table(device)
    model, loss_net = build_model(vc, tc, {"rgb": {"features": [512, 7, 7]}})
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


def training(tc, split, model, loss_net, updates: int, device) -> dict[str, float]:
    """Full updates (sampling, stepping, gathering, loss, backward, Adam) side by side with the
    bare forward + backward of the model on the same recorded batch."""
    from train.driver import update_step
    from train.learners import LEARNERS, a3c_loss, forward

    params = list(model.parameters()) + list(loss_net.parameters())
    opt = torch.optim.Adam(params, lr=tc.lr, eps=tc.adam_eps, amsgrad=True)
    full = bare = 0.0
    steps = 0
    for u in range(updates + 1):
        gen = torch.Generator(device=device).manual_seed(u)
        _sync(device)
        t = time.perf_counter()
        info = update_step(model, loss_net, opt, tc.learner, split, tc, gen)
        _sync(device)
        dt = time.perf_counter() - t
        # The same episodes again, features gathered and actions fixed beforehand: only the
        # model's forward (with the inner steps for savn) and backward remain.
        gen = torch.Generator(device=device).manual_seed(u)
        split.env.sample(tc.num_envs, tc.max_steps, gen)
        env = split.env
        ro = LEARNERS[tc.learner][0](model, loss_net, env, split.store, split.targets, tc, gen)
        acts = ro.actions
        gen = torch.Generator(device=device).manual_seed(u)
        split.env.sample(tc.num_envs, tc.max_steps, gen)
        states, env2 = [], split.env
        for a in acts:
            states.append(env2.state.clone())
            env2.step(a)
        obs = [split.store.gather(s) for s in states]
        _sync(device)
        t = time.perf_counter()
        bare_loss(model, loss_net, obs, split, tc, acts, ro, forward, a3c_loss)
        _sync(device)
        if u > 0:  # the first update warms up
            full += dt
            bare += time.perf_counter() - t
            steps += info["env_steps"]
    return {"env_steps_per_s": steps / full, "bare_over_full": bare / full}


def bare_loss(model, loss_net, obs, split, tc, acts, ro, forward, a3c_loss) -> None:
    """Forward over recorded observations and actions, the A3C loss, backward."""
    import torch.nn.functional as F

    from train.learners import Rollout, adapted_names, autocast, inner_update

    n = acts.shape[1]
    hx = torch.zeros(n, model.hidden_size, device=acts.device)
    cx, prev = torch.zeros_like(hx), torch.zeros(n, 6, device=acts.device)
    emb = split.targets[split.env.target]
    adapt = tc.learner == "savn"
    params = None
    if adapt:
        chosen = set(adapted_names(model, tc.adapt))
        params = {k: v.unsqueeze(0).expand(n, *v.shape) for k, v in model.named_parameters()
                  if k in chosen}  # fmt: skip
    lp, ent, val, hist = [], [], [], []
    for t, (o, a) in enumerate(zip(obs, acts, strict=True)):
        with autocast(tc, acts.device):
            logits, v, hx, cx = forward(model, params, o, emb, prev, hx, cx)
        logits, v = logits.float(), v.float()
        logp = F.log_softmax(logits, -1)
        prev = logp.exp()
        lp.append(logp.gather(1, a[:, None]).squeeze(1))
        ent.append(-(logp * prev).sum(-1))
        val.append(v)
        if adapt:
            hist = (hist + [torch.cat([hx, prev], -1)])[-tc.inner_every :]
            if (t + 1) % tc.inner_every == 0 and (t + 1) // tc.inner_every <= tc.inner_max:
                running = ro.mask[min(t + 1, len(acts) - 1)].bool()
                if bool(running.any()):
                    params = inner_update(loss_net, params, torch.stack(hist, 1), running,
                                          tc.inner_lr, True)  # fmt: skip
    r = Rollout(torch.stack(lp), torch.stack(ent), torch.stack(val), ro.reward, ro.mask, acts, 0)
    loss, _ = a3c_loss(r, tc)
    loss.backward()


@benchmark("train")
def bench_train(args) -> dict:
    from pipeline.config import load_config

    cfg = load_config(args.profile, args.params)
    device = cfg.section("train").get("device", "cpu")
    threads = cfg.section("train").get("threads", 0)
    if threads:
        torch.set_num_threads(threads)
    quick = getattr(args, "quick", False)
    n_env, updates = (16, 1) if quick else (64, 4)
    tc, split, model, loss_net = _setup(cfg, "a3c", n_env, 512, device)
    out = {
        "device": device,
        "threads": torch.get_num_threads(),
        "num_envs": n_env,
        "hidden_size": 512,
        "env_steps_per_s_stepping": env_steps_per_second(
            split, 4096 if quick else 65536, 20 if quick else 200, device
        ),
    }
    a3c = training(tc, split, model, loss_net, updates, device)
    out["a3c_env_steps_per_s"], out["a3c_bare_over_full"] = a3c.values()
    tc, split, model, loss_net = _setup(cfg, "savn", n_env, 512, device)
    savn = training(tc, split, model, loss_net, updates, device)
    out["savn_env_steps_per_s"], out["savn_bare_over_full"] = savn.values()
    # The same under bfloat16 autocast (train.precision), side by side in this run.
    for learner in ("a3c", "savn"):
        tc, split, model, loss_net = _setup(cfg, learner, n_env, 512, device, "bfloat16")
        r = training(tc, split, model, loss_net, updates, device)
        out[f"{learner}_bf16_env_steps_per_s"] = r["env_steps_per_s"]
        out[f"{learner}_bf16_over_fp32"] = r["env_steps_per_s"] / out[f"{learner}_env_steps_per_s"]
    out["savn_adapted"] = list(tc.adapt)
    return {k: round(v, 3) if isinstance(v, float) else v for k, v in out.items()}
