"""The modality registry: names and input caches known without importing the modality modules,
so a featurize stage imports only its own modality's module and training only its inputs'."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from featurize import registry

REPO = Path(__file__).resolve().parents[1]
BUILTIN = ("depth", "region", "rgb", "segmentation")


def imported_after(code: str) -> list[str]:
    """The modality modules a fresh interpreter has imported after running ``code``."""
    probe = (
        f"{code}\nimport json, sys\n"
        "print(json.dumps(sorted(m for m in sys.modules if m.startswith('featurize.modalities.'))))"
    )
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True,
                         text=True, check=True)  # fmt: skip
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_names_and_input_caches_need_no_modality_module():
    code = (
        "from featurize import registry\n"
        "assert set(registry.modality_names()) >= {'rgb', 'segmentation', 'depth', 'region'}\n"
        "assert registry.input_cache('region_attention') == 'region'\n"
        "assert registry.module_of('rgb') == 'featurize.modalities.rgb'\n"
        "from featurize.config import featurize_config\n"
        "featurize_config({'rgb': {'source': 'model'}, 'region': {'backbone': 'cache'}})"
    )
    assert imported_after(code) == []


def test_featurize_rgb_imports_only_rgb():
    code = (
        "from featurize.config import featurize_config\n"
        "from featurize.encoders import build_encoder\n"
        "from featurize.stage import featurize_split\n"
        "fcfg = featurize_config({'rgb': {'encoder': 'resnet18', 'weights': 'random'}})\n"
        "build_encoder('rgb', fcfg.modality('rgb'))\n"
        "from featurize import registry\n"
        "assert registry.cache_inputs('rgb', fcfg) == ()"
    )
    assert imported_after(code) == ["featurize.modalities.rgb"]


def test_training_imports_only_its_inputs_modalities():
    code = (
        "from train.config import INPUT_CACHE, VariantConfig\n"
        "from train.model import MVVIN\n"
        "vc = VariantConfig(inputs=('rgb', 'segmentation'))\n"
        "shapes = {'rgb': {'features': [8, 7, 7]}, 'segmentation': {'features': [16]}}\n"
        "MVVIN(vc.inputs, shapes, INPUT_CACHE, hidden_size=8)\n"
        "assert vc.caches == ('rgb', 'segmentation')"
    )
    assert imported_after(code) == ["featurize.modalities.rgb", "featurize.modalities.segmentation"]


def test_region_reads_the_rgb_cache_only_when_pooling_from_it():
    from featurize.config import featurize_config

    assert registry.cache_inputs("region", featurize_config({"region": {"source": "sensor",
                                 "backbone": "cache"}})) == ("rgb",)  # fmt: skip
    assert registry.cache_inputs("region", featurize_config({"region": {"source": "model"}})) == ()
    assert registry.cache_inputs("depth", featurize_config({})) == ()


def test_every_module_registers_its_modality_and_inputs():
    assert set(BUILTIN) <= set(registry.modality_names())
    for name in BUILTIN:
        m = registry.load(name)
        assert m.name == name and registry.module_of(name) == m.module
        assert m.processors and all(registry.input_cache(i) == name for i in m.processors)
        assert m.layout[0] == "features" and m.defaults
    assert set(registry.input_names()) >= {"rgb", "segmentation", "depth", "region_feature",
                                           "region_attention", "region_proposal"}  # fmt: skip


def test_unknown_names_are_refused_with_the_registered_ones():
    with pytest.raises(registry.UnknownModalityError, match=r"'rgbb' \(did you mean 'rgb'\?\)"):
        registry.module_of("rgbb")
    with pytest.raises(registry.UnknownModalityError, match="registered"):
        registry.input_cache("edgez")
    assert not registry.has_input("region_pooling")
    with pytest.raises(ValueError, match="must be named"):
        registry.load("depth").processor("dept_x")
