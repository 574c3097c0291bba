"""Where the featurize stage's caches are, and what a cache made under the current settings
records: its numeric path and what ``open_cache(expect=...)`` asks of it (``expected_for``)."""

from __future__ import annotations

from pathlib import Path

from featurize import openvino
from featurize.config import FeaturizeConfig, ModalityConfig, settings_record

DEFAULT_ROLLOUTS = Path("datasets/rollouts")
DEFAULT_OUT = Path("datasets/features")
COMPUTE_PATHS = {
    "float32": "float32; autocast and TF32 off",
    "bfloat16": "float32 pre-processing; network under torch.autocast(bfloat16), channels_last",
}
"""What an encoder computes in, by ``ModalityConfig.precision``. Either way the stage runs it
inside ``float32_compute`` (autocast and TF32 off), so a cache's numbers depend on its weights,
inputs and this setting, not on global torch flags a process happened to set; the bfloat16
path turns autocast on around the network's forward pass only (``RGBMapEncoder``). A cache
records ``compute_precision`` and ``compute_path``; ``expected_for`` asks for both."""


def cache_path(out: Path, split: str, modality: str) -> Path:
    return Path(out) / split / modality


def spec_record(spec: ModalityConfig) -> dict:
    """A modality's resolved settings as meta.json holds them (every key the encoder takes)."""
    return settings_record(spec)


def numeric_meta(fcfg: FeaturizeConfig, precision: str) -> dict:
    """The numeric path of a cache: float storage type and the encoder's compute precision."""
    # OpenVINO's path names its version, the precision it runs and this machine's CPU.
    ov = precision == openvino.PRECISION
    path = openvino.compute_path() if ov else COMPUTE_PATHS[precision]
    return {"storage_dtype": fcfg.dtype, "compute_precision": precision, "compute_path": path}


def expected_meta(encoder_cls_or_enc, spec, dataset_fingerprint: str) -> dict:
    """What ``open_cache(expect=...)`` should ask of a cache made under ``spec``."""
    return {
        "modality": encoder_cls_or_enc.modality,
        "source": encoder_cls_or_enc.source,
        "encoder": encoder_cls_or_enc.name,
        "weights_fingerprint": encoder_cls_or_enc.fingerprint(spec),
        "dataset_fingerprint": dataset_fingerprint,
    }


def expected_for(cfg, modality: str, split: str, rollouts: Path = DEFAULT_ROLLOUTS) -> dict:
    """``open_cache(path, expect=expected_for(cfg, modality, split))`` for training and
    evaluation: refuses a cache made with another encoder, source, weights, input size, encoder
    setting (``spec``), dataset or subset of it, float storage type or compute precision than
    ``cfg`` asks for."""
    from featurize.config import featurize_config
    from featurize.encoders import encoder_class
    from featurize.frames import dataset_fingerprint
    from pipeline.provenance import file_fingerprint
    from pipeline.rollouts.layout import ROLLOUTS_META

    fcfg = featurize_config(cfg)
    spec = fcfg.modality(modality)
    cls = encoder_class(modality, spec)
    ds = dataset_fingerprint(
        file_fingerprint(Path(rollouts) / split / ROLLOUTS_META), fcfg.max_frames
    )
    return {
        **expected_meta(cls, spec, ds),
        "input_size": cls.input_size_of(spec),
        **numeric_meta(fcfg, cls.compute_precision_of(spec)),
        "spec": spec_record(spec),  # after the numeric path: a refusal names that setting
    }
