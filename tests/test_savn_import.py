"""SAVN's release format in, this pipeline's training inputs out.

The fixture release is written here with h5py from tiny-profile scenes of the simulator
(bathrooms: one train, one val, one test scene): ``export-savn``'s JSON files, ``images.hdf5``
from renders, ``resnet18_featuremap.hdf5`` from a stand-in rgb cache (float16 values, so the
float16 cache the import writes must hold them exactly), ``glove_map300d.hdf5`` and episode
pickles pickled as SAVN's are (its ``ThorAgentState`` class name, torch tensors). The quirks of
the real release are in it: one scene has ``metadata.json`` instead of
``visible_object_map.json``, one has no images, one keeps its graph's edges under ``edges``
rather than ``links``, one is named ``FloorPlanN_physics``, and one stores its maps as
(1, 512, 7, 7). As in SAVN's files, the test episodes include some in a scene that this
project's numbering calls val (SAVN's val scenes are the odd-numbered 21..29, test the even).
"""

from __future__ import annotations

import json
import os
import pickle
import shutil
from pathlib import Path

import h5py
import networkx as nx
import numpy as np
import pytest
import torch
import yaml

PARAMS = Path(__file__).resolve().parents[1] / "params.yaml"

SCENES = {"train": "FloorPlan401", "val": "FloorPlan421", "test": "FloorPlan426"}
FEATURE_STATES = 24  # feature maps (and images) per scene, spread over its states
NO_IMAGES = "FloorPlan421"
METADATA_JSON = "FloorPlan421"
EDGES_KEY = "FloorPlan426"
PHYSICS_SUFFIX = "FloorPlan401"
BATCHED_MAPS = "FloorPlan421"


class ThorAgentState:
    """Pickled under SAVN's module path (see ``savn_pickle``)."""

    def __init__(self, x, y, z, rotation, horizon):
        self.x, self.y, self.z, self.rotation, self.horizon = x, y, z, rotation, horizon


def savn_pickle(obj) -> bytes:
    """``obj`` pickled as SAVN's files are: protocol 3, the agent state under its SAVN name."""
    data = pickle.dumps(obj, protocol=3)
    ours = f"c{ThorAgentState.__module__}\n{ThorAgentState.__qualname__}\n".encode()
    return data.replace(ours, b"cdatasets.offline_controller_with_small_rotation\nThorAgentState\n")


@pytest.fixture(scope="module")
def params(tmp_path_factory):
    """The tiny profile with bathrooms only and the rgb modality from SAVN's feature maps."""
    from pipeline.config import compose

    p = compose("tiny", PARAMS.parent / "conf")
    p["scenes"] = {**p["scenes"], "room_types": ["bathroom"]}
    p["featurize"] = {
        **p["featurize"],
        "rgb": {"source": "model", "encoder": "savn_resnet18", "weights": "savn_release"},
    }
    path = tmp_path_factory.mktemp("params") / "params.yaml"
    path.write_text(yaml.safe_dump(p))
    return path


@pytest.fixture(scope="module")
def cfg(params):
    from pipeline.config import load_config

    return load_config("tiny", params)


@pytest.fixture(scope="module")
def ours(cfg):
    """The simulator's scenes, the states with features, their feature maps and images."""
    from pipeline.sim.scene import generate_scene

    out = {}
    for split, sid in SCENES.items():
        scene = generate_scene(sid, cfg)
        states = np.unique(np.linspace(0, scene.graph.num_states - 1, FEATURE_STATES).astype(int))
        rng = np.random.default_rng(len(out))
        maps = rng.standard_normal((len(states), 512, 7, 7)).astype(np.float16)
        renderer = scene.renderer(cfg.render)
        images = np.stack([renderer.render(*scene.graph.pose(int(s))).rgb for s in states])
        out[sid] = {
            "scene": scene,
            "split": split,
            "states": states,
            "maps": maps,
            "images": images,
        }
    return out


def write_release(root: Path, ours: dict, cfg) -> Path:
    offline = root / "data" / "thor_offline_data"
    for sid, o in ours.items():
        scene, keys = o["scene"], o["scene"].graph.keys()
        folder = offline / (f"{sid}_physics" if sid == PHYSICS_SUFFIX else sid)
        scene.export_savn(folder)
        if sid == METADATA_JSON:  # AI2-THOR's metadata per state instead of the object map
            vis = json.loads((folder / "visible_object_map.json").read_text())
            (folder / "visible_object_map.json").unlink()
            seen = {k: set(v) for k, v in vis.items()}
            meta = {
                key: {
                    "objects": [{"objectId": oid, "visible": key in s} for oid, s in seen.items()]
                }
                for key in keys
            }
            (folder / "metadata.json").write_text(json.dumps(meta))
        if sid == EDGES_KEY:  # networkx >= 3.6 writes "edges"
            data = nx.node_link_data(scene.networkx_graph(), edges="edges")
            (folder / "graph.json").write_text(json.dumps(data))
        with h5py.File(folder / "resnet18_featuremap.hdf5", "w") as f:
            for s, m in zip(o["states"], o["maps"], strict=True):
                a = m.astype(np.float32)
                f.create_dataset(keys[s], data=a[None] if sid == BATCHED_MAPS else a)
        if sid != NO_IMAGES:
            with h5py.File(folder / "images.hdf5", "w") as f:
                for s, img in zip(o["states"], o["images"], strict=True):
                    f.create_dataset(keys[s], data=img)
    glove = root / "data" / "thor_glove"
    glove.mkdir(parents=True)
    with h5py.File(glove / "glove_map300d.hdf5", "w") as f:
        for k, t in enumerate(("Sink", "ToiletPaper", "SoapBottle", "LightSwitch")):
            f.create_dataset(t, data=np.full(300, k, np.float32))
    split_dir = root / "test_val_split"
    split_dir.mkdir()
    for split in ("val", "test"):
        episodes = []
        for e in savn_episodes(ours, split, cfg):
            scene = ours[e.scene_id]["scene"]
            x, z, rot, hor = scene.graph.pose(e.start_state)
            ids = [i.object_id for i in scene.instances_of(e.target)]
            episodes.append({
                "scene": e.scene_id,
                "glove_embedding": torch.full((300,), 0.5),
                "goal_object_type": e.target,
                "task_data": ids,
                "state": ThorAgentState(x, 0.91, z, rot, hor),
            })  # fmt: skip
        (split_dir / f"bathroom_{split}.pkl").write_bytes(savn_pickle(episodes))
    return root


def savn_episodes(ours: dict, split: str, cfg) -> list:
    """The fixture's SAVN episodes of ``split``: sampled in its scenes, and for test also a few
    in the val scene (SAVN's test split is not this project's)."""
    from pipeline.sim.episodes import sample_episodes

    scenes = [o["scene"] for o in ours.values() if o["split"] == split]
    episodes = sample_episodes(scenes, cfg.episodes.per_room_type, cfg.episodes.seed)
    if split == "test":
        val = [o["scene"] for o in ours.values() if o["split"] == "val"]
        episodes += sample_episodes(val, 3, seed=1)
    return episodes


@pytest.fixture(scope="module")
def imported(tmp_path_factory, ours, cfg, params):
    """The release written and imported once through the command line."""
    from pipeline.cli import main

    root = tmp_path_factory.mktemp("savn")
    src = write_release(root / "savn", ours, cfg)
    out = root / "datasets"
    rc = main(
        ["import-savn", str(src), "--out", str(out), "--profile", "tiny", "--params", str(params)]
    )
    assert rc == 0
    return src, out


def test_round_trip_gives_the_same_training_inputs(imported, ours, cfg):
    from pipeline.sim.store import get_scene
    from train.env import GraphTables

    _, out = imported
    for sid, o in ours.items():
        back = get_scene(sid, cfg, out / "scenes")
        assert back.generation["source"] == "savn"  # loaded from the store, not regenerated
        a, b = GraphTables.from_scenes([o["scene"]]), GraphTables.from_scenes([back])
        for name in ("next_state", "visible", "optimal", "present", "starts", "num_starts"):
            assert torch.equal(getattr(a, name), getattr(b, name)), (sid, name)
        assert back.graph.keys() == o["scene"].graph.keys()


def test_rgb_cache_is_accepted_and_holds_the_release_maps(imported, ours, cfg):
    from featurize.cache import open_cache
    from featurize.expected import expected_for

    _, out = imported
    cached = {"train": [], "val": [], "test": []}
    for split in cached:
        expect = expected_for(cfg, "rgb", split, out / "rollouts")
        cache = open_cache(out / "features" / split / "rgb", expect=expect)
        assert cache.meta["encoder"] == "savn_resnet18"
        for sid in cache.meta["index"]:
            o = ours[sid]
            rows = cache.rows_for(sid)
            assert np.array_equal(np.nonzero(rows >= 0)[0], o["states"])
            got = cache.gather(sid, o["states"])["features"]
            assert got.dtype == np.float16 and np.array_equal(got, o["maps"])
            cached[split].append(sid)
    # Each split holds its own scenes and those of SAVN's episodes of that split.
    assert cached == {"train": ["FloorPlan401"], "val": ["FloorPlan421"],
                      "test": ["FloorPlan421", "FloorPlan426"]}  # fmt: skip


def test_rollout_datasets_hold_the_frames_with_images(imported, ours):
    from featurize.frames import RolloutFrames
    from pipeline.rollouts.reader import RolloutDataset

    _, out = imported
    val = out / "rollouts" / "val"  # its one scene has no images: the metadata only
    meta = json.loads((val / "meta" / "rollouts.json").read_text())
    assert list(meta["scenes"]) == [NO_IMAGES] and meta["total_frames"] == 0
    assert not (val / "meta" / "info.json").exists()
    assert RolloutDataset(out / "rollouts" / "test").state_frames(NO_IMAGES) == {}
    for sid, o in ours.items():
        if sid == NO_IMAGES:
            continue
        root = out / "rollouts" / o["split"]
        ds = RolloutDataset(root)
        keys = o["scene"].graph.keys()
        assert ds.state_frames(sid).keys() == {keys[s] for s in o["states"]}
        frames = RolloutFrames(root, keys=("rgb",))
        assert [s for _, s in frames.items] == list(o["states"])
        assert set(frames.index()) == set(
            json.loads((root / "meta" / "rollouts.json").read_text())["scenes"]
        )
        k = len(o["states"]) // 2
        rgb = frames[k]["rgb"].astype(float)
        # AV1 at crf 30 is lossy; a wrong or shifted frame differs by far more.
        assert np.abs(rgb - o["images"][k]).mean() < 12
        assert np.abs(rgb - o["images"][k + 1]).mean() > np.abs(rgb - o["images"][k]).mean()


def test_savn_episodes_become_the_episode_list(imported, ours, cfg):
    from pipeline.savn_import.episodes import release_episodes

    _, out = imported

    def fields(e):
        return (e.scene_id, e.target, e.start_key, e.start_state, e.optimal_length, e.hard)

    for split in ("val", "test"):
        want = savn_episodes(ours, split, cfg)
        scenes, got = release_episodes(cfg, split, out / "scenes")
        assert [fields(e) for e in got] == [fields(e) for e in want]
        assert [s.id for s in scenes] == sorted({e.scene_id for e in want})
        assert len({e.episode_id for e in got}) == len(got)


def test_glove_and_report(imported):
    _, out = imported
    glove = json.loads((out / "scenes" / "savn_glove_300d.json").read_text())
    assert sorted(glove) == ["LightSwitch", "Sink", "SoapBottle", "ToiletPaper"]
    assert len(glove["Sink"]) == 300
    report = json.loads((out / "scenes" / "savn_import.json").read_text())
    assert report["scenes"][METADATA_JSON]["visibility_file"] == "metadata.json"
    assert report["scenes"][NO_IMAGES]["images"] is False
    assert report["featurize_rgb_matches"] is True
    for split in ("val", "test"):
        assert report["episodes"][split]["task_data_not_all_instances"] == 0
    assert report["episodes"]["test"]["scenes_numbered_in_another_split"] == {"FloorPlan421": "val"}


# --- Bad input: one error naming scene and file ---------------------------------------------------


@pytest.fixture
def scene_copy(imported, tmp_path):
    src, _ = imported
    folder = tmp_path / "FloorPlan401"
    shutil.copytree(src / "data" / "thor_offline_data" / "FloorPlan401_physics", folder)
    return folder


def _import_error(folder: Path, cfg) -> str:
    from pipeline.savn_import.release import SavnFormatError
    from pipeline.savn_import.scenes import import_scene

    with pytest.raises(SavnFormatError) as e:
        import_scene("FloorPlan401", folder, cfg)
    return str(e.value)


def test_missing_file(scene_copy, cfg):
    (scene_copy / "grid.json").unlink()
    msg = _import_error(scene_copy, cfg)
    assert msg.startswith("FloorPlan401: ") and "grid.json: file is missing" in msg


def test_hdf5_key_not_in_graph(scene_copy, cfg):
    with h5py.File(scene_copy / "resnet18_featuremap.hdf5", "a") as f:
        f.create_dataset("99.00|99.00|0|0", data=np.zeros((512, 7, 7), np.float32))
    msg = _import_error(scene_copy, cfg)
    assert (
        "FloorPlan401" in msg and "resnet18_featuremap.hdf5" in msg and "not in graph.json" in msg
    )


def test_feature_map_of_wrong_shape(scene_copy, cfg):
    with h5py.File(scene_copy / "resnet18_featuremap.hdf5", "a") as f:
        key = next(iter(f))
        del f[key]
        f.create_dataset(key, data=np.zeros((512, 7, 6), np.float32))
    msg = _import_error(scene_copy, cfg)
    assert "FloorPlan401" in msg and "resnet18_featuremap.hdf5" in msg and "(512, 7, 6)" in msg


def test_object_of_unknown_type(scene_copy, cfg):
    path = scene_copy / "visible_object_map.json"
    vis = json.loads(path.read_text())
    vis["Blorb|+01.00|+00.50|+02.00"] = []
    path.write_text(json.dumps(vis))
    msg = _import_error(scene_copy, cfg)
    assert (
        "FloorPlan401" in msg and "visible_object_map.json" in msg and "unknown type 'Blorb'" in msg
    )


def test_cli_prints_one_line_and_exits_2(imported, params, tmp_path, capsys):
    from pipeline.cli import main

    src, _ = imported
    bad = tmp_path / "savn"
    shutil.copytree(src, bad)
    (bad / "data" / "thor_offline_data" / "FloorPlan421" / "graph.json").write_text("{not json")
    rc = main(
        [
            "import-savn",
            str(bad),
            "--out",
            str(tmp_path / "out"),
            "--profile",
            "tiny",
            "--params",
            str(params),
        ]
    )
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1
    assert err[0].startswith("error: FloorPlan421: ") and "graph.json: not valid JSON" in err[0]
    assert not (tmp_path / "out").exists()  # nothing written before everything was read


# --- The episode pickles are untrusted ----------------------------------------------------------


def test_episode_pickle_round_trip_decodes_tensors(tmp_path):
    from pipeline.savn_import.unpickle import AgentState, load_episode_pickle

    emb = torch.linspace(-1, 1, 300)
    ep = {"scene": "FloorPlan26_physics", "glove_embedding": emb, "goal_object_type": "Bowl",
          "task_data": ["Bowl|+01.00|+00.90|-02.00"], "state": ThorAgentState(1.0, 0.9, -2.25, 90, 0)}  # fmt: skip
    path = tmp_path / "kitchen_test.pkl"
    path.write_bytes(savn_pickle([ep, ep]))
    got = load_episode_pickle(path)
    assert len(got) == 2 and isinstance(got[0]["state"], AgentState)
    assert (got[0]["state"].x, got[0]["state"].z, got[0]["state"].rotation) == (1.0, -2.25, 90)
    assert np.array_equal(got[0]["glove_embedding"], emb.numpy())


class _Exploit:
    def __reduce__(self):
        return (os.system, ("touch should-not-exist",))


@pytest.mark.parametrize(
    "payload",
    [
        [{"scene": "FloorPlan1", "state": _Exploit()}],
        [{"scene": "FloorPlan1", "state": np.zeros(3)}],  # numpy's reconstructors are not admitted
    ],
)
def test_episode_pickle_refuses_other_globals(tmp_path, payload, monkeypatch):
    from pipeline.savn_import.release import SavnFormatError
    from pipeline.savn_import.unpickle import load_episode_pickle

    monkeypatch.chdir(tmp_path)
    path = tmp_path / "bathroom_val.pkl"
    path.write_bytes(pickle.dumps(payload, protocol=3))
    with pytest.raises(
        SavnFormatError, match=r"bathroom_val\.pkl: not a SAVN episode pickle \(refused to load"
    ):
        load_episode_pickle(path)
    assert not (tmp_path / "should-not-exist").exists()


def test_episode_pickle_with_missing_keys(tmp_path):
    from pipeline.savn_import.release import SavnFormatError
    from pipeline.savn_import.unpickle import load_episode_pickle

    path = tmp_path / "bedroom_test.pkl"
    path.write_bytes(savn_pickle([{"scene": "FloorPlan326", "goal_object_type": "Book"}]))
    with pytest.raises(
        SavnFormatError, match=r"bedroom_test\.pkl: episode 0: expected a dict with"
    ):
        load_episode_pickle(path)


def test_training_runs_on_the_imported_release(imported, params, monkeypatch, capsys):
    """The baseline trains from the imported store and rgb caches alone (``datasets/`` under
    the import's root; nothing generated, no encoder run)."""
    from pipeline.cli import main

    _, out = imported
    monkeypatch.chdir(out.parent)
    args = ["train", "--variant", "baseline", "--profile", "tiny", "--params", str(params)]
    assert main([*args, "--out", str(out.parent / "models" / "baseline")]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["variant"] == "baseline" and summary["episodes"] > 0
    assert (out.parent / "models" / "baseline" / "checkpoints" / "last.pt").exists()


# --- The stages under scenes.source: savn (what `dvc repro` runs) ------------------------------


@pytest.fixture(scope="module")
def savn_params(imported, params, tmp_path_factory):
    """The test profile switched to the release: scenes.source savn, scenes.savn_dir SRC."""
    src, _ = imported
    p = yaml.safe_load(params.read_text())
    p["scenes"] = {**p["scenes"], "source": "savn", "savn_dir": str(src)}
    path = tmp_path_factory.mktemp("savn_params") / "params.yaml"
    path.write_text(yaml.safe_dump(p))
    return path


def test_stages_import_the_release(savn_params, imported, ours, tmp_path, capsys, monkeypatch):
    from featurize.cache import open_cache
    from featurize.expected import expected_for
    from pipeline.cli import main
    from pipeline.config import load_config
    from pipeline.sim.store import get_scene

    cfg = load_config("tiny", savn_params)
    d = tmp_path / "datasets"
    prof = ["--profile", "tiny", "--params", str(savn_params)]
    assert main(["generate", "--out", str(d / "scenes"), *prof]) == 0
    assert (
        main(["rollouts", "--scenes", str(d / "scenes"), "--out", str(d / "rollouts"), *prof]) == 0
    )
    rgb = [
        "featurize",
        "--modality",
        "rgb",
        "--rollouts",
        str(d / "rollouts"),
        "--out",
        str(d / "features"),
    ]
    assert main([*rgb, *prof]) == 0
    for sid, o in ours.items():
        assert get_scene(sid, cfg, d / "scenes").graph.keys() == o["scene"].graph.keys()
    for split in ("train", "val", "test"):
        cache = open_cache(
            d / "features" / split / "rgb", expect=expected_for(cfg, "rgb", split, d / "rollouts")
        )
        for sid in cache.meta["index"]:
            assert np.array_equal(
                cache.gather(sid, ours[sid]["states"])["features"], ours[sid]["maps"]
            )
    capsys.readouterr()
    # Evaluation takes SAVN's test episodes (in their scenes, one of them numbered val here).
    out = tmp_path / "eval"
    oracle = ["evaluate", "--agent", "oracle", "--scenes", str(d / "scenes"), "--out", str(out)]
    assert main([*oracle, "--timing", str(tmp_path / "oracle_timing.json"), *prof]) == 0
    records = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    want = savn_episodes(ours, "test", cfg)
    assert [(r["scene"], r["target"]) for r in records] == [(e.scene_id, e.target) for e in want]
    assert all(r["success"] for r in records)
    # A scene missing from the store is an error, never a generated stand-in.
    from pipeline.errors import UserError

    with pytest.raises(UserError, match="imported, not generated"):
        get_scene("FloorPlan402", cfg, d / "scenes")
    # A policy trained on the stages' outputs is evaluated on the same SAVN episodes.
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--variant", "baseline", *prof]) == 0
    policy = tmp_path / "eval_policy"
    args = ["evaluate", "--agent", "policy", "--variant", "baseline", "--out", str(policy)]
    assert main([*args, "--timing", str(tmp_path / "policy_timing.json"), *prof]) == 0
    records = [json.loads(line) for line in (policy / "episodes.jsonl").read_text().splitlines()]
    assert [(r["scene"], r["start_key"]) for r in records] == [
        (e.scene_id, e.start_key) for e in want
    ]


def test_savn_encoder_entry():
    """``savn_resnet18`` with ``weights: savn_release`` is imported, never computed; with other
    weights it is ResNet-18 as the registry's other RGB encoders are."""
    from featurize.config import ModalityConfig
    from featurize.encoders import WeightsMissingError, build_encoder

    with pytest.raises(WeightsMissingError, match="import-savn"):
        build_encoder("rgb", ModalityConfig(encoder="savn_resnet18", weights="savn_release"))
    enc = build_encoder(
        "rgb", ModalityConfig(encoder="savn_resnet18", weights="random", input_size=(32, 32))
    )
    out = enc({"rgb": torch.zeros(2, 32, 32, 3, dtype=torch.uint8)})
    assert tuple(out["features"].shape) == (2, *enc.outputs["features"][0]) == (2, 512, 1, 1)
