"""Featurize across processes: two ranks (torch.distributed, gloo, as ``torchrun`` starts them)
make disjoint shards, and the joined cache is the same bytes as one process's.

Data: the recorded LeRobot split of ``test_featurize`` (``rollout_env``: one 12-frame random
episode at 32x32, shards of 4 rows), featurized by the rgb encoder (ResNet-18, random weights)."""

from __future__ import annotations

import json
from pathlib import Path

import test_featurize as base
import torch.distributed as dist
import torch.multiprocessing as mp

rollout_env = base.rollout_env  # fixture


def _hold_revision() -> None:
    """The code revision is an input of the cache: hold it still (others may commit)."""
    import pipeline.provenance

    pipeline.provenance.git_revision = lambda: "0" * 40


def _featurize(params: str, rollouts: str, out: str, log: str) -> None:
    from featurize.stage import run_featurize
    from pipeline.config import load_config

    _hold_revision()
    made: list[int] = []
    cfg = load_config("tiny", Path(params))
    run_featurize(cfg, "rgb", Path(rollouts), Path(out), workers=0, on_shard=made.append,
                  progress=False)  # fmt: skip
    Path(log).write_text(json.dumps(made))


def _rank(rank: int, world: int, init: str, params: str, rollouts: str, out: str) -> None:
    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=world)
    try:
        _featurize(params, rollouts, out, f"{out}/shards-rank{rank}.json")
    finally:
        dist.destroy_process_group()


def files_of(path: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(Path(path).iterdir())}


def test_two_ranks_give_the_bytes_of_one_process(rollout_env, tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    env = rollout_env
    params, rollouts = str(env["root"] / "params.yaml"), str(env["root"] / "rollouts")
    one, two = tmp_path / "one", tmp_path / "two"
    one.mkdir()
    two.mkdir()
    _featurize(params, rollouts, str(one), str(one / "shards.json"))
    init = f"file://{tmp_path}/rendezvous"
    mp.spawn(_rank, args=(2, init, params, rollouts, str(two)), nprocs=2, join=True)
    assert files_of(one / "train" / "rgb") == files_of(two / "train" / "rgb")
    assert not (two / "train" / "rgb.partial").exists()
    ranks = [json.loads((two / f"shards-rank{r}.json").read_text()) for r in (0, 1)]
    every = json.loads((one / "shards.json").read_text())
    assert len(every) >= 2 and all(ranks)  # each rank made some shards...
    assert not set(ranks[0]) & set(ranks[1])  # ...none made twice...
    assert sorted(ranks[0] + ranks[1]) == sorted(every)  # ...and together all of them
