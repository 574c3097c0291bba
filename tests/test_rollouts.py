"""Exploration rollouts: policies, LeRobot round-trips, reader checks, workers, MCAP, DVC sharing.

Data are generated here: two tiny-profile scenes (one train, one val) rendered at 32x32, a
24-frame random episode each, recorded once per module through the command line.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml

from pipeline.cli import main
from pipeline.constants import (
    ACTION,
    DONE,
    OBS_DEPTH,
    OBS_INSTANCE,
    OBS_OBJECTS,
    OBS_RGB,
    OBS_SEMANTIC,
    OBS_STATE,
    STATE_KEY,
)
from pipeline.rollouts.policies import POLICIES, moving_actions, states_of

REPO = Path(__file__).resolve().parents[1]
SCENES = ("FloorPlan1", "FloorPlan21")
STEPS = 24
VENV_BIN = Path(os.environ.get("VIRTUAL_ENV", REPO / ".venv")) / "bin"


def tiny_rollouts(root: Path, tiny_scene, record: bool = True) -> dict:
    """A params.yaml under ``root`` whose tiny profile renders 32x32 and records two scenes, their
    store, and (``record``) the recording in ``root/out`` made through the command line."""
    from pipeline.config import load_config
    from pipeline.sim.store import save_scene

    # The tiny profile's resolved sections, as a params file of that profile.
    params = json.loads(json.dumps(load_config("tiny", REPO / "params.yaml").to_dict()))
    tiny = params
    tiny["render"] = {**tiny.get("render", {}), "width": 32, "height": 32}
    tiny["rollouts"] = {
        **tiny.get("rollouts", {}),
        "policy": "random",
        "random_steps": STEPS,
        "scenes": list(SCENES),
        "workers": 1,
        "chunk_frames": 10,  # several chunks per episode, so chunk order matters
    }
    params_path = root / "params.yaml"
    params_path.write_text(yaml.safe_dump(params))
    cfg = load_config("tiny", params_path)
    for sid in SCENES:
        save_scene(tiny_scene(sid), root / "scenes", cfg)
    out = root / "out"
    if record:
        code = main(["rollouts", "--profile", "tiny", "--params", str(params_path),
                     "--scenes", str(root / "scenes"), "--out", str(out)])  # fmt: skip
        assert code == 0
    return {"root": root, "params": params_path, "cfg": cfg, "out": out}


@pytest.fixture(scope="module")
def rollout_env(tmp_path_factory, tiny_scene):
    return tiny_rollouts(tmp_path_factory.mktemp("rollouts"), tiny_scene)


def _cli(env, *argv):
    return main([*argv[:1], "--profile", "tiny", "--params", str(env["params"]), *argv[1:]])


# --- Policies ----------------------------------------------------------------------------------


def test_coverage_visits_every_state(tiny_scene):
    graph = tiny_scene("FloorPlan1").graph
    actions = POLICIES["coverage"](graph, 0, np.random.default_rng(0), None)
    states = states_of(graph, 0, actions)
    assert set(states) == set(range(graph.num_states))
    assert actions[-1] == DONE and DONE not in actions[:-1]
    for s, a, t in zip(states, actions, states[1:], strict=False):
        assert graph.next_state[s, a] == t != s  # every step is a legal move
    # Nearest-unvisited walking should not wander: a small multiple of the state count.
    assert len(states) < 2 * graph.num_states


def test_random_policy_length_and_legality(tiny_scene, tiny_cfg):
    import dataclasses

    from pipeline.rollouts.config import rollouts_config

    graph = tiny_scene("FloorPlan1").graph
    rcfg = dataclasses.replace(rollouts_config(tiny_cfg), random_steps=17)
    actions = POLICIES["random"](graph, 5, np.random.default_rng(1), rcfg)
    assert len(actions) == 17 and actions[-1] == DONE
    states = states_of(graph, 5, actions)
    assert all(a in moving_actions(graph, s) for s, a in zip(states, actions[:-1], strict=False))


def test_rgb_encoder_settings_checked_and_passed_to_lerobot():
    from pipeline.config import ConfigError, build
    from pipeline.rollouts.config import RolloutsConfig
    from pipeline.rollouts.recording import rgb_encoder

    with pytest.raises(ConfigError, match="valid"):
        build(RolloutsConfig, {"rgb_codec": "vp9"}, "rollouts")
    with pytest.raises(ConfigError, match="encoder_threads"):
        build(RolloutsConfig, {"encoder_threads": -1}, "rollouts")
    rcfg = build(RolloutsConfig, {"rgb_codec": "libsvtav1", "rgb_preset": 10}, "rollouts")
    enc = rgb_encoder(rcfg)
    assert (enc.vcodec, enc.preset, enc.crf, enc.g) == ("libsvtav1", 10, rcfg.rgb_crf, 2)
    assert "lp=1" in enc.get_codec_options(rcfg.encoder_threads)["svtav1-params"]


def test_unknown_policy_refused(tiny_cfg):
    from pipeline.config import ConfigError, build
    from pipeline.rollouts.config import RolloutsConfig

    with pytest.raises(ConfigError, match="valid"):
        build(RolloutsConfig, {"policy": "wander"}, "rollouts")
    with pytest.raises(ConfigError, match="unknown setting"):
        build(RolloutsConfig, {"polcy": "random"}, "rollouts")


# --- Round trips -------------------------------------------------------------------------------


@pytest.mark.parametrize("split,scene_id", [("train", "FloorPlan1"), ("val", "FloorPlan21")])
def test_round_trip_against_fresh_render(rollout_env, split, scene_id):
    """Every frame against a fresh render; depth and masks exactly, every pixel: depth is stored
    as whole millimetres, so it reads back as the render rounded to the millimetre."""
    from pipeline.rollouts.frames import depth_millimetres
    from pipeline.rollouts.reader import RolloutDataset

    ds = RolloutDataset(rollout_env["out"] / split)
    assert len(ds) == STEPS and ds.scene_ids == [scene_id]
    scene = ds.scene(scene_id)  # from the dataset's own metadata, no store needed
    renderer = scene.renderer(rollout_env["cfg"].render)
    rgb_err = []
    for i in range(len(ds)):
        x = ds[i]
        s = scene.graph.index(x[STATE_KEY])
        f = renderer.render(*scene.graph.pose(s))
        np.testing.assert_array_equal(x[OBS_SEMANTIC].numpy(), f.semantic)
        np.testing.assert_array_equal(x[OBS_INSTANCE].numpy(), f.instance)
        np.testing.assert_allclose(x[OBS_STATE].numpy(), scene.graph.pose(s))
        depth_mm = x[OBS_DEPTH].numpy()
        assert depth_mm.dtype == np.float32 and depth_mm.shape == (1, *f.depth.shape)
        np.testing.assert_array_equal(depth_mm[0], depth_millimetres(f.depth))
        assert np.abs(depth_mm[0] / 1000.0 - f.depth).max() <= 0.0005 + 1e-6  # half a mm
        rgb = x[OBS_RGB].numpy().transpose(1, 2, 0) * 255
        rgb_err.append(np.abs(rgb - f.rgb).mean())
        n = int(x[f"{OBS_OBJECTS}.count"])
        assert n == len(f.box_instances)
        np.testing.assert_array_equal(x[f"{OBS_OBJECTS}.instance"].numpy()[:n], f.box_instances)
        np.testing.assert_array_equal(x[f"{OBS_OBJECTS}.box"].numpy()[:n], f.boxes)
        np.testing.assert_array_equal(x[f"{OBS_OBJECTS}.pixels"].numpy()[:n], f.pixels)
        assert (x[f"{OBS_OBJECTS}.instance"].numpy()[n:] == -1).all()
        np.testing.assert_array_equal(
            x[f"{OBS_OBJECTS}.visible"].numpy()[:n], scene.visible[s, f.box_instances]
        )
        assert x["task"] == "explore the kitchen"
    assert np.mean(rgb_err) < 12.0  # the RGB codec is lossy; this catches a channel swap


def test_actions_follow_the_states(rollout_env):
    from pipeline.rollouts.reader import RolloutDataset

    ds = RolloutDataset(rollout_env["out"] / "val")
    scene = ds.scene("FloorPlan21")
    keys = [ds[i][STATE_KEY] for i in range(len(ds))]
    actions = [int(ds[i][ACTION]) for i in range(len(ds))]
    assert actions[-1] == DONE
    for k, a, k2 in zip(keys, actions, keys[1:], strict=False):
        assert scene.graph.key(scene.graph.step(scene.graph.index(k), a)) == k2


def test_reader_maps_state_keys_to_frames(rollout_env):
    from pipeline.rollouts.reader import RolloutDataset

    ds = RolloutDataset(rollout_env["out"] / "train")
    table = ds.table
    frames = ds.state_frames("FloorPlan1")
    assert set(frames) == set(table[STATE_KEY])
    for key, i in frames.items():
        assert table[STATE_KEY][i] == key
        assert (table[STATE_KEY][:i] != key).all()  # the first visit
    np.testing.assert_array_equal(ds.scene_frames("FloorPlan1"), np.arange(STEPS))
    with pytest.raises(KeyError, match="not in"):
        ds.scene_frames("FloorPlan2")
    with pytest.raises(KeyError, match="was not recorded"):
        ds.frame_of("FloorPlan1", "99.00|99.00|0|0")
    meta = json.loads((rollout_env["out"] / "manifest.json").read_text())
    assert meta["provenance"]["stage"] == "rollouts"
    assert meta["splits"]["train"]["frames"] == STEPS


def test_read_columns_equals_lerobots_rows(rollout_env):
    """The batched Arrow read (which ``read`` uses for numeric columns too) gives every numeric
    column's values, shapes and dtypes as LeRobot's own item does, for frames in any order and
    repeated; a text column is refused with the method to use, and ``read`` still gives it."""
    import torch

    from pipeline.rollouts.reader import RolloutDataset

    ds = RolloutDataset(rollout_env["out"] / "train")
    features = ds.lerobot.meta.features
    columns = [k for k, f in features.items() if f["dtype"] not in ("video", "string")]
    assert {OBS_DEPTH, OBS_SEMANTIC, f"{OBS_OBJECTS}.box", OBS_STATE} <= set(columns)
    frames = [STEPS - 1, 0, 3, 3, 1]
    got = ds.read_columns(frames, columns)
    for i, row in zip(frames, got, strict=True):
        want = ds[i]  # LeRobot's whole item, formatted row by row
        one = ds.read(i, columns)
        assert row.keys() == one.keys() == set(columns)
        for k in columns:
            assert row[k].dtype == want[k].dtype and row[k].shape == want[k].shape, k
            assert torch.equal(row[k], want[k]) and torch.equal(one[k], want[k]), k
    with pytest.raises(TypeError, match="read\\(\\)"):
        ds.read_columns([0], [STATE_KEY])
    assert ds.read(3, [STATE_KEY, OBS_DEPTH])[STATE_KEY] == ds[3][STATE_KEY]


def _decoded(root: Path) -> list[dict]:
    from pipeline.rollouts.reader import RolloutDataset

    ds = RolloutDataset(root)
    out = []
    for i in range(len(ds)):
        x = ds[i]
        out.append({k: (v.numpy() if hasattr(v, "numpy") else v) for k, v in x.items()})
    return out


@pytest.mark.parametrize("workers", ["0", "2"])
def test_workers_give_identical_datasets(rollout_env, workers):
    """Rendered in the writing process (0), in one render process (the fixture's 1), in two."""
    out2 = rollout_env["root"] / f"out_w{workers}"
    assert _cli(rollout_env, "rollouts", "--scenes", str(rollout_env["root"] / "scenes"),
                "--out", str(out2), "--workers", workers) == 0  # fmt: skip
    for split in ("train", "val"):
        a, b = _decoded(rollout_env["out"] / split), _decoded(out2 / split)
        assert len(a) == len(b)
        for fa, fb in zip(a, b, strict=True):
            assert fa.keys() == fb.keys()
            for k in fa:
                if k == OBS_RGB:
                    assert np.abs(fa[k] - fb[k]).mean() < 1 / 255, k
                else:  # everything else, depth and masks included, exactly
                    np.testing.assert_array_equal(fa[k], fb[k], err_msg=k)
        ea = json.loads((rollout_env["out"] / split / "meta/rollouts.json").read_text())
        eb = json.loads((out2 / split / "meta/rollouts.json").read_text())
        assert ea["episodes"] == eb["episodes"]
    # The number of render processes is not recorded: every file is the same bytes.
    files = sorted(p.relative_to(out2) for p in out2.rglob("*") if p.is_file())
    assert files == sorted(
        p.relative_to(rollout_env["out"]) for p in rollout_env["out"].rglob("*") if p.is_file()
    )
    for f in files:
        assert (out2 / f).read_bytes() == (rollout_env["out"] / f).read_bytes(), f


def test_refuses_to_overwrite(rollout_env, capsys):
    before = sorted(p.name for p in rollout_env["out"].rglob("*"))
    code = _cli(rollout_env, "rollouts", "--scenes", str(rollout_env["root"] / "scenes"),
                "--out", str(rollout_env["out"]))  # fmt: skip
    assert code == 2 and "--overwrite" in capsys.readouterr().err
    assert sorted(p.name for p in rollout_env["out"].rglob("*")) == before


def test_missing_scene_store_is_a_clear_error(rollout_env, capsys):
    code = _cli(rollout_env, "rollouts", "--scenes", str(rollout_env["root"] / "nowhere"),
                "--out", str(rollout_env["root"] / "never"))  # fmt: skip
    assert code == 2 and "dvc repro scenes" in capsys.readouterr().err
    assert not (rollout_env["root"] / "never").exists()


# --- Incomplete or corrupt datasets ------------------------------------------------------------


@pytest.fixture
def rollout_copy(rollout_env, tmp_path):
    dst = tmp_path / "train"
    shutil.copytree(rollout_env["out"] / "train", dst)
    return dst


def test_not_finalised_dataset_is_refused(rollout_copy):
    from pipeline.rollouts.reader import CorruptDatasetError, RolloutDataset

    (rollout_copy / "meta/rollouts.json").unlink()
    with pytest.raises(CorruptDatasetError, match="rollouts.json is missing.*not finalised"):
        RolloutDataset(rollout_copy)


def test_truncated_parquet_names_the_file(rollout_copy):
    from pipeline.rollouts.reader import CorruptDatasetError, RolloutDataset

    f = next((rollout_copy / "data").rglob("*.parquet"))
    f.write_bytes(f.read_bytes()[:-100])  # what a missing finalize() leaves: no footer
    with pytest.raises(CorruptDatasetError, match=str(f.name)):
        RolloutDataset(rollout_copy)


def test_missing_scene_metadata_names_the_file(rollout_copy):
    from pipeline.rollouts.reader import CorruptDatasetError, RolloutDataset

    (rollout_copy / "meta/scenes/FloorPlan1/tables.npz").unlink()
    with pytest.raises(CorruptDatasetError, match="FloorPlan1/tables.npz is missing"):
        RolloutDataset(rollout_copy)


def test_frame_count_mismatch_is_refused(rollout_copy):
    from pipeline.rollouts.reader import CorruptDatasetError, RolloutDataset

    info_path = rollout_copy / "meta/info.json"
    info = json.loads(info_path.read_text())
    info["total_frames"] += 1
    info_path.write_text(json.dumps(info))
    with pytest.raises(CorruptDatasetError, match="total_frames"):
        RolloutDataset(rollout_copy)


# --- MCAP ----------------------------------------------------------------------------------------


def test_mcap_export_reads_back(rollout_env, tmp_path):
    from mcap.reader import make_reader

    out = tmp_path / "ep.mcap"
    assert main(["export-mcap", str(rollout_env["out"] / "train"), "--episode", "0",
                 "--out", str(out)]) == 0  # fmt: skip
    with out.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.name for s in summary.schemas.values()}
        counts = {}
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            json.loads(message.data)
    assert schemas == {"foxglove.CompressedImage", "foxglove.RawImage",
                       "foxglove.FrameTransform", "foxglove.ImageAnnotations"}  # fmt: skip
    assert counts == {"/map": 1, "/camera/rgb": STEPS, "/camera/semantic": STEPS,
                      "/camera/depth": STEPS, "/camera/objects": STEPS, "/tf": 2 * STEPS}  # fmt: skip


# --- DVC -------------------------------------------------------------------------------------------


def test_dvc_stage_declared():
    stage = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]["rollouts"]
    assert "python -m pipeline rollouts" in stage["cmd"]
    code = {f"pipeline/rollouts/{m}.py" for m in ("writer", "encoder", "stats", "policies")}
    assert {"datasets/scenes", *code} <= set(stage["deps"])
    # Every rollouts setting but the number of render processes, which changes no byte.
    assert {"rollouts.policy", "rollouts.seed", "rollouts.rgb_codec"} <= set(stage["params"])
    assert "rollouts" not in stage["params"] and "rollouts.workers" not in stage["params"]
    assert stage["outs"] == ["datasets/rollouts"]


def _run(cwd: Path, *cmd: str) -> str:
    env = {**os.environ, "DVC_NO_ANALYTICS": "1", "GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t",
           "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t"}  # fmt: skip
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, f"{cmd}: {r.stdout}\n{r.stderr}"
    return r.stdout


def test_dvc_push_pull_between_clones(rollout_env, tmp_path):
    """A second clone gets the datasets from a directory remote: no simulator, no rendering."""
    from pipeline.rollouts.reader import RolloutDataset

    dvc = str(VENV_BIN / "dvc")
    a, b, remote = tmp_path / "a", tmp_path / "b", tmp_path / "remote"
    a.mkdir()
    _run(a, "git", "init", "-q")
    _run(a, dvc, "init", "-q")
    _run(a, dvc, "config", "core.analytics", "false")
    shutil.copytree(rollout_env["out"], a / "datasets" / "rollouts")
    _run(a, dvc, "add", "-q", "datasets/rollouts")
    _run(a, dvc, "remote", "add", "-d", "shared", str(remote))
    _run(a, "git", "add", "-A")
    _run(a, "git", "commit", "-q", "-m", "rollouts")
    _run(a, dvc, "push", "-q")
    _run(tmp_path, "git", "clone", "-q", str(a), str(b))
    assert not (b / "datasets" / "rollouts").exists()
    _run(b, dvc, "pull", "-q")
    ds = RolloutDataset(b / "datasets" / "rollouts" / "train")
    assert len(ds) == STEPS and ds.scene("FloorPlan1").graph.num_states > 0
    x = ds[3]
    y = RolloutDataset(rollout_env["out"] / "train")[3]
    np.testing.assert_array_equal(x[OBS_INSTANCE].numpy(), y[OBS_INSTANCE].numpy())
