"""OpenVINO as a CPU runtime for network encoders (``precision: openvino_bfloat16``).

The torch module is converted once (``openvino.convert_model``) and compiled for the CPU with
``INFERENCE_PRECISION_HINT: bf16``: oneDNN's AMX / AVX-512 BF16 kernels with OpenVINO's graph
fusions, three to four times the throughput of ``torch.autocast`` bfloat16 on these Xeons
(``python -m pipeline bench featurize``). The pre-processing is part of the compiled graph
(``CompiledNetwork``), so the graph takes the frames as they are decoded, (B, H, W, 3) uint8,
and no float copy of a batch is made in Python.

A cache made this way records ``compute_path`` from :func:`compute_path`: the runtime and its
version, the precision the CPU plugin actually runs (a CPU without bf16 kernels falls back to
f32, which gives other features) and the CPU's optimisation capabilities. Training refuses a
cache whose path differs from what this machine would compute.
"""

from __future__ import annotations

import functools

import numpy as np
import torch
from torch import nn

PRECISION = "openvino_bfloat16"


@functools.cache
def _core():
    try:
        import openvino as ov
    except ImportError as e:  # pragma: no cover - a locked dependency
        raise RuntimeError(
            f"precision {PRECISION} needs the openvino package ({e}); run scripts/setup.sh, "
            "or set `precision: bfloat16` (torch autocast) in params.yaml"
        ) from None
    return ov.Core()


@functools.cache
def _cpu_capabilities() -> tuple[str, ...]:
    return tuple(sorted(_core().get_property("CPU", "OPTIMIZATION_CAPABILITIES")))


def cpu_bf16() -> bool:
    """Whether OpenVINO's CPU plugin has bf16 kernels on this machine."""
    return "BF16" in _cpu_capabilities()


@functools.cache
def compute_path() -> str:
    """What a cache computed through OpenVINO on this machine records as its numeric path."""
    import openvino as ov

    caps = ",".join(_cpu_capabilities())
    effective = "bf16" if cpu_bf16() else "f32"
    return (
        f"openvino {ov.get_version().split('-')[0]} CPU, inference precision {effective}; "
        f"uint8 NHWC in, resize and normalisation in the graph; "
        f"cpu capabilities {caps}"
    )


class _Traced(nn.Module):
    """A callable as a module to convert (its parameters are those of ``net``)."""

    def __init__(self, fn, net: nn.Module):
        super().__init__()
        self.net = net
        self.fn = fn

    def forward(self, x):
        return self.fn(x)


class CompiledNetwork:
    """An rgb encoder's network compiled by OpenVINO for the CPU in bf16, taking (B, H, W, 3)
    uint8 frames of any batch size and giving (B, C, h, w) float32 maps; one graph per frame
    size. A frame no larger than the network's input gets OpenVINO's own pre-processing in
    float32 in front of ``forward`` (uint8 to float, bilinear upsampling, ``(pixel - mean) /
    scale`` per channel: torch's resize without antialiasing, which upsampling does not use);
    a larger one (downsampling) is traced with the encoder's whole float32 path, so its
    antialiased resize is torch's, computed in the graph's bf16."""

    def __init__(self, encoder, threads: int):
        self.encoder = encoder
        self.input_size = tuple(int(v) for v in encoder.spec.input_size)
        self.threads = max(int(threads), 1)
        self.compiled: dict[tuple[int, int], object] = {}

    def _convert(self, height: int, width: int):
        import openvino as ov
        from openvino.preprocess import PrePostProcessor, ResizeAlgorithm

        enc = self.encoder
        if height > self.input_size[0] or width > self.input_size[1]:
            example = torch.zeros(1, height, width, 3, dtype=torch.uint8)
            shape = ov.PartialShape([-1, height, width, 3])
            with torch.no_grad():
                return ov.convert_model(_Traced(enc.float32_map, enc.net).eval(),
                                        example_input=example, input=[(shape, ov.Type.u8)])  # fmt: skip
        example = torch.zeros(1, 3, *self.input_size)
        with torch.no_grad():
            model = ov.convert_model(_Traced(enc.forward, enc.net).eval(), example_input=example,
                                     input=[ov.PartialShape([-1, 3, *self.input_size])])  # fmt: skip
        ppp = PrePostProcessor(model)
        tensor = ppp.input().tensor()
        tensor.set_element_type(ov.Type.u8).set_layout(ov.Layout("NHWC"))
        tensor.set_spatial_static_shape(height, width)
        ppp.input().model().set_layout(ov.Layout("NCHW"))
        steps = ppp.input().preprocess().convert_element_type(ov.Type.f32)
        if (height, width) != self.input_size:
            steps.resize(ResizeAlgorithm.RESIZE_LINEAR)
        steps.mean(list(enc.pixel_mean)).scale(list(enc.pixel_scale))
        return ppp.build()

    def _compile(self, height: int, width: int):
        config = {
            "INFERENCE_PRECISION_HINT": "bf16" if cpu_bf16() else "f32",
            "INFERENCE_NUM_THREADS": self.threads,
            "PERFORMANCE_HINT": "LATENCY",
        }
        model = self._convert(height, width)
        return _core().compile_model(model, "CPU", config).create_infer_request()

    def __call__(self, rgb: torch.Tensor) -> torch.Tensor:
        """(B, H, W, 3) uint8 -> (B, C, h, w) float32."""
        if rgb.dtype != torch.uint8 or rgb.ndim != 4 or rgb.shape[-1] != 3:
            raise ValueError(
                f"OpenVINO encoder takes (B, H, W, 3) uint8, got {rgb.shape} {rgb.dtype}"
            )
        size = (int(rgb.shape[1]), int(rgb.shape[2]))
        request = self.compiled.get(size)
        if request is None:
            request = self.compiled[size] = self._compile(*size)
        out = request.infer({0: np.ascontiguousarray(rgb.cpu().numpy())})[0]
        return torch.from_numpy(np.array(out, dtype=np.float32))
