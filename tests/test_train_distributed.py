"""Two processes (torch.distributed, gloo) average their gradients into one identical step."""

from __future__ import annotations

import torch
import torch.distributed as dist
import torch.multiprocessing as mp


def _worker(rank: int, world: int, init: str, out: str) -> None:
    from train.config import INPUT_CACHE
    from train.driver import average_gradients
    from train.model import MVVIN

    dist.init_process_group("gloo", init_method=init, rank=rank, world_size=world)
    torch.manual_seed(0)  # the same initial weights everywhere
    shapes = {"rgb": {"features": [4, 7, 7]}}
    model = MVVIN(("rgb",), shapes, INPUT_CACHE, hidden_size=8)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    g = torch.Generator().manual_seed(100 + rank)  # each rank its own episodes
    obs = {"rgb": {"features": torch.rand(3, 4, 7, 7, generator=g)}}
    h = torch.zeros(3, 8)
    logits, value, _, _ = model(obs, torch.rand(3, 50, generator=g), torch.zeros(3, 6), h, h)
    (logits.logsumexp(-1).sum() + value.pow(2).sum()).backward()
    local = {k: p.grad.clone() for k, p in model.named_parameters()}
    average_gradients(list(model.parameters()))
    averaged = {k: p.grad.clone() for k, p in model.named_parameters()}
    opt.step()
    torch.save({"local": local, "averaged": averaged, "weights": model.state_dict()},
               f"{out}/rank{rank}.pt")  # fmt: skip
    dist.destroy_process_group()


def test_two_process_gradient_average(tmp_path):
    init = f"file://{tmp_path}/rendezvous"
    mp.spawn(_worker, args=(2, init, str(tmp_path)), nprocs=2, join=True)
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt") for r in (0, 1))
    for k in r0["local"]:
        mean = (r0["local"][k] + r1["local"][k]) / 2
        assert torch.allclose(r0["averaged"][k], mean, atol=1e-6), k
        assert torch.equal(r0["averaged"][k], r1["averaged"][k]), k
    assert any(not torch.equal(r0["local"][k], r1["local"][k]) for k in r0["local"])
    for k, w in r0["weights"].items():
        assert torch.equal(w, r1["weights"][k]), k
