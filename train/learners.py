"""Learners: one batched episode rollout and its loss, per learner (registry keyed by name).

Both learners run N whole episodes at once (SAVN's A3C rollouts of 50 steps are longer than
its 30-step training episodes, so each update is one episode per worker there too):

- ``a3c``: the non-adaptive baseline. Loss = policy + 0.5 * value with GAE (gamma 0.99,
  tau 1.0) and an entropy bonus of 0.01, summed over the episode's steps, averaged over the
  N episodes (SAVN applies one worker's episode loss per step; averaging is the batched twin).
- ``savn``: every ``inner_every`` steps, while an episode runs and has made fewer than
  ``inner_max`` updates, its weights take one SGD step on the learned interaction loss
  (``create_graph=True``); the A3C loss of the whole trajectory, computed with the weights in
  use at each step, is then differentiated through those steps to the initial weights theta
  and to the loss's own weights phi (paper eq. (5)). Each episode has its own adapted weights
  (``EpisodeWeights``), used through ``torch.func.functional_call`` under ``vmap``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from functools import partial

import torch
import torch.nn.functional as F
from torch.func import functional_call, vmap

from pipeline.constants import NUM_ACTIONS
from train.model import KEEP, TimeBatchedGates


@dataclass
class Rollout:
    """(T, N) per-step tensors of one batch of episodes; ``mask`` is 1 while an episode ran."""

    log_prob: torch.Tensor
    entropy: torch.Tensor
    value: torch.Tensor
    reward: torch.Tensor
    mask: torch.Tensor
    actions: torch.Tensor
    env_steps: int
    imitation: torch.Tensor | None = None
    """(T, N) -log P(any expert action) per step (rollouts with ``expert=True``; 0 where the
    target cannot be reached, so there is no expert action)."""
    step_seconds: list[float] | None = None
    """Wall time of each step (gather, forward, action, env step, inner update), measured on
    its own: with one episode in the batch, the policy's real per-decision latency."""


def autocast(cfg, device: torch.device):
    """``train.precision``'s autocast context for the model's forward pass (off for float32)."""
    return torch.autocast(device.type, torch.bfloat16, enabled=cfg.precision == "bfloat16")


def expert_nll(log_probs: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """-log P(any expert action) per row of (N, 6) log-probabilities and (N, 6) bool labels
    (``NavEnv.expert``); 0 where a row has no expert action."""
    nll = -torch.logsumexp(log_probs.masked_fill(~label, -1e9), -1)
    return torch.where(label.any(-1), nll, torch.zeros_like(nll))


def forward(model, params, obs, emb, prev, hx, cx):
    """Shared weights (``params`` None) run batched; per-episode weights ``params`` (rows, ...)
    run under vmap, with the parameters that are not adapted shared (``in_dims`` None).
    An LSTM that is not adapted runs outside vmap, batched like a3c's (its weights are the
    same for every episode; ``TimeBatchedGates`` then applies), and so do the heads."""
    if params is None:
        return model(obs, emb, prev, hx, cx)
    shared = {k: v for k, v in model.named_parameters() if k not in params}
    if any(k.startswith("lstm.") for k in params):

        def one(p, s, o, e, a, h, c):
            return functional_call(model, {**s, **p}, (o, e, a, h, c))

        dims = (0, None, 0, 0, 0, 0, 0)
        run = vmap(one, in_dims=dims, randomness="different")
        return run(params, shared, obs, emb, prev, hx, cx)

    def embed(p, s, o, e, a):
        return functional_call(model, {**s, **p}, (o, e, a))

    x = vmap(embed, in_dims=(0, None, 0, 0, 0), randomness="different")(
        params, shared, obs, emb, prev
    )
    hx, cx = model.lstm(x, hx, cx)
    logits = _head(params, shared, "actor", hx)
    return logits, _head(params, shared, "critic", hx).squeeze(-1), hx, cx


def _head(params, shared, name: str, h: torch.Tensor) -> torch.Tensor:
    """A Linear head with shared (out, in) or per-episode (N, out, in) weights."""
    w = params.get(f"{name}.weight", shared.get(f"{name}.weight"))
    b = params.get(f"{name}.bias", shared.get(f"{name}.bias"))
    if w.dim() == 2:
        return F.linear(h, w, b)
    return torch.baddbmm(b.unsqueeze(-1), w, h.unsqueeze(-1)).squeeze(-1)


def adapted_names(model, prefixes: tuple[str, ...]) -> list[str]:
    """Parameters the inner loop adapts: all (SAVN) when ``prefixes`` is empty."""
    names = [k for k, _ in model.named_parameters()]
    return [k for k in names if not prefixes or k.startswith(tuple(prefixes))]


class EpisodeWeights:
    """savn's per-episode weights over one batch of ``n`` episodes.

    Until the first inner step every episode runs theta, and each step's rows get views of it
    (``expand``), whose gradient is one sum. An inner step gives a (len(held), ...) tensor per
    weight for the episodes still running (``held``: their ids, ascending), so finished
    episodes cost nothing afterwards. The weights a step runs are fresh views, recorded until
    the next inner step: its gradient is taken with respect to them and summed per episode,
    which is the gradient with respect to the weights each episode used (paper eq. (5))
    with a gradient the size of the running episodes' weights at each step."""

    def __init__(self, theta: dict[str, torch.Tensor], n: int):
        self.theta, self.n = theta, n
        self.held: torch.Tensor | None = None
        self.params: dict[str, torch.Tensor] | None = None
        self.views: list[tuple[torch.Tensor, dict[str, torch.Tensor]]] = []
        self.adapting = True
        """False once no episode has an inner step left: views are then no longer kept (at
        test time they would hold every step's weights for the rest of the episodes)."""

    def names(self) -> list[str]:
        return list(self.theta)

    def _rows_of(self, rows: torch.Tensor) -> dict[str, torch.Tensor]:
        # ``rows`` are always among ``held``: an episode done at an inner step never runs again.
        if self.params is None:
            return {k: w.unsqueeze(0).expand(len(rows), *w.shape) for k, w in self.theta.items()}
        if len(rows) == len(self.held):
            return {k: w.view_as(w) for k, w in self.params.items()}
        at = torch.searchsorted(self.held, rows)
        return {k: w.index_select(0, at) for k, w in self.params.items()}

    def of(self, rows: torch.Tensor) -> dict[str, torch.Tensor]:
        """The (len(rows), ...) weights of episodes ``rows`` (ascending ids) for one step."""
        views = self._rows_of(rows)
        if self.adapting:
            self.views.append((rows, views))
        return views

    def stop_adapting(self) -> None:
        self.adapting, self.views = False, []

    def inner_step(self, loss_net, history, running, alive, lr: float, create_graph: bool):
        """One SGD step of each ``running`` episode on the learned interaction loss of its last
        steps; ``history`` (n, steps, H + 6), ``running`` and ``alive`` (n,) bool. The loss's
        weights phi are not adapted (SAVN). Afterwards the weights are held for ``alive``."""
        loss = (loss_net(history) * running).sum()
        names = self.names()
        inputs = [v[k] for _, v in self.views for k in names]
        grads = torch.autograd.grad(loss, inputs, create_graph=create_graph, allow_unused=True)
        if all(g is None for g in grads):
            raise RuntimeError("the interaction loss does not depend on the adapted weights")
        keep = alive.nonzero().squeeze(1)
        slot = torch.full((self.n,), -1, dtype=torch.long, device=keep.device)
        slot[keep] = torch.arange(len(keep), device=keep.device)
        base = self._rows_of(keep)
        step = running[keep].to(loss.dtype)
        grads, new = list(grads), {}
        for j, k in enumerate(names):
            w, total = base[k], None
            for i, (rows, _) in enumerate(self.views):
                g, grads[i * len(names) + j] = grads[i * len(names) + j], None  # freed as added
                if g is None:
                    continue
                s = slot[rows]
                mine = s >= 0
                if not mine.all():
                    s, g = s[mine], g[mine]
                total = (torch.zeros_like(w) if total is None else total).index_add(0, s, g)
            if total is not None:
                w = w - lr * step.view(-1, *[1] * (w.dim() - 1)) * total
            if not create_graph:  # test time: a fresh leaf for the next inner step
                w = w.detach().requires_grad_()
            new[k] = w
        self.params, self.held, self.views = new, keep, []


ActionRule = Callable[[torch.Tensor, int], torch.Tensor]
"""How a rollout picks the (N,) actions from the (N, 6) probabilities at step ``t``."""


def sample_from(generator: torch.Generator) -> ActionRule:
    """Actions sampled from the policy (SAVN samples in evaluation too)."""
    return lambda probs, t: torch.multinomial(
        probs.detach().float(), 1, generator=generator
    ).squeeze(1)


def argmax_action(probs: torch.Tensor, t: int) -> torch.Tensor:
    """The policy's most likely action."""
    return probs.argmax(-1)


def forced(actions: torch.Tensor) -> ActionRule:
    """The given (T, N) actions, whatever the policy says (tests)."""
    return lambda probs, t: actions[t]


@dataclass(frozen=True)
class InnerLoop:
    """savn's per-episode adaptation on the learned interaction loss ``loss_net``. In training
    (``create_graph``) the outer gradient goes through the inner steps; at test time each
    inner step's weights are fresh leaves and the graph is cut once per window."""

    loss_net: torch.nn.Module
    create_graph: bool = True


def rollout(
    model,
    env,
    store,
    target_table: torch.Tensor,
    cfg,
    act: ActionRule,
    inner: InnerLoop | None = None,
    expert: bool = False,
) -> Rollout:
    """Run the episodes ``env`` was reset to until all are done, picking actions by ``act``;
    ``inner`` adapts each episode's weights as it goes (savn); ``expert`` also records the
    expert's -log-likelihood at every state visited (DAgger's labels)."""
    n, dev = len(env.state), env.device
    dtype = next(model.parameters()).dtype
    hx = torch.zeros(n, model.hidden_size, device=dev, dtype=dtype)
    cx = torch.zeros_like(hx)
    prev = torch.zeros(n, NUM_ACTIONS, device=dev, dtype=dtype)  # SAVN: no previous action
    emb = target_table[env.target].to(dtype)
    keep = model.draw_keep(n, dev, dtype)  # modality dropout, one draw per episode
    # The cached features go to the network in the dtype its first products run in.
    features = torch.bfloat16 if cfg.precision == "bfloat16" else dtype
    weights, adapt = None, inner is not None
    create_graph = inner is None or inner.create_graph
    if adapt:
        chosen = set(adapted_names(model, cfg.adapt))
        weights = EpisodeWeights({k: v for k, v in model.named_parameters() if k in chosen}, n)
    # Training rollouts of shared LSTM weights take the gates' weight gradient once per batch
    # (``TimeBatchedGates``); test-time adaptation (no outer gradient) keeps the plain cell.
    shared_lstm = weights is None or not any(k.startswith("lstm.") for k in weights.names())
    batched = torch.is_grad_enabled() and create_graph and shared_lstm
    updates, history = torch.zeros(n, dtype=torch.long, device=dev), []
    keys = ("log_prob", "entropy", "value", "reward", "mask", "actions")
    rec = {k: [] for k in keys + (("imitation",) if expert else ())}
    t, env_steps, step_seconds = 0, 0, []
    with time_batched_gates(model, cfg, dtype, batched):
        while not bool(env.done.all()):
            t0 = time.perf_counter()
            active = ~env.done
            # Only the episodes still running go through the network: a finished one's
            # outputs are masked out of every loss, so its rows would be work for nothing
            # (with SAVN's 30-step cap most rows of the last steps are finished episodes).
            rows = active.nonzero().squeeze(1)
            every = len(rows) == n
            pick = partial(_take, rows=None if every else rows)
            obs = store.gather(pick(env.state), features)
            if keep is not None:
                obs[KEEP] = {k: pick(v) for k, v in keep.items()}
            mine = None if weights is None else weights.of(rows)
            with autocast(cfg, dev):
                logits, value, h, c = forward(model, mine, obs, pick(emb), pick(prev),
                                              pick(hx), pick(cx))  # fmt: skip
            logits, value = logits.to(dtype), value.to(dtype)
            if every:
                hx, cx = h, c
            else:
                logits = logits.new_zeros(n, logits.shape[1]).index_copy(0, rows, logits)
                value = value.new_zeros(n).index_copy(0, rows, value)
                hx, cx = hx.index_copy(0, rows, h.to(dtype)), cx.index_copy(0, rows, c.to(dtype))
            log_probs = F.log_softmax(logits, -1)
            probs = log_probs.exp()
            a = act(probs, t)
            if expert:  # labels of the state the action is taken in, before the step
                rec["imitation"].append(expert_nll(log_probs, env.expert()))
            reward, done = env.step(a)
            rec["log_prob"].append(log_probs.gather(1, a[:, None]).squeeze(1))
            rec["entropy"].append(-(log_probs * probs).sum(-1))
            rec["value"].append(value)
            rec["reward"].append(reward.to(dtype))
            rec["mask"].append(active.to(dtype))
            rec["actions"].append(a)
            env_steps += int(active.sum())
            # The previous action's probabilities feed the next step (SAVN, not detached).
            prev = probs
            t += 1
            if adapt:
                history.append(torch.cat([hx, probs], -1))
                history = history[-cfg.inner_every :]
                running = ~done & (updates < cfg.inner_max)
                if t % cfg.inner_every == 0 and bool(running.any()):
                    with torch.enable_grad():
                        weights.inner_step(inner.loss_net, torch.stack(history, 1), running,
                                           ~done, cfg.inner_lr, create_graph)  # fmt: skip
                    updates += running
                    running = ~done & (updates < cfg.inner_max)
                if weights.adapting and not bool(running.any()):
                    weights.stop_adapting()
                if not create_graph and t % cfg.inner_every == 0:
                    # Test-time adaptation needs no outer gradient: cut the graph once per window,
                    # so it spans just the steps the learned loss sees.
                    hx, cx, prev = hx.detach(), cx.detach(), prev.detach()
            if dev.type == "cuda":
                torch.cuda.synchronize(dev)
            step_seconds.append(time.perf_counter() - t0)
    out = {k: torch.stack(v) for k, v in rec.items()}
    return Rollout(**out, env_steps=env_steps, step_seconds=step_seconds)


def _take(x: torch.Tensor, rows: torch.Tensor | None) -> torch.Tensor:
    return x if rows is None else x.index_select(0, rows)


@contextmanager
def time_batched_gates(model, cfg, dtype: torch.dtype, enabled: bool):
    """``model.lstm.time_batched`` for the episodes run inside (bfloat16 products under
    ``train.precision: bfloat16``)."""
    if enabled:
        fast = torch.bfloat16 if cfg.precision == "bfloat16" else dtype
        model.lstm.time_batched = TimeBatchedGates(model.lstm, fast)
    try:
        yield
    finally:
        model.lstm.time_batched = None


def a3c_loss(ro: Rollout, cfg) -> tuple[torch.Tensor, dict[str, float]]:
    """SAVN's A3C loss with GAE; an episode cut at its step cap bootstraps from 0 (SAVN marks
    it done). Summed over time, averaged over episodes."""
    T, N = ro.reward.shape
    R = torch.zeros(N, dtype=ro.value.dtype, device=ro.value.device)
    gae = torch.zeros_like(R)
    next_value = torch.zeros_like(R)
    policy_loss = value_loss = 0.0
    for t in reversed(range(T)):
        m = ro.mask[t]
        R = (ro.reward[t] + cfg.gamma * R) * m
        v = ro.value[t]
        value_loss = value_loss + 0.5 * ((R - v) ** 2 * m).sum()
        delta = (ro.reward[t] + cfg.gamma * next_value - v.detach()) * m
        gae = (delta + cfg.gamma * cfg.gae_tau * gae) * m
        policy_loss = (
            policy_loss - ((ro.log_prob[t] * gae + cfg.entropy_weight * ro.entropy[t]) * m).sum()
        )
        next_value = v.detach() * m
    loss = (policy_loss + cfg.value_weight * value_loss) / N
    info = {
        "policy_loss": float(policy_loss.detach()) / N,
        "value_loss": float(value_loss.detach()) / N,
    }
    return loss, info


def imitation_loss(ro: Rollout, cfg) -> tuple[torch.Tensor, dict[str, float]]:
    """The warm start's loss (``train.imitation_episodes``): the expert actions' negative log
    likelihood at every visited state plus the critic's value loss on the returns of the actions
    taken (so the critic is ready when RL takes over). Summed over time, averaged over episodes."""
    T, N = ro.reward.shape
    R = torch.zeros(N, dtype=ro.value.dtype, device=ro.value.device)
    value_loss = 0.0
    for t in reversed(range(T)):
        m = ro.mask[t]
        R = (ro.reward[t] + cfg.gamma * R) * m
        value_loss = value_loss + 0.5 * ((R - ro.value[t]) ** 2 * m).sum()
    nll = (ro.imitation * ro.mask).sum()
    loss = (nll + cfg.value_weight * value_loss) / N
    return loss, {
        "imitation_loss": float(nll.detach()) / N,
        "value_loss": float(value_loss.detach()) / N,
    }


def a3c_episodes(model, loss_net, env, store, targets, cfg, gen) -> Rollout:
    """A training batch of the non-adaptive learner: sampled actions, shared weights."""
    return rollout(model, env, store, targets, cfg, sample_from(gen))


def savn_episodes(model, loss_net, env, store, targets, cfg, gen) -> Rollout:
    """A training batch of savn: sampled actions, each episode adapting with ``loss_net``."""
    return rollout(model, env, store, targets, cfg, sample_from(gen), InnerLoop(loss_net))


# name -> (run a batch of episodes, uses the learned interaction loss)
LEARNERS: dict[str, tuple[Callable[..., Rollout], bool]] = {
    "a3c": (a3c_episodes, False),
    "savn": (savn_episodes, True),
}
