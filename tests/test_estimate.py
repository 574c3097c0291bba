"""``python -m pipeline estimate``: the printed table and the JSON object agree with themselves,
scale with the profile's units, and reproduce the default profile's measured stage times."""

from __future__ import annotations

import contextlib
import functools
import io
import json
import math
from pathlib import Path

import pytest

from pipeline.cli import main

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"


@functools.cache
def _run(*args: str) -> tuple[dict, str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert main(["estimate", "--params", str(PARAMS), "--json", *args]) == 0
    text = out.getvalue().strip().splitlines()
    return json.loads(text[-1]), "\n".join(text[:-1])


def estimate(*args: str) -> dict:
    return _run(*args)[0]


def stage(est: dict, name: str) -> dict:
    return next(s for s in est["stages"] if s["stage"] == name)


@pytest.mark.parametrize("profile", ["tiny", "default", "paper"])
def test_fields_are_consistent(profile):
    est, text = _run("--profile", profile)
    assert est["profile"] == profile and list(est["columns"]) == ["cpu", "gpu1", "gpu8"]
    names = [s["stage"] for s in est["stages"]]
    assert names[:2] == ["scenes", "rollouts"] and names[-1] == "report"
    assert {f"featurize@{m}" for m in ("rgb", "segmentation", "depth", "region")} <= set(names)
    for c in est["columns"]:
        times = [s["time_s"][c] for s in est["stages"]]
        assert all(math.isfinite(x) and x >= 0 for x in times)
        assert est["total"]["time_s"][c] == pytest.approx(sum(times))
    assert est["total"]["disk_bytes"] == sum(s["disk_bytes"] for s in est["stages"])
    assert est["total"]["peak_memory_bytes"] == max(s["peak_memory_bytes"] for s in est["stages"])
    for s in [*est["stages"], est["total"]]:  # more GPUs never take longer
        assert s["time_s"]["gpu8"] <= s["time_s"]["gpu1"] * (1 + 1e-9), s.get("stage")
    # The human table: one row per stage and the total, then the paragraph and assumptions.
    assert text.startswith("| stage | units | this CPU, 2 cores | 1 GPU, 16 cores | 8 GPUs")
    assert sum(line.startswith("| ") for line in text.splitlines()) == len(names) + 2
    assert f"Profile `{profile}`" in text and "\nAssumptions:\n- " in text
    assert all(k in est["assumptions"] for k in ("node", "gpu train a3c", "gpu evaluate"))


def test_units_follow_the_config():
    tiny, paper = estimate("--profile", "tiny"), estimate("--profile", "paper")
    assert tiny["units"]["scenes"] == {"train": 4, "val": 4, "test": 4}
    assert paper["units"]["scenes"] == {"train": 80, "val": 20, "test": 20}
    # tiny: random walks of 40 frames, max_frames 48 rows per split, 64x64 frames
    assert sum(tiny["units"]["frames"].values()) == 12 * 40
    assert all(r == 48 for r in tiny["units"]["featurize"]["rgb"]["rows"].values())
    # paper: coverage of every state; ResNet-18's 512x7x7 map in float16
    rgb = paper["units"]["featurize"]["rgb"]
    assert rgb["key"] == "resnet18/float32" and rgb["bytes_per_row"] == 512 * 49 * 2
    assert rgb["rows"]["train"] == pytest.approx(paper["units"]["states"]["train"])
    assert stage(paper, "featurize@rgb")["disk_bytes"] == pytest.approx(
        sum(rgb["rows"].values()) * rgb["bytes_per_row"], rel=1e-6
    )
    assert paper["units"]["states_per_scene"] > 3 * tiny["units"]["states_per_scene"] / 2
    assert paper["units"]["eval_episodes"] == 1000 and len(paper["units"]["runs"]) >= 8


def test_doubling_training_episodes_doubles_training_time():
    base = estimate("--profile", "paper")
    more = estimate("--profile", "paper", "train.episodes=12000000")
    for c in base["columns"]:
        ratio = stage(more, "train")["time_s"][c] / stage(base, "train")["time_s"][c]
        assert 1.9 < ratio < 2.05, (c, ratio)
        assert stage(more, "rollouts")["time_s"][c] == stage(base, "rollouts")["time_s"][c]


def test_more_scenes_give_more_frames_and_rows():
    base = estimate("--profile", "default")
    more = estimate("--profile", "default", "scenes.train_per_room_type=8")
    assert more["units"]["scenes"]["train"] == 2 * base["units"]["scenes"]["train"] == 32
    assert sum(more["units"]["frames"].values()) > sum(base["units"]["frames"].values())
    for name in ("scenes", "rollouts", "featurize@rgb", "featurize@region"):
        assert stage(more, name)["time_s"]["cpu"] > stage(base, name)["time_s"]["cpu"]
        assert stage(more, name)["disk_bytes"] > stage(base, name)["disk_bytes"]
    bigger = estimate("--profile", "default", "render.width=256", "render.height=256")
    assert stage(bigger, "rollouts")["time_s"]["cpu"] == pytest.approx(
        4 * stage(base, "rollouts")["time_s"]["cpu"]
    )
    larger = estimate("--profile", "default", "scenes.size_scale=1.0")
    assert larger["units"]["states_per_scene"] == pytest.approx(4082, rel=1e-3)


def test_default_reproduces_its_measured_stage_times():
    """The training costs were fitted to the committed run of the default profile (4 training
    scenes per room type, five rows: 4.3 / 4.8 / 4.6 / 4.9 / 6.5 min, 25.1 in all; about 56.5
    minutes of `dvc repro`): its estimate is that run."""
    est = estimate("--profile", "default")
    minutes = {s["stage"]: s["time_s"]["cpu"] / 60 for s in est["stages"]}
    assert len(est["units"]["runs"]) == 5
    assert minutes["train"] == pytest.approx(25.1, rel=0.05)
    assert minutes["commands"] == pytest.approx(1.7, rel=0.05)
    assert minutes["featurize@rgb"] == pytest.approx(4.0, rel=0.1)
    assert "perception" not in minutes  # no row reads an estimated modality
    assert est["total"]["time_s"]["cpu"] / 60 == pytest.approx(56.5, rel=0.1)
    # A sixth row costs one more run at the fitted rates.
    six = estimate("--profile", "default", "train.variants=[baseline,segmentation,"
                   "region_feature,region_attention,segmentation_region,region_proposal]")  # fmt: skip
    extra = {s["stage"]: s["time_s"]["cpu"] / 60 for s in six["stages"]}["train"] - minutes["train"]
    assert 4.0 < extra < 6.5


def test_the_keyword_classifier_stage_is_its_measured_time():
    """The default's speech_keywords stage: 9.6 min to synthesise and encode 8,000 commands,
    4.7 min to train 12 epochs."""
    est = estimate("--profile", "default")
    minutes = {s["stage"]: s["time_s"]["cpu"] / 60 for s in est["stages"]}
    assert minutes["speech_keywords"] == pytest.approx(14.3, rel=0.05)
    half = estimate("--profile", "default", "speech.keyword_clips=4000")
    assert {s["stage"]: s["time_s"]["cpu"] / 60 for s in half["stages"]}[
        "speech_keywords"
    ] == pytest.approx(7.15, rel=0.05)


def test_the_estimated_profile_adds_the_perception_stage():
    """Its steps' costs were measured in the estimated profile's run (README, Estimated
    modalities): segmentation 3.7 min, depth 3.4, detection about 2.2 at the measured rate,
    frames read in about 1.7 min, scoring and pictures about 1."""
    est = estimate("--profile", "estimated")
    minutes = {s["stage"]: s["time_s"]["cpu"] / 60 for s in est["stages"]}
    assert minutes["perception"] == pytest.approx(12.0, rel=0.1)
    assert {"featurize@est_segmentation", "featurize@est_region"} <= set(minutes)


def test_gpu_columns_and_cores():
    est = estimate("--profile", "default", "--gpus", "2", "4", "--cpu-cores", "8")
    assert est["columns"] == {
        "cpu": "this CPU, 2 cores",
        "gpu2": "2 GPUs, 16 cores",
        "gpu4": "4 GPUs, 32 cores",
    }
    assert est["total"]["time_s"]["gpu4"] <= est["total"]["time_s"]["gpu2"]


def test_bad_input_is_refused(capsys):
    assert main(["estimate", "--params", str(PARAMS), "--profile", "papr"]) == 2
    assert "unknown profile 'papr'" in capsys.readouterr().err
    assert main(["estimate", "--params", str(PARAMS), "--profile", "tiny", "train.episodez=3"]) == 2
    assert "train.episodez" in capsys.readouterr().err
    args = ["--profile", "tiny", "scenes.train_per_room_type=40"]
    assert main(["estimate", "--params", str(PARAMS), *args]) == 2
    err = capsys.readouterr().err  # names the composition, not a temporary file
    assert "tiny scenes.train_per_room_type=40: " in err and "/tmp" not in err
    with pytest.raises(SystemExit):
        main(["estimate", "--params", str(PARAMS), "--gpus", "0"])


def test_inputs_cost_their_processors_flops():
    """A row's inputs beyond the baseline's cost their processors' counted FLOPs: the default's
    depth row (``depth_native`` over its 64x64 map: 3x3 convs 1->16->32->64 at 31, 15, 7
    pixels a side) more than the baseline, Table I's stack over the 384x512 upsampled map more
    again."""
    runs = {}
    for name, extra in (("baseline", []), ("depth", []),
                        ("table_i", ["variants.depth.inputs=[rgb,depth]"])):  # fmt: skip
        variant = "baseline" if name == "baseline" else "depth"
        est = estimate("--profile", "default", f"train.variants=[{variant}]", *extra)
        runs[name] = (est["units"]["runs"][0], stage(est, "train")["time_s"]["cpu"])
    macs = 31**2 * 16 * 9 + 15**2 * 32 * 16 * 9 + 7**2 * 64 * 32 * 9
    assert runs["baseline"][0]["extra_flops_per_state"] == 0
    assert runs["depth"][0]["extra_flops_per_state"] == pytest.approx(2 * macs)
    assert (
        runs["table_i"][0]["extra_flops_per_state"] > 3 * runs["depth"][0]["extra_flops_per_state"]
    )
    assert runs["baseline"][1] < runs["depth"][1] < runs["table_i"][1]
    # The time added is linear in the FLOPs added.
    added = {k: runs[k][1] - runs["baseline"][1] for k in ("depth", "table_i")}
    flops = {k: runs[k][0]["extra_flops_per_state"] for k in added}
    assert added["table_i"] / added["depth"] == pytest.approx(flops["table_i"] / flops["depth"])
