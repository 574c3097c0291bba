"""Featurize: encoder registry shapes, weights handling, cache checks, dedup, resume, regions.

Data are generated here: frames rendered from a tiny-profile scene at 32x32 (``SimFrames``),
and one LeRobot rollout split (one scene, a 12-frame random episode at 32x32) recorded once per
module through the command line. Networks run with random weights on 32-64 pixel inputs.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from featurize import registry
from featurize.cache import CacheError, open_cache, write_cache
from featurize.config import FeaturizeConfig, ModalityConfig, featurize_config
from featurize.encoders import WeightsMissingError, build_encoder, storage_dtype, to_storage
from featurize.expected import expected_for
from featurize.frames import SimFrames
from featurize.stage import featurize_split
from pipeline.cli import main
from pipeline.config import RenderConfig
from pipeline.constants import CLASS_INDEX, CLASSES

REPO = Path(__file__).resolve().parents[1]
SCENE = "FloorPlan401"
K = 6  # object slots of the hand-made batches


ENCODERS = {
    (m, s, n): cls
    for m in registry.modality_names()
    for (s, n), cls in registry.load(m).encoders.items()
}


def tiny_spec(source: str, name: str, **kw) -> ModalityConfig:
    """Small random-weight settings of the encoder (source, name), in its modality's class."""
    (modality,) = [m for m, s, n in ENCODERS if (s, n) == (source, name)]
    settings = registry.load(modality).settings
    base = dict(source=source, encoder=name, weights="random", input_size=(32, 32),
                map_size=(24, 32), backbone="resnet18", backbone_weights="random")  # fmt: skip
    own = {f.name for f in dataclasses.fields(settings)}
    return settings(**{**{k: v for k, v in base.items() if k in own}, **kw})


def hand_batch(b: int = 2, h: int = 48, w: int = 64) -> dict[str, torch.Tensor]:
    """Random images; frame 0 sees a Wall, a Bowl at 2 m and a Mug at 0.5 m, frame 1 nothing."""
    g = torch.Generator().manual_seed(0)
    cls = torch.full((b, K), -1, dtype=torch.int32)
    box = torch.full((b, K, 4), -1, dtype=torch.int32)
    pix = torch.zeros(b, K, dtype=torch.int32)
    dist = torch.full((b, K), -1.0)
    cls[0, :3] = torch.tensor([CLASS_INDEX["Wall"], CLASS_INDEX["Bowl"], CLASS_INDEX["Mug"]])
    box[0, :3] = torch.tensor([[0, 0, 63, 47], [0, 0, 31, 23], [32, 24, 47, 35]])
    pix[0, :3] = torch.tensor([3000, 500, 100])
    dist[0, :3] = torch.tensor([0.3, 2.0, 0.5])
    return {
        "rgb": torch.randint(0, 256, (b, h, w, 3), dtype=torch.uint8, generator=g),
        "depth": torch.rand(b, h, w, generator=g) * 5 + 0.1,
        "semantic": torch.randint(0, len(CLASSES), (b, h, w), dtype=torch.uint8, generator=g),
        "objects.class": cls,
        "objects.box": box,
        "objects.pixels": pix,
        "objects.distance": dist,
    }


# --- Registry ------------------------------------------------------------------------------------


def test_registry_has_every_modality_and_source():
    for m in ("rgb", "segmentation", "depth", "region"):
        for s in ("model", "sensor") if m != "rgb" else ("model",):
            assert s in registry.load(m).defaults
    assert ("rgb", "model", "efficientnet_lite0") in ENCODERS


@pytest.mark.parametrize("key", sorted(ENCODERS), ids=lambda k: "-".join(k))
def test_declared_outputs_match(key):
    modality, source, name = key
    size = (64, 64) if "monodepth" in name else (32, 32)  # reflection pads need >1 px
    enc = build_encoder(modality, tiny_spec(source, name, input_size=size))
    out = enc(hand_batch())
    assert list(out) == list(enc.outputs) and next(iter(out)) == "features"
    for k, (shape, dtype) in enc.outputs.items():
        assert tuple(out[k].shape) == (2, *shape), k
        want = torch.float32 if dtype in ("float", "float32") else torch.bool
        assert out[k].dtype == want, k
        assert storage_dtype(dtype, "float16") == (np.float16 if dtype == "float" else dtype)
    assert torch.isfinite(out["features"].float()).all()


def test_storage_cast_is_numpys_bit_for_bit():
    """The stage casts by torch; a cache must hold NumPy's bits (round to nearest even)."""
    rng = np.random.default_rng(0)
    x = rng.standard_normal(20_000) * np.exp(rng.uniform(-30, 13, 20_000))
    # Ties at float16's resolution, its largest finite value and what rounds past it, the
    # smallest subnormal and half of it, signed zero and infinities.
    edge = [1 + 2**-11, 1 + 3 * 2**-11, 65504, 65519.9, 65520, 2**-24, 2**-25, -0.0, np.inf]
    x = np.concatenate([x, edge, np.negative(edge)]).astype(np.float32)
    with np.errstate(over="ignore"):
        want = x.astype(np.float16)
    got = to_storage(torch.from_numpy(x), np.dtype(np.float16))
    assert got.dtype == np.float16 and np.array_equal(got.view(np.uint16), want.view(np.uint16))
    assert to_storage(torch.from_numpy(x), np.dtype(np.float32)).tobytes() == x.tobytes()
    flags = torch.tensor([True, False])
    assert to_storage(flags, np.dtype(bool)).tolist() == [True, False]


def test_paper_shapes_declared():
    """Table I: ResNet-18 512x7x7 at 224, DeepLab 2048, 7 regions; EfficientNet-Lite0 1280x7x7."""
    want = {
        ("rgb", "model", "resnet18"): (512, 7, 7),
        ("rgb", "model", "efficientnet_lite0"): (1280, 7, 7),
        ("segmentation", "model", "deeplabv3_resnet50"): (2048,),
        ("segmentation", "sensor", "semantic_grid"): (len(CLASSES), 7, 7),
        ("depth", "sensor", "depth_map"): (1, 384, 512),
    }
    for (m, s, n), shape in want.items():
        enc = build_encoder(m, registry.load(m).settings(source=s, encoder=n, weights="random"))
        assert enc.outputs["features"][0] == shape
    rgb = build_encoder("rgb", ModalityConfig(encoder="resnet18", weights="random"))
    x = {"rgb": torch.zeros(1, 224, 224, 3, dtype=torch.uint8)}
    assert tuple(rgb(x)["features"].shape) == (1, 512, 7, 7)


def test_pretrained_efficientnet_offline():
    enc = build_encoder("rgb", ModalityConfig(encoder="efficientnet_lite0", input_size=(32, 32)))
    assert enc.weights_fingerprint.startswith("file:")


def test_resnet18_weights(tmp_path, monkeypatch):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    with pytest.raises(WeightsMissingError, match=r"weights: random.*") as e:
        build_encoder("rgb", ModalityConfig(encoder="resnet18"))
    assert "hub/checkpoints/resnet18-" in str(e.value)
    rnd = build_encoder("rgb", ModalityConfig(encoder="resnet18", weights="random"))
    assert rnd.weights_fingerprint == "random-seed0"
    # A file in the hub cache is found; a path works too; both record the file's fingerprint.
    hub = tmp_path / "torch" / "hub" / "checkpoints"
    hub.mkdir(parents=True)
    import torchvision

    torch.save(
        torchvision.models.resnet18(weights=None).state_dict(), hub / "resnet18-f37072fd.pth"
    )
    pre = build_encoder("rgb", ModalityConfig(encoder="resnet18", input_size=(32, 32)))
    by_path = build_encoder(
        "rgb", ModalityConfig(encoder="resnet18", weights=str(hub / "resnet18-f37072fd.pth"))
    )
    assert pre.weights_fingerprint == by_path.weights_fingerprint != rnd.weights_fingerprint
    with pytest.raises(WeightsMissingError, match="not found"):
        build_encoder("rgb", ModalityConfig(encoder="resnet18", weights=str(tmp_path / "no.pth")))


def test_config_refuses_bad_values():
    from pipeline.config import ConfigError

    with pytest.raises(ConfigError, match=r"unknown setting.*featurize.rgb.sorce.*'source'"):
        featurize_config({"rgb": {"sorce": "model"}}).settings("rgb")
    with pytest.raises(ConfigError, match="source"):
        featurize_config({"depth": {"source": "camera"}}).check()
    # Each modality takes its own keys: map_size is depth's, not rgb's.
    assert featurize_config({"depth": {"map_size": [64, 64]}}).settings("depth").map_size == (
        64,
        64,
    )
    with pytest.raises(ConfigError, match=r"featurize.rgb.map_size.*valid keys of featurize.rgb"):
        featurize_config({"rgb": {"map_size": [64, 64]}}).check()
    with pytest.raises(ConfigError, match=r"unknown modality 'regoin' \(did you mean 'region'\?\)"):
        featurize_config({"regoin": {"source": "sensor"}})
    with pytest.raises(ConfigError, match=r"featurize.modalities.*'rgbb'.*registered: \["):
        featurize_config({"modalities": ["rgbb"]})
    with pytest.raises(ValueError, match="valid"):
        build_encoder("rgb", ModalityConfig(source="sensor"))


# --- Numeric paths -------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["resnet18", "efficientnet_lite0"])
def test_float32_path_is_the_plain_forward_pass(name):
    """float32 runs the network as it is (contiguous tensors, no autocast): bit for bit."""
    from featurize.compute import float32_compute
    from featurize.encoders import imagenet_normalise, to_float_images

    enc = build_encoder("rgb", tiny_spec("model", name))
    rgb = hand_batch()["rgb"]
    with float32_compute():
        got = enc({"rgb": rgb})["features"]
        with torch.inference_mode():
            x = to_float_images(rgb, (32, 32))
            if name == "resnet18":
                want = enc.net(imagenet_normalise(x))
            else:
                want = enc.net.extract_features(x.mul(255.0).sub(127.0).div(128.0))
    assert got.dtype == torch.float32 and got.is_contiguous()
    torch.testing.assert_close(got, want, rtol=0, atol=0)


@pytest.mark.parametrize("name", ["resnet18", "efficientnet_lite0"])
def test_bfloat16_path_is_close_to_float32(name):
    """bfloat16 (autocast, channels_last) gives float32 contiguous maps close to float32's.
    EfficientNet-Lite0 with its ImageNet weights: randomly initialised, its batch norms
    amplify rounding until the maps are unrelated (cosine ~0.3)."""
    from featurize.compute import float32_compute

    b = {"rgb": hand_batch(4)["rgb"]}
    kw = {"weights": "pretrained", "input_size": (64, 64)} if name != "resnet18" else {}
    with float32_compute():
        ref = build_encoder("rgb", tiny_spec("model", name, **kw))(b)["features"]
        enc = build_encoder("rgb", tiny_spec("model", name, precision="bfloat16", **kw))
        got = enc(b)["features"]
    assert enc.bfloat16 and got.dtype == torch.float32 and got.is_contiguous()
    assert got.shape == ref.shape and not torch.equal(got, ref)  # another path indeed
    cos = torch.nn.functional.cosine_similarity(got.flatten(1), ref.flatten(1))
    assert cos.min() > 0.98, cos
    assert float((got - ref).norm() / ref.norm()) < 0.15


@pytest.mark.parametrize("name", ["resnet18", "efficientnet_lite0"])
def test_openvino_path_is_close_to_float32_and_batch_independent(name):
    """openvino_bfloat16 (the network compiled by OpenVINO, resize and normalisation in its
    graph) gives float32 maps close to torch's float32 path on (B, H, W, 3) uint8 frames,
    upsampled (OpenVINO's pre-processing) or downsampled (torch's antialiased resize traced
    into the graph), and a frame's map does not depend on its batch: a cache is the same
    bytes whatever the batch size or the rank that made a shard."""
    from featurize.compute import float32_compute

    b = {"rgb": hand_batch(4)["rgb"]}  # 48x64 frames
    weights = {"weights": "pretrained"} if name != "resnet18" else {}
    for size, bound in (((64, 96), 0.15), ((32, 32), 0.6)):
        kw = {**weights, "input_size": size}
        with float32_compute():
            ref = build_encoder("rgb", tiny_spec("model", name, **kw))(b)["features"]
            spec = tiny_spec("model", name, precision="openvino_bfloat16", **kw)
            enc = build_encoder("rgb", spec)
            got = enc(b)["features"]
            halves = torch.cat([enc({"rgb": b["rgb"][:1]})["features"],
                                enc({"rgb": b["rgb"][1:]})["features"]])  # fmt: skip
        assert got.dtype == torch.float32 and got.shape == ref.shape
        assert not torch.equal(got, ref)
        cos = torch.nn.functional.cosine_similarity(got.flatten(1), ref.flatten(1))
        assert cos.min() > 0.97, (size, cos)
        assert float((got - ref).norm() / ref.norm()) < bound
        assert torch.equal(halves, got)
    with pytest.raises(ValueError, match="uint8"):
        enc({"rgb": b["rgb"].float()})


def test_openvino_cache_records_its_runtime(sim_frames, tmp_path):
    """The cache's compute_path names OpenVINO, its version and the precision the CPU ran;
    training asks for the same path, so another runtime's cache is refused."""
    import openvino as ov

    from featurize.openvino import compute_path, cpu_bf16

    spec = tiny_spec("model", "resnet18", precision="openvino_bfloat16")
    fcfg = small_cfg().with_settings(rgb=spec)
    path = featurize_split(sim_frames, build_encoder("rgb", spec), tmp_path / "train" / "rgb",
                           fcfg, progress=False)  # fmt: skip
    meta = open_cache(path).meta
    assert meta["compute_precision"] == "openvino_bfloat16"
    assert meta["compute_path"] == compute_path()
    assert ov.get_version().split("-")[0] in meta["compute_path"]
    # The precision the CPU plugin runs: bf16 where this CPU has bf16 kernels, else f32.
    ran = "bf16" if cpu_bf16() else "f32"
    assert f"inference precision {ran};" in meta["compute_path"]
    with pytest.raises(CacheError, match="compute_path"):
        open_cache(path, expect={"compute_path": "openvino 0.0 CPU, inference precision f32"})


def test_prefetched_yields_in_order_raises_and_stops():
    from featurize.compute import prefetched

    assert list(prefetched(iter(range(50)), depth=2)) == list(range(50))

    def broken():
        yield 1
        raise OSError("video torn")

    got = []
    with pytest.raises(OSError, match="video torn"):
        for x in prefetched(broken()):
            got.append(x)
    assert got == [1]
    made = []

    def endless():
        i = 0
        while True:
            made.append(i)
            yield i
            i += 1

    for x in prefetched(endless(), depth=2):
        if x == 3:
            break  # the producer stops: at most depth + 2 items made past the last taken
    assert len(made) <= 3 + 1 + 2 + 2
    for _ in range(50):  # the producer may be done, its last put waiting on a full queue
        for _x in prefetched(iter(range(2)), depth=1):
            break  # returns: the producer does not wait forever to say it is done


def test_precision_is_recorded_and_checked(sim_frames, tmp_path):
    from pipeline.config import ConfigError

    with pytest.raises(ConfigError, match="precision"):
        featurize_config({"rgb": {"precision": "float16"}}).check()
    with pytest.raises(ValueError, match="computes in.*float32"):  # no network to run in bf16
        build_encoder("segmentation", tiny_spec("sensor", "semantic_grid", precision="bfloat16"))
    spec = tiny_spec("model", "resnet18", precision="bfloat16")
    fcfg = small_cfg().with_settings(rgb=spec,
                                     region=tiny_spec("sensor", "gt_instances", backbone="cache"))  # fmt: skip
    assert fcfg.modality("region").precision == "bfloat16"  # what the pooled map was made in
    path = featurize_split(sim_frames, build_encoder("rgb", spec), tmp_path / "train" / "rgb",
                           fcfg, progress=False)  # fmt: skip
    meta = open_cache(path).meta
    assert meta["compute_precision"] == "bfloat16" and "autocast(bfloat16)" in meta["compute_path"]
    assert meta["spec"]["precision"] == "bfloat16"
    with pytest.raises(CacheError, match="compute_precision='bfloat16'.*'float32'"):
        open_cache(path, expect={"compute_precision": "float32"})


# --- Region sensor -------------------------------------------------------------------------------


def test_sensor_regions_order_padding_and_mask():
    enc = build_encoder("region", tiny_spec("sensor", "gt_instances", regions=4))
    out = enc(hand_batch())
    mask, boxes, feats = out["mask"], out["boxes"], out["features"]
    # Frame 0: the Wall is excluded, the Mug (0.5 m) comes before the Bowl (2 m), then padding.
    assert mask.tolist() == [[True, True, False, False], [False] * 4]
    np.testing.assert_allclose(boxes[0, 0], [32 / 64, 24 / 48, 16 / 64, 12 / 48])
    np.testing.assert_allclose(boxes[0, 1], [0, 0, 32 / 64, 24 / 48])
    assert (boxes[~mask] == 0).all() and (feats[~mask] == 0).all()
    assert (feats[mask].abs().sum(-1) > 0).all()
    largest = build_encoder("region", tiny_spec("sensor", "gt_instances", order="largest"))
    np.testing.assert_allclose(largest(hand_batch())["boxes"][0, 0], [0, 0, 0.5, 0.5])


def test_semantic_grid_and_depth_map_values():
    b = hand_batch()
    grid = build_encoder("segmentation", tiny_spec("sensor", "semantic_grid", grid=4))
    occ = grid(b)["features"]
    np.testing.assert_allclose(occ.sum(1), 1.0, atol=1e-6)  # fractions of each cell
    cell = b["semantic"][0, :12, :16]
    assert occ[0, int(cell[0, 0]), 0, 0] == pytest.approx((cell == cell[0, 0]).float().mean())
    depth = build_encoder("depth", tiny_spec("sensor", "depth_map", map_size=(48, 64)))
    np.testing.assert_array_equal(depth(b)["features"][:, 0], b["depth"])


@pytest.mark.parametrize(
    "h,w,grid", [(128, 128, 7), (64, 64, 7), (48, 64, 4), (37, 100, 7), (5, 9, 3)]
)
def test_class_occupancy_is_the_pooled_one_hot_masks(h, w, grid):
    """The pixel counts per cell give the one-hot masks' adaptive average pooling (overlapping
    cells where the grid does not divide the size): within 1 ulp in float32, and the same
    float16 values that the cache stores; a label outside the classes is refused."""
    import torch.nn.functional as F

    from featurize.modalities.segmentation import class_occupancy

    g = torch.Generator().manual_seed(h * w + grid)
    labels = torch.randint(0, len(CLASSES), (6, h, w), generator=g, dtype=torch.uint8)
    labels[1] = 3  # one class over the whole frame
    labels[2, : h // 2] = len(CLASSES) - 1  # the last class (PyTorch's scalar tail)
    onehot = F.one_hot(labels.long(), len(CLASSES)).permute(0, 3, 1, 2).float()
    want = F.adaptive_avg_pool2d(onehot, grid)
    got = class_occupancy(labels, len(CLASSES), grid)
    assert got.dtype == torch.float32 and got.shape == want.shape
    torch.testing.assert_close(got, want, rtol=2**-23, atol=0)
    assert torch.equal(got.half(), want.half())
    with pytest.raises(ValueError, match="semantic labels"):
        class_occupancy(torch.full((1, h, w), len(CLASSES)), len(CLASSES), grid)


@pytest.mark.parametrize("profile", ["tiny", "default", "table2"])
def test_profiles_store_depth_at_most_at_the_render_size(profile):
    """No upsampled copy on disk (the `depth` input resizes any map to 384x512 itself); the
    laptop profiles keep 64x64, which `depth_native` reads as stored."""
    from pipeline.config import load_config

    cfg = load_config(profile, REPO / "params.yaml")
    spec = featurize_config(cfg).modality("depth")
    assert spec.source == "sensor" and spec.map_size == (64, 64)
    assert spec.map_size[0] <= cfg.render.height and spec.map_size[1] <= cfg.render.width


# --- Stage: cache, dedup, NaN, resume ------------------------------------------------------------


@pytest.fixture(scope="module")
def sim_frames(tiny_scene):
    scene = tiny_scene(SCENE)
    states = [0, 5, 5, 17, 30, 31, 30, 44, 60, 0, 61]  # duplicates on purpose
    return SimFrames({SCENE: scene}, RenderConfig(width=32, height=32), {SCENE: states})


def small_cfg(**kw) -> FeaturizeConfig:
    return dataclasses.replace(FeaturizeConfig(), batch_size=2, shard_size=3, workers=0, **kw)


def test_duplicate_states_stored_once(sim_frames, tmp_path):
    enc = build_encoder("segmentation", tiny_spec("sensor", "semantic_grid"))
    path = featurize_split(sim_frames, enc, tmp_path / "train" / "segmentation", small_cfg(),
                           progress=False)  # fmt: skip
    c = open_cache(path)
    distinct = sorted({0, 5, 17, 30, 31, 44, 60, 61})
    assert c.meta["rows"] == len(distinct) and c.features.dtype == np.float16
    rows = c.rows_for(SCENE)
    assert len(rows) == sim_frames.num_states[SCENE] and (rows >= 0).sum() == len(distinct)
    assert rows[distinct].tolist() == list(range(len(distinct)))
    # The row of a state holds that state's own frame.
    frame = sim_frames.load(distinct.index(44))
    want = enc({"semantic": torch.as_tensor(frame["semantic"])[None]})["features"][0]
    np.testing.assert_allclose(c.gather(SCENE, np.array([44]))["features"][0], want, atol=1e-3)


def test_cache_refuses_mismatch(sim_frames, tmp_path):
    enc = build_encoder("rgb", tiny_spec("model", "resnet18", input_size=(32, 32)))
    path = featurize_split(sim_frames, enc, tmp_path / "train" / "rgb", small_cfg(), progress=False)
    good = {k: open_cache(path).meta[k] for k in ("modality", "encoder", "source",
                                                 "weights_fingerprint", "input_size",
                                                 "dataset_fingerprint")}  # fmt: skip
    assert good["input_size"] == [32, 32]
    open_cache(path, expect=good)
    for key, other in [("encoder", "efficientnet_lite0"), ("weights_fingerprint", "file:abc"),
                       ("input_size", [224, 224]), ("dataset_fingerprint", "0123")]:  # fmt: skip
        with pytest.raises(CacheError, match=rf"{key}=.*dvc repro featurize@rgb"):
            open_cache(path, expect={**good, key: other})
    with pytest.raises(CacheError, match="dvc repro featurize@depth"):
        open_cache(tmp_path / "train" / "depth", expect={"modality": "depth"})


class NaNEncoder:
    modality, source, name, needs = "depth", "sensor", "broken", ("depth",)
    outputs = {"features": ((1, 4, 4), "float")}
    weights_fingerprint, input_size = "none", [4, 4]
    spec = ModalityConfig(source="sensor")

    def describe(self):
        return {"modality": "depth", "source": "sensor", "encoder": "broken",
                "weights_fingerprint": "none", "input_size": [4, 4]}  # fmt: skip

    def __call__(self, batch):
        out = torch.zeros(len(batch["depth"]), 1, 4, 4)
        out[-1, 0, 0, 0] = float("nan")
        return {"features": out}


def test_nan_is_an_error(sim_frames, tmp_path):
    with pytest.raises(CacheError, match=r"NaN or Inf in 'features' at \(scene, state\)"):
        featurize_split(sim_frames, NaNEncoder(), tmp_path / "train" / "depth", small_cfg(),
                        progress=False)  # fmt: skip
    assert not (tmp_path / "train" / "depth").exists()
    meta = {"modality": "depth", "encoder": "x", "source": "sensor", "weights_fingerprint": "",
            "input_size": [1], "dataset_fingerprint": ""}  # fmt: skip
    bad = np.array([[1.0], [np.inf]], np.float16)
    with pytest.raises(CacheError, match="NaN or Inf"):
        write_cache(tmp_path / "x", {"features": bad}, {"s": [0, 1]}, meta)


class Interrupt(Exception):
    pass


def stop(shard: int) -> None:
    raise Interrupt(shard)


def test_resume_after_interruption_gives_the_same_cache(sim_frames, tmp_path):
    enc = build_encoder("region", tiny_spec("sensor", "gt_instances", input_size=(32, 32)))
    fcfg = small_cfg()
    whole = featurize_split(
        sim_frames, enc, tmp_path / "a" / "train" / "region", fcfg, progress=False
    )

    out = tmp_path / "b" / "train" / "region"
    with pytest.raises(Interrupt):
        featurize_split(sim_frames, enc, out, fcfg, on_shard=stop, progress=False)
    assert not out.exists() and (out.parent / "region.partial" / "shard-00000.npz").exists()
    shards = []
    featurize_split(sim_frames, enc, out, fcfg, on_shard=shards.append, progress=False)
    assert shards == [1, 2]  # shard 0 was not recomputed
    a, b = open_cache(whole, mmap=False), open_cache(out, mmap=False)
    assert a.meta == b.meta and set(a.arrays) == {"features", "boxes", "mask"}
    for k in a.arrays:
        np.testing.assert_array_equal(a.arrays[k], b.arrays[k])
    assert a.arrays["boxes"].dtype == np.float32 and a.arrays["mask"].dtype == np.bool_
    assert not (out.parent / "region.partial").exists()


def test_partial_of_other_settings_is_discarded(sim_frames, tmp_path):
    enc = build_encoder("segmentation", tiny_spec("sensor", "semantic_grid"))
    out = tmp_path / "train" / "segmentation"
    with pytest.raises(Interrupt):
        featurize_split(sim_frames, enc, out, small_cfg(), on_shard=stop, progress=False)
    shards = []
    featurize_split(sim_frames, enc, out, small_cfg(dtype="float32"), on_shard=shards.append,
                    progress=False)  # fmt: skip
    assert shards == [0, 1, 2] and open_cache(out).features.dtype == np.float32


def test_region_from_rgb_cache_equals_running_the_backbone(sim_frames, tmp_path):
    """``backbone: cache`` RoIAligns the rgb cache's (float16) map: the features running the
    backbone on the same frames gives, to float16 precision; boxes and masks exactly."""
    rgb_spec = tiny_spec("model", "resnet18", input_size=(32, 32))
    fcfg = small_cfg().with_settings(rgb=rgb_spec,
                                     region=tiny_spec("sensor", "gt_instances", backbone="cache"))  # fmt: skip
    spec = fcfg.modality("region")
    assert (spec.backbone, spec.backbone_weights) == ("cache:resnet18", "random")
    assert spec.input_size == (32, 32)
    rgb = featurize_split(sim_frames, build_encoder("rgb", rgb_spec), tmp_path / "train" / "rgb",
                          fcfg, progress=False)  # fmt: skip
    live = build_encoder("region", tiny_spec("sensor", "gt_instances", input_size=(32, 32)))
    want = open_cache(featurize_split(sim_frames, live, tmp_path / "live" / "region", fcfg,
                                      progress=False), mmap=False)  # fmt: skip
    enc = build_encoder("region", spec)
    assert enc.backbone is None and "rgb" not in enc.needs and "rgb_map" in enc.needs
    frames = SimFrames(sim_frames.scenes, sim_frames.render, {SCENE: [s for _, s in sim_frames.items]},
                       keys=enc.needs)  # fmt: skip
    frames.use_rgb_cache(open_cache(rgb))
    got = open_cache(featurize_split(frames, enc, tmp_path / "train" / "region", fcfg,
                                     progress=False), mmap=False)  # fmt: skip
    assert got.meta["index"] == want.meta["index"] and got.features.shape == want.features.shape
    scale = float(np.abs(want.features.astype(np.float32)).max())
    assert scale > 0
    np.testing.assert_allclose(got.features.astype(np.float32), want.features.astype(np.float32),
                               rtol=1e-2, atol=2e-3 * scale)  # fmt: skip
    np.testing.assert_array_equal(got.arrays["boxes"], want.arrays["boxes"])
    np.testing.assert_array_equal(got.arrays["mask"], want.arrays["mask"])
    from pipeline.provenance import file_fingerprint

    rec = got.meta["rgb_cache"]
    assert rec["meta_fingerprint"] == file_fingerprint(rgb / "meta.json")
    assert rec["encoder"] == "resnet18" and rec["path"] == str(rgb)
    assert got.meta["weights_fingerprint"] == "cache:resnet18:random-seed0"
    # A state the rgb cache lacks is refused, naming the stage that makes it.
    other = SimFrames(sim_frames.scenes, sim_frames.render, {SCENE: [1, 2]}, keys=enc.needs)
    with pytest.raises(CacheError, match=r"dvc repro featurize@rgb"):
        other.use_rgb_cache(open_cache(rgb))


# --- The stage on a recorded LeRobot split ---------------------------------------------------------


@pytest.fixture(scope="module")
def rollout_env(tmp_path_factory, tiny_scene):
    from pipeline.config import load_config
    from pipeline.sim.store import save_scene

    root = tmp_path_factory.mktemp("featurize")
    # The tiny profile's resolved sections, as a params file of that profile.
    params = json.loads(json.dumps(load_config("tiny", REPO / "params.yaml").to_dict()))
    tiny = params
    tiny["render"] = {**tiny.get("render", {}), "width": 32, "height": 32}
    tiny["rollouts"] = {**tiny.get("rollouts", {}), "policy": "random", "random_steps": 12,
                        "scenes": ["FloorPlan1"], "splits": ["train"], "workers": 1}  # fmt: skip
    tiny["featurize"] = {
        **tiny.get("featurize", {}),
        "splits": ["train"],
        "rgb": {
            "source": "model",
            "encoder": "resnet18",
            "weights": "random",
            "input_size": [32, 32],
        },
        "depth": {"source": "sensor", "map_size": [24, 32]},
        "region": {
            "source": "sensor",
            "backbone": "resnet18",
            "backbone_weights": "random",
            "input_size": [32, 32],
        },  # fmt: skip
        "max_frames": 0,
        "shard_size": 4,
        "batch_size": 4,
        "workers": 0,
    }
    params_path = root / "params.yaml"
    params_path.write_text(yaml.safe_dump(params))
    cfg = load_config("tiny", params_path)
    save_scene(tiny_scene("FloorPlan1"), root / "scenes", cfg)
    argv = ["--profile", "tiny", "--params", str(params_path)]
    assert main(["rollouts", *argv, "--scenes", str(root / "scenes"), "--out", str(root / "rollouts")]) == 0  # fmt: skip
    return {"root": root, "cfg": cfg, "argv": argv}


def test_stage_on_rollouts(rollout_env):
    from pipeline.rollouts.reader import RolloutDataset

    env, root = rollout_env, rollout_env["root"]
    io = ["--rollouts", str(root / "rollouts"), "--out", str(root / "features")]
    # With a loader worker (forked before this process decodes any video), then without.
    assert main(["featurize", *env["argv"], "--modality", "rgb", "--workers", "1", *io]) == 0
    assert main(["featurize", *env["argv"], "--modality", "depth", *io]) == 0
    ds = RolloutDataset(root / "rollouts" / "train")
    keys = ds.table["state_key"].tolist()
    graph = ds.scene("FloorPlan1").graph
    for modality in ("depth", "rgb"):
        c = open_cache(root / "features" / "train" / modality,
                       expect=expected_for(env["cfg"], modality, "train", root / "rollouts"))  # fmt: skip
        assert c.meta["rows"] == len(set(keys)) <= len(keys)
        assert c.meta["provenance"]["stage"] == f"featurize@{modality}"
        # Only this modality's settings (and the shared ones), not the other modalities'.
        others = {"rgb", "segmentation", "depth", "region"} - {modality}
        assert not others & set(c.meta["provenance"]["config"]["featurize"])
        assert len(c.meta["frame_rows"]) == len(keys)
    depth = open_cache(root / "features" / "train" / "depth")
    s = graph.index(keys[3])
    d = ds[3]["observation.depth"][0].numpy() / 1000.0
    got = depth.gather("FloorPlan1", np.array([s]))["features"][0, 0]
    np.testing.assert_allclose(got, d[[int(i * 32 / 24) for i in range(24)]], rtol=2e-3)
    assert depth.meta["frame_rows"][3] == int(depth.rows_for("FloorPlan1")[s])


def test_stage_errors_are_one_line(rollout_env, capsys):
    env = rollout_env
    assert main(["featurize", *env["argv"], "--modality", "smell"]) == 2
    assert "unknown modality" in capsys.readouterr().err
    assert main(["featurize", *env["argv"], "--modality", "rgb", "--rollouts",
                 str(env["root"] / "nowhere")]) == 2  # fmt: skip
    assert "dvc repro rollouts" in capsys.readouterr().err


def _count_decodes(monkeypatch) -> list[str]:
    """Video files LeRobot decodes from here on (its per-key decode function, wrapped)."""
    import lerobot.datasets.dataset_reader as reader

    calls, decode = [], reader.decode_video_frames
    monkeypatch.setattr(reader, "decode_video_frames",
                        lambda path, *a, **k: calls.append(str(path)) or decode(path, *a, **k))  # fmt: skip
    return calls


def test_rollout_frames_decode_only_the_streams_asked_for(rollout_env, monkeypatch):
    """rgb decodes the rgb video only; depth (a millimetre column), masks and objects none; the
    values equal those of the full LeRobot item (every stream decoded) for the same frames."""
    from featurize.frames import DEFAULT_KEYS, RolloutFrames
    from pipeline.constants import OBS_DEPTH, OBS_OBJECTS, OBS_RGB, OBS_SEMANTIC

    root = rollout_env["root"] / "rollouts" / "train"
    objects = ("objects.class", "objects.box", "objects.pixels", "objects.distance")
    calls = _count_decodes(monkeypatch)
    full = RolloutFrames(root, DEFAULT_KEYS)
    rows = [0, 1, len(full) // 2, len(full) - 1]
    for r in rows:
        x = full.dataset[full.frames[r]]  # LeRobot's whole item, as featurize read it before
        calls.clear()
        got = {
            keys: RolloutFrames(root, keys)[r]
            for keys in (("rgb",), ("depth",), ("semantic",), objects)
        }
        videos = [c.split("/videos/")[1].split("/")[0] for c in calls]
        assert videos == [OBS_RGB], videos  # one decode, for rgb; depth is a parquet column
        rgb = x[OBS_RGB].mul(255).round().clamp(0, 255).to(torch.uint8).permute(1, 2, 0).numpy()
        np.testing.assert_array_equal(got[("rgb",)]["rgb"], rgb)
        depth = (x[OBS_DEPTH][0].float() / 1000.0).numpy()  # stored in millimetres
        np.testing.assert_array_equal(got[("depth",)]["depth"], depth)
        np.testing.assert_array_equal(got[("semantic",)]["semantic"], x[OBS_SEMANTIC].numpy())
        for k, v in got[objects].items():
            if k != "row":
                want = np.asarray(x[f"{OBS_OBJECTS}.{k.split('.', 1)[1]}"])
                assert v.dtype == want.dtype
                np.testing.assert_array_equal(v, want)
        whole = full[r]
        for k in ("rgb", "depth", "semantic"):
            np.testing.assert_array_equal(whole[k], got[(k,)][k])
        assert whole["image_size"].tolist() == [32, 32]


def test_a_batch_decodes_its_frames_in_one_pass(rollout_env, monkeypatch):
    """A loader batch (``__getitems__``) gives the items ``self[row]`` gives, to the pixel, for
    batches in and out of time order, with one opening of the rgb video and none of LeRobot's
    per-frame decodes; without rgb it decodes nothing."""
    import av

    from featurize.frames import DEFAULT_KEYS, RolloutFrames

    root = rollout_env["root"] / "rollouts" / "train"
    frames = RolloutFrames(root, DEFAULT_KEYS)
    n = len(frames)
    batches = [list(range(n)), [n - 1, 0, n // 2, 1], [2, 2]]
    wants = [[frames[r] for r in rows] for rows in batches]
    calls, opened, av_open = _count_decodes(monkeypatch), [], av.open
    monkeypatch.setattr(av, "open", lambda path, *a, **k: opened.append(str(path)) or av_open(path, *a, **k))  # fmt: skip
    for rows, want in zip(batches, wants, strict=True):
        opened.clear()
        got = frames.__getitems__(rows)
        assert calls == [] and len(opened) == 1 and "observation.images.rgb" in opened[0]
        for g, w in zip(got, want, strict=True):
            assert g.keys() == w.keys()
            for k in w:
                np.testing.assert_array_equal(g[k], w[k])
    others = RolloutFrames(root, ("depth", "semantic"))  # (opening checks the videos' lengths)
    opened.clear()
    others.__getitems__([0, 1])
    assert opened == [] and calls == []


def _params_with(env, root: Path, **featurize) -> list[str]:
    params = yaml.safe_load((env["root"] / "params.yaml").read_text())
    params["featurize"].update(featurize)
    path = root / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    return ["--profile", "tiny", "--params", str(path)]


def test_region_stage_pools_from_the_rgb_cache(rollout_env, tmp_path, monkeypatch, capsys):
    env = rollout_env
    io = ["--rollouts", str(env["root"] / "rollouts"), "--out", str(tmp_path / "features")]
    cached = _params_with(env, tmp_path, region={"source": "sensor", "backbone": "cache"})
    # No rgb cache yet: refused, naming the stage that makes it.
    assert main(["featurize", *cached, "--modality", "region", *io]) == 2
    err = capsys.readouterr().err
    assert "dvc repro featurize@rgb" in err and "backbone: cache" in err
    assert main(["featurize", *env["argv"], "--modality", "rgb", *io]) == 0
    assert main(["featurize", *env["argv"], "--modality", "region", *io]) == 0  # live backbone
    live = open_cache(tmp_path / "features" / "train" / "region", mmap=False)
    monkeypatch.setattr("lerobot.datasets.dataset_reader.DatasetReader._query_videos",
                        lambda *a, **k: pytest.fail("the region stage decoded video"))  # fmt: skip
    assert main(["featurize", *cached, "--modality", "region", *io]) == 0
    capsys.readouterr()
    from pipeline.config import load_config
    from pipeline.provenance import file_fingerprint

    cfg = load_config("tiny", tmp_path / "params.yaml")
    c = open_cache(tmp_path / "features" / "train" / "region", mmap=False,
                   expect=expected_for(cfg, "region", "train", env["root"] / "rollouts"))  # fmt: skip
    rgb_meta = tmp_path / "features" / "train" / "rgb" / "meta.json"
    assert c.meta["rgb_cache"]["meta_fingerprint"] == file_fingerprint(rgb_meta)
    assert c.meta["weights_fingerprint"].startswith("cache:resnet18:")
    scale = float(np.abs(live.features.astype(np.float32)).max())
    np.testing.assert_allclose(c.features.astype(np.float32), live.features.astype(np.float32),
                               rtol=1e-2, atol=2e-3 * scale)  # fmt: skip
    np.testing.assert_array_equal(c.arrays["mask"], live.arrays["mask"])
    np.testing.assert_array_equal(c.arrays["boxes"], live.arrays["boxes"])
    # An rgb cache of another encoder, or of another subset of the states, is refused.
    other = _params_with(env, tmp_path, region={"source": "sensor", "backbone": "cache"},
                         rgb={"source": "model", "encoder": "efficientnet_lite0",
                              "weights": "random", "input_size": [32, 32]})  # fmt: skip
    assert main(["featurize", *other, "--modality", "region", *io]) == 2
    err = capsys.readouterr().err
    assert "encoder='resnet18'" in err and "dvc repro featurize@rgb" in err
    subset = _params_with(env, tmp_path, region={"source": "sensor", "backbone": "cache"},
                          max_frames=3)  # fmt: skip
    assert main(["featurize", *subset, "--modality", "region", *io]) == 2
    assert "dataset_fingerprint" in capsys.readouterr().err


def test_dvc_region_stage_runs_after_rgb():
    """featurize@MODALITY for every modality of params; region depends on every split's rgb
    cache (it pools from them) and on its own and rgb's modality modules, rgb on neither the
    region cache nor region's module; no stage on its own outputs."""
    from pipeline.dvcgen import expanded

    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    stages = expanded(dvc)
    featurize = {k.partition("@")[2]: v for k, v in stages.items() if k.startswith("featurize@")}
    from pipeline.caches import featurized_modalities

    assert list(featurize) == featurized_modalities(params)
    for m, stage in featurize.items():
        deps, outs = set(stage["deps"]), set(stage["outs"])
        assert "datasets/rollouts" in deps and not deps & outs, m
        assert f"featurize/modalities/{m}.py" in deps, m
    region, rgb = set(featurize["region"]["deps"]), set(featurize["rgb"]["deps"])
    assert {f"datasets/features/{s}/rgb" for s in ("train", "val", "test")} <= region
    assert "featurize/modalities/rgb.py" in region
    assert "featurize/modalities/region.py" not in rgb
    assert not any(d.startswith("datasets/features/") for d in rgb)


def test_end_to_end_ceiling_by_hand():
    from featurize.bench import ceiling_over_bare

    # 2 encoder threads at 100 frames/s and decoding at 100: 0.03 core-s a frame on 2 cores.
    assert ceiling_over_bare(100, 100, threads=2, cpus=2) == pytest.approx(2 / 3)
    # A third core takes the decoding: the forward alone sets the pace.
    assert ceiling_over_bare(100, 100, threads=2, cpus=4) == pytest.approx(1.0)
    # One encoder thread beside one decoding thread on 2 cores: the slower of the two.
    assert ceiling_over_bare(100, 50, threads=1, cpus=2) == pytest.approx(0.5)
    assert ceiling_over_bare(100, 400, threads=1, cpus=2) == pytest.approx(1.0)


def test_a_saved_array_is_moved_into_the_cache_as_the_same_bytes(tmp_path):
    meta = {"modality": "depth", "encoder": "x", "source": "sensor", "weights_fingerprint": "",
            "input_size": [1], "dataset_fingerprint": ""}  # fmt: skip
    rng = np.random.default_rng(0)
    feats = rng.standard_normal((6, 3, 2, 2)).astype(np.float16)
    boxes = rng.standard_normal((6, 4)).astype(np.float32)
    index = {"s": [0, 1, 2, 3, 4, 5]}
    plain = write_cache(tmp_path / "plain", {"features": feats, "boxes": boxes}, index, meta)
    joined = np.lib.format.open_memmap(tmp_path / "joined.npy", mode="w+", dtype=feats.dtype,
                                       shape=feats.shape)  # fmt: skip
    joined[:] = feats
    moved = write_cache(tmp_path / "moved", {"features": joined, "boxes": boxes}, index, meta,
                        saved={"features": tmp_path / "joined.npy"})  # fmt: skip
    assert not (tmp_path / "joined.npy").exists()  # moved, not copied
    for name in ("features.npy", "boxes.npy", "meta.json"):
        assert (moved / name).read_bytes() == (plain / name).read_bytes(), name
    np.testing.assert_array_equal(open_cache(moved).features, feats)
    # A saved file that is not the array it stands for is refused.
    np.save(tmp_path / "other.npy", feats[:5])
    with pytest.raises(ValueError, match="not the"):
        write_cache(tmp_path / "bad", {"features": feats}, index, meta,
                    saved={"features": tmp_path / "other.npy"})  # fmt: skip
