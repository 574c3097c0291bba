"""What this machine's CPU computes fast, for the settings that pick a numeric path.

``bfloat16`` settings (``train.precision``, ``train.pretrain_precision``, an encoder's or the
perception stage's ``precision``) pay on CPUs whose oneDNN has bf16 matrix kernels (AVX-512 or
AMX) and on GPUs. Elsewhere torch emulates them: on a 2-core AVX2-only EPYC a (256 x 3136) by
(3136 x 2048) bfloat16 product took 350 ms against 44 ms in float32. The results are as valid
either way, so such a setting is not refused; the stage says once what it costs and how to
switch it."""

from __future__ import annotations

import functools
import sys

import torch


@functools.cache
def cpu_bf16_kernels() -> bool:
    """Whether torch's oneDNN has bf16 kernels on this CPU."""
    supported = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    if supported is not None:
        return bool(supported())
    return torch.backends.cpu.get_cpu_capability().startswith("AVX512")


def slow_bfloat16(settings: list[str], device: str | torch.device = "cpu") -> str | None:
    """The warning for ``settings`` (dotted keys set to bfloat16) on ``device``, or None where
    bfloat16 runs natively or no setting asks for it."""
    if not settings or torch.device(device).type != "cpu" or cpu_bf16_kernels():
        return None
    keys = ", ".join(settings)
    fix = " ".join(f"-S {k}=float32" for k in settings)
    return (
        f"warning: {keys}: bfloat16 on a CPU without bf16 kernels (torch: "
        f"{torch.backends.cpu.get_cpu_capability()}), where its products run several times "
        f"slower than float32 (about 8x on an AVX2 EPYC); the results are valid, only slower. "
        f"On this machine set {'them' if len(settings) > 1 else 'it'} to float32 "
        f"(`dvc exp run {fix}`, or in conf/)."
    )


_WARNED: set[str] = set()


def warn_slow_bfloat16(settings: list[str], device: str | torch.device = "cpu") -> None:
    """Print :func:`slow_bfloat16`'s warning to stderr, if any, once per process."""
    message = slow_bfloat16(settings, device)
    if message and message not in _WARNED:
        _WARNED.add(message)
        print(message, file=sys.stderr, flush=True)
