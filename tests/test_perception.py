"""The perception stage and the estimated modalities: networks, ground-truth targets, metrics
against hand-made perfect and wrong predictions, the stage end to end on a recorded split (with
resume after an interruption), and the encoders that run its checkpoints."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
import yaml

from featurize import registry
from featurize.encoders import build_encoder, fingerprint_of
from perception import models, stage
from perception.config import PerceptionConfig
from perception.data import Frames, augment, detection_targets, flip_targets
from pipeline.cli import main
from pipeline.config import ConfigError
from pipeline.constants import CLASS_INDEX, CLASSES

REPO = Path(__file__).resolve().parents[1]
SCENES = ("FloorPlan1", "FloorPlan21", "FloorPlan26")  # one train, one val, one test scene


def small_cfg(**kw) -> PerceptionConfig:
    base = dict(segmentation_steps=2, depth_steps=2, detection_steps=2, batch_size=2,
                backbone_weights="random", eval_frames=6, min_box_pixels=1)  # fmt: skip
    return PerceptionConfig(**{**base, **kw})


def hand_frames(n: int = 3, size: int = 64) -> Frames:
    g = torch.Generator().manual_seed(0)
    semantic = torch.randint(0, len(CLASSES), (n, size, size), dtype=torch.uint8, generator=g)
    cls = torch.full((n, 4), -1, dtype=torch.long)
    box = torch.zeros(n, 4, 4)
    pixels = torch.zeros(n, 4, dtype=torch.long)
    cls[:, 0], box[:, 0], pixels[:, 0] = CLASS_INDEX["Toaster"], torch.tensor([4.0, 6, 20, 30]), 200
    cls[:, 1], box[:, 1], pixels[:, 1] = CLASS_INDEX["Wall"], torch.tensor([0.0, 0, 64, 20]), 900
    cls[:, 2], box[:, 2], pixels[:, 2] = CLASS_INDEX["Mug"], torch.tensor([40.0, 40, 42, 41]), 2
    return Frames(
        rgb=torch.randint(0, 256, (n, 3, size, size), dtype=torch.uint8, generator=g),
        semantic=semantic,
        depth=torch.rand(n, size, size, generator=g) * 4 + 0.5,
        cls=cls,
        box=box,
        pixels=pixels,
        fingerprint="hand",
    )


# --- Networks ----------------------------------------------------------------------------------


def test_trunk_strides_and_network_shapes():
    trunk = models.LiteTrunk("random")
    f = trunk(torch.rand(2, 3, 64, 96))
    assert sorted(f) == [2, 4, 8, 16, 32]
    for s, x in f.items():
        assert x.shape[-2:] == (64 // s, 96 // s) and x.shape[1] == trunk.channels[s]
    x = torch.rand(2, 3, 64, 64)
    seg = models.build("segmentation", {}, "random").eval()
    assert seg(x).shape == (2, len(CLASSES), 64, 64)
    depth = models.build("depth", {}, "random").eval()(x)
    assert depth.shape == (2, 1, 64, 64)
    assert depth.min() >= models.MIN_DEPTH - 1e-4 and depth.max() <= models.MAX_DEPTH + 1e-3
    det = models.detector(size=64, weights="random").eval()
    out = det(list(x))
    assert len(out) == 2 and set(out[0]) == {"boxes", "labels", "scores"}


def test_separable_roi_align_matches_torchvision():
    from torchvision.ops import MultiScaleRoIAlign

    g = torch.Generator().manual_seed(0)
    x = torch.randn(3, 5, 16, 12, generator=g, requires_grad=True)
    # Boxes inside, across and beyond the map's edges, thinner than a feature pixel, and an image
    # with no boxes; the map is stride 8 of a 128 x 96 image.
    corner = torch.rand(3, 24, 2, generator=g) * torch.tensor([120.0, 150]) - 12
    size = torch.rand(3, 24, 2, generator=g) * 70 + 0.05
    boxes = list(torch.cat([corner, corner + size], -1))
    boxes[1] = boxes[1][:0]
    boxes[2][0] = torch.tensor([90.0, 120, 96, 128])  # at the bottom-right border
    shapes = [(128, 96)] * 3
    want = MultiScaleRoIAlign(["0"], 7, 2)({"0": x}, boxes, shapes)
    got = models.SeparableRoIAlign("0", 7, 2)({"0": x}, boxes, shapes)
    assert got.shape == want.shape == (48, 5, 7, 7)
    torch.testing.assert_close(got, want, rtol=0, atol=1e-5)
    grad = torch.randn(want.shape, generator=g)
    (want_grad,) = torch.autograd.grad(want, x, grad)
    (got_grad,) = torch.autograd.grad(got, x, grad)
    torch.testing.assert_close(got_grad, want_grad, rtol=0, atol=1e-4)


def test_checkpoint_round_trip_and_refusals(tmp_path):
    torch.manual_seed(0)
    net = models.build("segmentation", {"width": 32}, "random").eval()
    path = tmp_path / "seg.pt"
    path.write_bytes(models.save(net, {"input_size": [64, 64]}))
    back = models.load(path, "segmentation")
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        assert torch.equal(net(x), back(x))
    assert models.record_of(path) == {"input_size": [64, 64]}
    with pytest.raises(models.CheckpointError, match="'segmentation' network, not a 'depth'"):
        models.load(path, "depth")
    with pytest.raises(FileNotFoundError, match="dvc repro perception"):
        models.load(tmp_path / "none.pt", "depth")
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(models.CheckpointError, match="not a perception checkpoint"):
        models.load(tmp_path / "bad.pt", "depth")


def test_config_refuses_bad_values():
    with pytest.raises(ConfigError, match="perception.tasks"):
        PerceptionConfig(tasks=("segmentation", "flow"))
    with pytest.raises(ConfigError, match="precision"):
        PerceptionConfig(precision="int8")
    with pytest.raises(ConfigError, match="detection_steps"):
        PerceptionConfig(detection_steps=0)


# --- Targets and augmentation ------------------------------------------------------------------


def test_detection_targets_keep_detected_classes_with_enough_pixels():
    f = hand_frames()
    (t,) = detection_targets(f, torch.tensor([0]), min_pixels=16)
    # The wall is the room's shell, the mug has 2 visible pixels: only the toaster is a target.
    assert t["boxes"].tolist() == [[4.0, 6.0, 20.0, 30.0]]
    assert t["labels"].tolist() == [models.DETECTION_CLASSES.index("Toaster") + 1]
    (t,) = detection_targets(f, torch.tensor([1]), min_pixels=1)
    assert len(t["labels"]) == 2  # the mug too, never the wall
    assert "Wall" not in models.DETECTION_CLASSES and "Toaster" in models.DETECTION_CLASSES


def test_flips_mirror_images_and_boxes_alike():
    f = hand_frames(2)
    flips = torch.tensor([True, False])
    x = augment(f.rgb[:2], flips, torch.ones(2, 3))
    assert torch.allclose(x[0], f.rgb[0].flip(-1).float() / 255)
    assert torch.allclose(x[1], f.rgb[1].float() / 255)
    t = flip_targets(detection_targets(f, torch.tensor([0, 1]), 16), flips, 64)
    assert t[0]["boxes"].tolist() == [[44.0, 6.0, 60.0, 30.0]]
    assert t[1]["boxes"].tolist() == [[4.0, 6.0, 20.0, 30.0]]


# --- Metrics -----------------------------------------------------------------------------------


class Oracle(torch.nn.Module):
    """Gives the ground truth of ``frames`` (in order, batch after batch), or a wrong answer."""

    def __init__(self, task, frames, wrong=False):
        super().__init__()
        self.task, self.frames, self.wrong, self.at = task, frames, wrong, 0

    def forward(self, x):
        n = len(x)
        rows = torch.arange(self.at, self.at + n)
        self.at += n
        f = self.frames
        if self.task == "segmentation":
            y = f.semantic[rows].long()
            y = (y + 1) % len(CLASSES) if self.wrong else y
            return torch.nn.functional.one_hot(y, len(CLASSES)).permute(0, 3, 1, 2).float()
        if self.task == "depth":
            return (f.depth[rows] * (2.0 if self.wrong else 1.0))[:, None]
        out = []
        for t in detection_targets(f, rows, 1):  # small_cfg().min_box_pixels
            boxes = t["boxes"] + (30.0 if self.wrong else 0.0)
            out.append({"boxes": boxes, "labels": t["labels"], "scores": torch.ones(len(boxes))})
        return out


@pytest.mark.parametrize("task", ["segmentation", "depth", "detection"])
def test_metrics_of_perfect_and_wrong_predictions(task):
    f = hand_frames()
    cfg = small_cfg()
    perfect = stage.score(task, Oracle(task, f), f, cfg, torch.device("cpu"))
    wrong = stage.score(task, Oracle(task, f, wrong=True), f, cfg, torch.device("cpu"))
    if task == "segmentation":
        assert perfect["miou"] == pytest.approx(1.0) and perfect["pixel_accuracy"] == 1.0
        assert wrong["miou"] == 0.0 and wrong["pixel_accuracy"] == 0.0
    elif task == "depth":
        assert perfect["absrel"] == pytest.approx(0.0, abs=1e-6) and perfect["delta_1.25"] == 1
        assert wrong["absrel"] == pytest.approx(1.0) and wrong["delta_1.25"] == 0.0
        assert wrong["rmse"] == pytest.approx(float(f.depth.pow(2).mean().sqrt()), rel=1e-4)
    else:
        assert perfect["map_50"] == pytest.approx(1.0) and perfect["map"] == pytest.approx(1.0)
        assert wrong["map_50"] == 0.0


# --- The stage ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def split_env(tmp_path_factory, tiny_scene):
    """Three tiny scenes recorded as train, val and test splits (a 12-frame random walk each)."""
    from pipeline.config import load_config
    from pipeline.sim.store import save_scene

    root = tmp_path_factory.mktemp("perception")
    params = json.loads(json.dumps(load_config("tiny", REPO / "params.yaml").to_dict()))
    params["rollouts"] = {**params["rollouts"], "policy": "random", "random_steps": 12,
                          "scenes": list(SCENES), "workers": 0}  # fmt: skip
    params["perception"] = {"segmentation_steps": 2, "depth_steps": 2, "detection_steps": 2,
                            "batch_size": 2, "backbone_weights": "random", "eval_frames": 6,
                            "min_box_pixels": 4}  # fmt: skip
    params_path = root / "params.yaml"
    params_path.write_text(yaml.safe_dump(params))
    cfg = load_config("tiny", params_path)
    for sid in SCENES:
        save_scene(tiny_scene(sid), root / "scenes", cfg)
    argv = ["--profile", "tiny", "--params", str(params_path)]
    assert main(["rollouts", *argv, "--scenes", str(root / "scenes"), "--out", str(root / "rollouts")]) == 0  # fmt: skip
    return {"root": root, "argv": argv}


def _run(env, out: Path) -> int:
    return main(["perception", *env["argv"], "--rollouts", str(env["root"] / "rollouts"),
                 "--out", str(out / "perception"), "--metrics", str(out / "metrics.json"),
                 "--plots", str(out / "plots")])  # fmt: skip


def test_stage_writes_checkpoints_metrics_and_pictures(split_env, tmp_path):
    assert _run(split_env, tmp_path) == 0
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert set(metrics) == {"segmentation", "depth", "detection"}
    for task, m in metrics.items():
        assert m["steps"] == 2 and {"val", "test"} <= set(m)
        record = models.record_of(tmp_path / "perception" / f"{task}.pt")
        assert record["input_size"] == [64, 64] and record["task"] == task
        assert record["train_fingerprint"] and record["stage"] == "perception"
        assert (tmp_path / "plots" / f"{task}.png").stat().st_size > 1000
        models.load(tmp_path / "perception" / f"{task}.pt", task)
    assert {"miou", "pixel_accuracy"} <= set(metrics["segmentation"]["test"])
    assert {"absrel", "rmse", "delta_1.25"} <= set(metrics["depth"]["val"])
    assert {"map_50", "map"} <= set(metrics["detection"]["test"])
    assert (tmp_path / "plots" / "losses.png").exists()
    assert not (tmp_path / "perception.partial").exists()
    # The same inputs give the same checkpoint bytes (DVC can skip the stage).
    again = tmp_path / "again"
    assert _run(split_env, again) == 0
    for task in metrics:
        name = f"{task}.pt"
        assert (again / "perception" / name).read_bytes() == (
            tmp_path / "perception" / name
        ).read_bytes()


def test_an_interrupted_stage_keeps_the_networks_it_finished(split_env, tmp_path, monkeypatch):
    real_picture, real_fit, trained = stage.picture, stage.fit, []

    def picture(task, *a, **kw):
        if task == "depth":  # killed after the depth network was saved
            raise KeyboardInterrupt
        return real_picture(task, *a, **kw)

    monkeypatch.setattr(stage, "picture", picture)
    with pytest.raises(KeyboardInterrupt):
        _run(split_env, tmp_path)
    assert not (tmp_path / "perception").exists()
    monkeypatch.setattr(stage, "picture", real_picture)
    monkeypatch.setattr(stage, "fit", lambda task, *a: trained.append(task) or real_fit(task, *a))
    assert _run(split_env, tmp_path) == 0
    assert trained == ["detection"]  # segmentation and depth were taken from the partial folder
    assert sorted(p.name for p in (tmp_path / "perception").iterdir()) == [
        "depth.pt", "detection.pt", "meta.json", "segmentation.pt"]  # fmt: skip


# --- The estimated modalities' encoders --------------------------------------------------------


def test_estimated_modalities_share_their_twins_layout_and_inputs():
    assert registry.input_cache("est_region_feature") == "est_region"
    assert registry.input_cache("region_feature") == "region"
    assert registry.input_cache("est_segmentation") == "est_segmentation"
    for est, twin in (("est_segmentation", "segmentation"), ("est_depth", "depth"),
                      ("est_region", "region")):  # fmt: skip
        assert registry.load(est).layout == registry.load(twin).layout
        heads = {i.removeprefix("est_") for i in registry.load(est).processors}
        assert heads <= set(registry.load(twin).processors)


def test_encoders_run_their_checkpoint_at_its_size(tmp_path):
    torch.manual_seed(0)
    net = models.build("segmentation", {}, "random").eval()
    path = tmp_path / "segmentation.pt"
    path.write_bytes(models.save(net, {"input_size": [48, 48]}))
    spec = registry.load("est_segmentation").settings(weights=str(path), grid=7)
    enc = build_encoder("est_segmentation", spec)
    assert enc.weights_fingerprint == fingerprint_of(path)
    assert enc.input_size == [48, 48]
    rgb = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    out = enc({"rgb": rgb})["features"]
    assert out.shape == (2, len(CLASSES), 7, 7)
    # Class probabilities averaged over cells: every cell sums to one.
    assert torch.allclose(out.sum(1), torch.ones(2, 7, 7), atol=1e-5)
    x = torch.nn.functional.interpolate(rgb.permute(0, 3, 1, 2).float() / 255, size=(48, 48),
                                        mode="bilinear", antialias=True)  # fmt: skip
    with torch.no_grad():
        want = torch.nn.functional.adaptive_avg_pool2d(net(x).softmax(1), 7)
    assert torch.allclose(out, want, atol=1e-5)
    wrong = registry.load("est_depth").settings(weights=str(path))
    with pytest.raises(models.CheckpointError, match="not a 'depth'"):
        build_encoder("est_depth", wrong)
    with pytest.raises(FileNotFoundError, match="dvc repro perception"):
        registry.load("est_region").encoder_class(spec).weights_path(
            registry.load("est_region").settings(weights="pretrained")
        )


def test_featurize_stages_depend_on_their_checkpoint():
    from pipeline.config import compose
    from pipeline.dvcgen import expanded, stages

    dvc = expanded({"stages": stages(compose("estimated", REPO / "conf"))})
    assert "datasets/perception/segmentation.pt" in dvc["featurize@est_segmentation"]["deps"]
    assert "datasets/perception/detection.pt" in dvc["featurize@est_region"]["deps"]
    assert not any(
        d.startswith("datasets/perception") for d in dvc["featurize@segmentation"]["deps"]
    )
    assert "datasets/perception" in dvc["perception"]["outs"]


def test_the_attention_picture_finds_an_estimated_region_input():
    from evaluate.attention import attention_input
    from featurize.modalities.region import RegionProcessor

    with_att, without = RegionProcessor(8, attention=True), RegionProcessor(8, attention=False)
    assert attention_input({"rgb": None, "region_attention": with_att}) == (
        "region_attention", "region")  # fmt: skip
    assert attention_input({"est_region_attention": with_att}) == (
        "est_region_attention", "est_region")  # fmt: skip
    assert attention_input({"region_feature": without}) is None


def test_dvc_yaml_lists_the_pictures_of_the_networks_trained():
    from pipeline.config import compose
    from pipeline.dvcgen import expanded, stages

    params = compose("estimated", REPO / "conf")
    params["perception"] = {**params["perception"], "tasks": ["segmentation"]}
    dvc = expanded({"stages": stages(params)})
    plots = [next(iter(p)) for p in dvc["perception"]["plots"]]
    assert plots == ["reports/perception/segmentation.png", "reports/perception/losses.png"]
    assert "reports/perception/depth.png" not in dvc["report"]["deps"]


def test_the_perception_stage_runs_only_where_an_estimated_modality_is_featurized():
    from pipeline.config import compose
    from pipeline.dvcgen import expanded, stages

    for profile in ("default", "tiny"):
        dvc = expanded({"stages": stages(compose(profile, REPO / "conf"))})
        assert "perception" not in dvc
        assert not any(n.startswith("featurize@est_") for n in dvc)
        assert "--perception" not in dvc["report"]["cmd"]
        assert not any(d.startswith("reports/perception") for d in dvc["report"]["deps"])
    params = compose("tiny", REPO / "conf")
    params["train"]["variants"] = [*params["train"]["variants"], "est_segmentation"]
    dvc = expanded({"stages": stages(params)})
    assert dvc["featurize@est_segmentation"]["deps"].count("datasets/perception/segmentation.pt")
    assert "datasets/perception" in dvc["perception"]["outs"]
    assert "--perception reports/perception" in dvc["report"]["cmd"]
    assert "reports/perception/metrics.json" in dvc["report"]["deps"]
