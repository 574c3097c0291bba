"""The release's feature maps as the ``featurize@rgb`` stage's output: ``OUT/features/SPLIT/rgb/``,
``featurize.cache.write_cache`` of ``resnet18_featuremap.hdf5``, encoder ``savn_resnet18``, tied
to the rollout split by its dataset fingerprint."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from pipeline.config import PipelineConfig
from pipeline.provenance import provenance
from pipeline.savn_import.importer import Release, read_release, release_dir, release_inputs_of
from pipeline.savn_import.release import FEATURE_SHAPE, feature_map, open_hdf5, problem
from pipeline.savn_import.switch import RGB_FROM_RELEASE


def savn_rgb_config(cfg: PipelineConfig) -> PipelineConfig:
    """``cfg`` with ``featurize.rgb`` naming the release's maps (encoder ``savn_resnet18``,
    weights ``savn_release``; its other keys kept): what the imported rgb caches are made
    under, whatever the profile's rgb encoder is."""
    sections = dict(cfg.sections)
    fsec = dict(sections.get("featurize", {}))
    fsec["rgb"] = {**dict(fsec.get("rgb", {})), **RGB_FROM_RELEASE}
    sections["featurize"] = fsec
    return dataclasses.replace(cfg, sections=sections)


def write_rgb_caches(release: Release, cfg: PipelineConfig, rollouts: Path, features: Path) -> dict:
    """The rgb cache of every split from ``resnet18_featuremap.hdf5``, with the metadata
    ``featurize.expected.expected_for`` asks of a ``savn_resnet18`` cache of the imported rollout
    split, so training accepts it once ``featurize.rgb`` names that encoder."""
    from featurize.cache import write_cache
    from featurize.config import featurize_config
    from featurize.expected import cache_path, expected_for

    savn_cfg = savn_rgb_config(cfg)
    dtype = np.float16 if featurize_config(savn_cfg).dtype == "float16" else np.float32
    summary = {}
    for split in ("train", "val", "test"):
        scenes = sorted(release.split_scenes(split), key=lambda i: i.scene.id)
        if not scenes:
            continue
        plan, index = [], {}  # (scene, state, key) of every row, in (scene, state) order
        for imp in scenes:
            sid, path = imp.scene.id, imp.features_path
            index[sid] = [-1] * imp.scene.graph.num_states
            with open_hdf5(sid, path) as f:
                for s, key in sorted((imp.state_of(path, k), k) for k in f):
                    index[sid][s] = len(plan)
                    plan.append((imp, s, key))
        # Filled row by row on disk: a split of the full release is gigabytes of maps.
        cache = cache_path(features, split, "rgb")
        cache.parent.mkdir(parents=True, exist_ok=True)
        staging = cache.with_name(f"{cache.name}.import-{os.getpid()}.npy")
        shape = (len(plan), *FEATURE_SHAPE)
        maps = (
            np.lib.format.open_memmap(staging, "w+", dtype, shape)
            if plan
            else np.zeros(shape, dtype)
        )
        try:
            for imp in scenes:
                sid, path = imp.scene.id, imp.features_path
                with open_hdf5(sid, path) as f:
                    for s in np.nonzero(np.asarray(index[sid]) >= 0)[0]:
                        row = index[sid][s]
                        key = plan[row][2]
                        a = feature_map(sid, path, key, f[key][()])
                        if not np.isfinite(a).all():
                            raise problem(sid, path, f"state {key}: NaN or Inf in the feature map")
                        maps[row] = a
            meta = {
                **expected_for(savn_cfg, "rgb", split, rollouts),
                "split": split,
                "items": [[imp.scene.id, int(s)] for imp, s, _ in plan],
                "state_keys": [imp.scene.graph.key(s) for imp, s, _ in plan],
                "computed_by": "SAVN's release (resnet18_featuremap.hdf5), not this pipeline",
                "provenance": provenance(cfg, stage="featurize", inputs=release_inputs_of(scenes)),
            }
            path = write_cache(cache, {"features": maps}, index, meta)
        finally:
            del maps
            staging.unlink(missing_ok=True)
        summary[split] = {"path": str(path), "rows": len(plan)}
    return summary


def rgb_stage(cfg: PipelineConfig, rollouts: Path, features: Path) -> list[Path]:
    """``dvc repro featurize@rgb``: the release's feature maps as the rgb caches."""
    caches = write_rgb_caches(read_release(release_dir(cfg), cfg), cfg, rollouts, features)
    return [Path(c["path"]) for c in caches.values()]
