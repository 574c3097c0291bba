"""The ``train`` and ``variants`` sections of ``params.yaml`` as typed, checked dataclasses."""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator, Mapping
from dataclasses import dataclass

from featurize import registry
from pipeline.config import ConfigError, build, did_you_mean


class InputCache(Mapping):
    """Input a variant may switch on -> the cache it reads (``datasets/features/<split>/<cache>/``),
    from the modality registry (``featurize.registry``): an input is a modality's name or
    ``<modality>_<head>``, and that modality registers its processor. A lookup or ``in`` imports
    only that modality's module; iterating imports them all. The target embedding and the
    previous action are always on (the paper: "aggregated with ... target word embedding")."""

    def __getitem__(self, name: str) -> str:
        if not registry.has_input(name):
            raise KeyError(name)
        return registry.input_cache(name)

    def __iter__(self) -> Iterator[str]:
        return iter(registry.input_names())

    def __len__(self) -> int:
        return len(registry.input_names())


INPUT_CACHE = InputCache()
LEARNERS = ("a3c", "savn")
EXPERTS = ("shortest", "search")


@dataclass(frozen=True)
class TrainConfig:
    """How one variant is trained (SAVN's A3C / meta-learning settings at base level)."""

    learner: str = "savn"
    """``a3c`` (non-adaptive) or ``savn`` (learned interaction loss, inner SGD steps)."""
    variants: tuple[str, ...] = ()
    """Variants this profile trains (empty: every one); only these get DVC stages."""
    seed: int = 0
    """Seed of episode sampling, action sampling and initial weights of a direct
    ``python -m pipeline train`` (``--seed`` overrides it; the DVC stages pass ``seeds``)."""
    seeds: tuple[int, ...] = (0,)
    """Seeds each trained variant is trained with: one DVC stage per (variant, seed), named
    ``train@V`` for seed 0 and ``train@V-seedK`` otherwise (``pipeline.runs.run_name``)."""
    device: str = "cpu"
    """torch device (``cpu``, ``cuda``); with torchrun each rank takes ``cuda:<local rank>``."""
    episodes: int = 6_000_000
    """Training episodes in all processes together (SAVN: 6 million)."""
    num_envs: int = 16
    """Episodes stepped at once per process (one update per batch of episodes)."""
    max_steps: int = 30
    """Step cap of a training episode (SAVN: 30)."""
    lr: float = 1e-4
    """Adam learning rate (SAVN: 1e-4)."""
    adam_eps: float = 1e-3
    """Adam epsilon (SAVN: 1e-3)."""
    amsgrad: bool = True
    """Adam's amsgrad variant (SAVN: on)."""
    gamma: float = 0.99
    """Discount (SAVN: 0.99)."""
    gae_tau: float = 1.0
    """GAE lambda (SAVN: 1.0)."""
    entropy_weight: float = 0.01
    """Entropy bonus weight (SAVN: 0.01)."""
    value_weight: float = 0.5
    """Weight of the value loss (SAVN: 0.5)."""
    grad_clip: float = 100.0
    """Gradient norm clip (SAVN: 100)."""
    inner_lr: float = 1e-4
    """``savn``: SGD step size of the interaction-loss updates (SAVN: 1e-4)."""
    inner_every: int = 6
    """``savn``: steps between interaction-loss updates (SAVN: 6)."""
    inner_max: int = 4
    """``savn``: most interaction-loss updates per episode (SAVN: 4)."""
    adapt: tuple[str, ...] = ()
    """``savn``: name prefixes of the parameters adapted per episode; empty = all (SAVN)."""
    threads: int = 0
    """torch CPU threads (0: torch's default); 1 avoids oversubscription on a shared machine."""
    hidden_size: int = 512
    """LSTMCell hidden size (paper: 512)."""
    dropout: float = 0.25
    """Dropout on the RGB A-tensor (SAVN: 0.25)."""
    eval_every: int = 100_000
    """Training episodes between validation runs (and checkpoints)."""
    val_per_room_type: int = 250
    """Validation episodes per room type (SAVN's protocol on the val scenes)."""
    features: str = "datasets/features"
    """Root of the feature caches (``<root>/<split>/<modality>/``)."""
    target_embedding: str = "glove50"
    """Word vectors of the target classes: ``glove50`` (GloVe 6B 50-d, shipped), the path of
    a JSON table ``{class: vector}`` (e.g. the 300-d GloVe table ``import-savn`` writes), or
    ``auto``: that imported table (``datasets/scenes/savn_glove_300d.json``) when it exists,
    else ``glove50``. The table used is kept in the checkpoint."""
    rollouts: str = "datasets/rollouts"
    """Root of the rollout datasets the caches were made from: each cache must carry their
    fingerprint and the encoder settings ``featurize`` asks for now, or it is refused."""
    missing_features: str = "error"
    """A state without a cached frame: ``error``, or ``zero`` (an all-zero row, small profiles)."""
    pretrain_updates: int = 0
    """Warm start, not in the paper (0: none): this many behaviour-cloning steps on single
    states before any episode: ``pretrain_batch`` random (scene, target, state) of the training
    scenes, labelled with the shortest-path expert's actions (see ``imitation_episodes``), with
    a zero LSTM state; it teaches what to do where from every state, not only visited ones."""
    pretrain_batch: int = 256
    """States per behaviour-cloning step."""
    imitation_episodes: int = 0
    """Warm start, not in the paper (0: none, pure RL as SAVN): the first this many training
    episodes learn by imitation of the shortest-path expert, DAgger-style: the policy's own
    sampled actions are executed and every visited state is labelled with the actions on a
    shortest path to a view of the target (Done where it is in view); the loss is
    -log P(any expert action) plus the value loss. The learner (``a3c``/``savn``) takes over after."""
    expert: str = "shortest"
    """The warm start's expert (``pretrain_updates``, ``imitation_episodes``): ``shortest``, the
    shortest path to a view of the target from the first step; or ``search`` (not in the paper,
    ``train.search``), which acts only on what the episode has shown: it turns and walks to
    views it has not stood at until the target has been in frame, then takes the shortest path."""
    imitation_lr: float = 0.0
    """Adam learning rate during the warm start (0: ``lr``)."""
    precision: str = "float32"
    """``float32`` (SAVN's recipe, the paper profile), or ``bfloat16``, the fast path: matrix
    products and 1x1 convolutions under torch.autocast, the LSTM's fused gate product and its
    weight gradient in bfloat16 (CPUs with AMX or AVX-512 BF16 and GPUs run them several times
    faster; they accumulate in float32); LSTM state, gates' nonlinearities, losses, gradients
    and Adam stay float32. ``python -m pipeline bench train`` and ``bench train-learning``."""
    pretrain_precision: str = "float32"
    """The numeric path of the behaviour-cloning steps (``pretrain_updates``): ``bfloat16`` runs
    them under autocast even when ``precision`` is float32 (their batches of ``pretrain_batch``
    single states are large matrix products, where bfloat16 pays, while the episodes' small
    per-step batches may run faster in float32); with ``precision: bfloat16`` they are
    bfloat16 whatever this says."""
    failed_done_reward: float = -0.01
    """Reward of a training episode's Done taken without the target in view (SAVN: -0.01, the
    step penalty, so that a Done is a free guess at the end of a 30-step episode). A lower one
    is not in the paper: it makes a wrong Done cost something. Validation and evaluation keep
    SAVN's rewards whatever this says."""
    normalize_features: bool = False
    """Standardise every cached feature per channel with the training caches' mean and std (kept
    in the checkpoint). Not in the paper (off at its scale); it speeds learning up at small ones."""

    def __post_init__(self) -> None:
        if self.learner not in LEARNERS:
            raise ConfigError(
                f"train.learner must be one of {list(LEARNERS)}, got {self.learner!r}"
            )
        for name in ("episodes", "num_envs", "max_steps", "inner_every"):
            if getattr(self, name) < 1:
                raise ConfigError(f"train.{name} must be at least 1, got {getattr(self, name)}")
        if self.val_per_room_type < 1:
            raise ConfigError("train.val_per_room_type must be at least 1")
        if self.eval_every < 1 or self.inner_max < 0 or self.hidden_size < 1:
            raise ConfigError("train.eval_every, inner_max and hidden_size out of range")
        if self.pretrain_precision not in ("float32", "bfloat16"):
            raise ConfigError(
                f"train.pretrain_precision must be float32 or bfloat16, got "
                f"{self.pretrain_precision!r}"
            )
        if self.precision not in ("float32", "bfloat16"):
            raise ConfigError(
                f"train.precision must be float32 or bfloat16, got {self.precision!r}"
            )
        if self.pretrain_updates < 0 or self.pretrain_batch < 1:
            raise ConfigError("train.pretrain_updates must be >= 0 and pretrain_batch >= 1")
        if self.imitation_episodes < 0:
            raise ConfigError(
                f"train.imitation_episodes must be >= 0, got {self.imitation_episodes}"
            )
        if self.expert not in EXPERTS:
            raise ConfigError(f"train.expert must be one of {list(EXPERTS)}, got {self.expert!r}")
        if self.missing_features not in ("error", "zero"):
            raise ConfigError("train.missing_features must be `error` or `zero`")
        if not (
            self.lr > 0 and self.adam_eps > 0 and self.inner_lr >= 0 and self.imitation_lr >= 0
        ):
            raise ConfigError("train.lr and adam_eps must be > 0, inner_lr >= 0")
        if not self.failed_done_reward <= 0:
            raise ConfigError(
                f"train.failed_done_reward must be <= 0, got {self.failed_done_reward}"
            )
        if not (0 < self.gamma <= 1 and 0 <= self.gae_tau <= 1 and 0 <= self.dropout < 1):
            raise ConfigError("train.gamma, gae_tau or dropout out of range")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise ConfigError(
                f"train.seeds must be distinct non-negative integers, at least one: {list(self.seeds)}"
            )


@dataclass(frozen=True)
class VariantConfig:
    """One row of the paper's Table II: which inputs are aggregated."""

    inputs: tuple[str, ...] = ("rgb",)
    """Visual inputs (keys of ``INPUT_CACHE``); target and previous action are always on."""
    description: str = ""
    """The Table II row this variant reproduces."""
    learner: str | None = None
    """The learner of this row in place of ``train.learner`` (a row trained both ways, e.g.
    ``baseline`` with a3c beside ``baseline_savn`` with savn on the same budget)."""
    input_dropout: dict[str, float] = dataclasses.field(default_factory=dict, hash=False)
    """Modality dropout, not in the paper: input name -> the probability that a training
    episode (and a behaviour-cloning state) runs with that input's A-tensor zeroed throughout.
    The draw is per episode, so the LSTM learns to act on what the other inputs show; validation
    and evaluation see every input. Empty: none."""

    def record(self) -> dict:
        """The settings a run records (checkpoints, metrics): modality dropout only when on, so
        that a row without it records what it always has."""
        out = dataclasses.asdict(self)
        if not out["input_dropout"]:
            del out["input_dropout"]
        return out

    def __post_init__(self) -> None:
        if self.learner is not None and self.learner not in LEARNERS:
            raise ConfigError(
                f"variant learner must be one of {list(LEARNERS)} (or absent), got {self.learner!r}"
            )
        if not self.inputs:
            raise ConfigError("variant inputs are empty; name at least one")
        bad = [i for i in self.inputs if i not in INPUT_CACHE]
        if bad:
            valid = list(INPUT_CACHE)
            raise ConfigError(
                f"variant inputs {bad} unknown{did_you_mean(bad[0], valid)}; valid: {valid}"
            )
        if len(set(self.inputs)) != len(self.inputs):
            raise ConfigError(f"variant inputs repeat: {list(self.inputs)}")
        if not isinstance(self.input_dropout, Mapping):
            raise ConfigError(
                f"variant input_dropout must map inputs to probabilities, e.g. {{rgb: 0.5}}; "
                f"got {self.input_dropout!r}"
            )
        for name, p in self.input_dropout.items():
            if name not in self.inputs:
                raise ConfigError(
                    f"variant input_dropout names {name!r}, which is not one of its inputs "
                    f"{list(self.inputs)}"
                )
            if isinstance(p, bool) or not isinstance(p, int | float) or not 0 <= p < 1:
                raise ConfigError(
                    f"variant input_dropout.{name} must be a probability in [0, 1), got {p!r}"
                )

    @property
    def caches(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(INPUT_CACHE[i] for i in self.inputs))


def train_config(cfg, variant: VariantConfig | None = None) -> TrainConfig:
    """``train:`` of ``cfg``, with ``variant``'s learner in place of ``train.learner``."""
    tc = build(TrainConfig, cfg.section("train"), "train")
    if variant is not None and variant.learner is not None:
        tc = dataclasses.replace(tc, learner=variant.learner)
    return tc


def variant_config(cfg, name: str) -> VariantConfig:
    variants = cfg.section("variants")
    if name not in variants:
        raise ConfigError(f"unknown variant {name!r}; valid: {sorted(variants)}")
    return build(VariantConfig, variants[name], f"variants.{name}")
