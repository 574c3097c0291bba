"""Faults injected into the feature caches, each asserting a refusal or the right result.

A refusal is a CacheError (or OutputBusyError) naming the file, what is wrong and the command
that mends it (``dvc repro featurize@MODALITY``). Caches are made here from frames rendered
from a tiny-profile scene at 32x32 (``SimFrames``) and, for the config-level checks, from one
recorded LeRobot split (the ``rollout_env`` fixture of ``test_featurize``).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import test_featurize as base
import torch
from test_featurize import SCENE, Interrupt, small_cfg, tiny_spec

import featurize.cache as cache_mod
from featurize.cache import CacheError, open_cache, verified_dir, write_cache
from featurize.encoders import build_encoder
from featurize.expected import expected_for
from featurize.frames import SimFrames
from featurize.shards import shard_file
from featurize.stage import featurize_split
from pipeline.cli import main
from pipeline.outputs import OutputBusyError

REPO = Path(__file__).resolve().parents[1]
sim_frames = base.sim_frames  # fixtures: frames of a tiny scene, a recorded rollout split
rollout_env = base.rollout_env


@pytest.fixture(autouse=True)
def own_verified_records(tmp_path, monkeypatch):
    """Verification records go to this test's folder, not the user's cache."""
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))


def files_of(path: Path) -> dict[str, bytes]:
    return {f.name: f.read_bytes() for f in sorted(Path(path).iterdir())}


def grid_cache(frames, out: Path, **kw) -> Path:
    enc = build_encoder("segmentation", tiny_spec("sensor", "semantic_grid"))
    return featurize_split(frames, enc, out, small_cfg(), progress=False, **kw)


def count_hashes(monkeypatch) -> list[str]:
    calls, digest = [], cache_mod.file_sha256
    monkeypatch.setattr(cache_mod, "file_sha256", lambda f: calls.append(Path(f).name) or digest(f))
    return calls


# --- Non-finite values and edited files ---------------------------------------------------------


def test_nan_written_into_a_cache_is_refused(sim_frames, tmp_path, monkeypatch):
    """NaN written into features.npy after the cache was verified, in place (same size, mtime
    put back) or as a whole new all-NaN array, is refused on the next open."""
    monkeypatch.setattr(cache_mod, "RACY_NS", 0)  # the files are seconds old; trust records now
    path = grid_cache(sim_frames, tmp_path / "val" / "segmentation")
    open_cache(path)
    f = path / "features.npy"
    st = f.stat()
    a = np.load(f, mmap_mode="r+")
    a[2, 0, 0, 0] = np.nan
    a.flush()
    del a
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    assert f.stat().st_size == st.st_size and f.stat().st_mtime_ns == st.st_mtime_ns
    msg = rf"{re.escape(str(f))}.*NaN or Inf \(rows \[2\]\).*dvc repro featurize@segmentation"
    with pytest.raises(CacheError, match=msg):
        open_cache(path)
    np.save(f, np.full(np.load(f).shape, np.nan, np.float16))
    with pytest.raises(CacheError, match=r"NaN or Inf \(rows \[0, 1, 2, 3, 4\]\)"):
        open_cache(path, expect={"modality": "segmentation"})


def test_changed_or_truncated_array_is_refused(sim_frames, tmp_path):
    path = grid_cache(sim_frames, tmp_path / "test" / "segmentation")
    f = path / "features.npy"
    a = np.load(f)
    np.save(f, a + np.float16(0.5))  # finite, but not what was written
    with pytest.raises(
        CacheError, match=rf"{re.escape(str(f))}.*no longer match.*featurize@segmentation"
    ):
        open_cache(path)
    f.write_bytes(f.read_bytes()[:200])
    with pytest.raises(
        CacheError, match=rf"{re.escape(str(f))}.*truncated.*featurize@segmentation"
    ):
        open_cache(path)


def test_verification_runs_once_per_file_state(sim_frames, tmp_path, monkeypatch):
    """Arrays are hashed on the first open and again only when a file's state changes; the
    record lives outside the cache folder (DVC hashes that), and a record of files changed
    just before it was made is not trusted (the same timestamp tick may hide an edit)."""
    path = grid_cache(sim_frames, tmp_path / "train" / "segmentation")
    before = files_of(path)
    hashes = count_hashes(monkeypatch)
    open_cache(path)
    open_cache(path)
    assert hashes == ["features.npy"] * 2  # racy: written a moment ago
    monkeypatch.setattr(cache_mod, "RACY_NS", 0)
    hashes.clear()
    open_cache(path)
    open_cache(path)
    open_cache(path, mmap=False)
    assert hashes == []  # the last of the racy opens left a record, trusted from now on
    assert files_of(path) == before and not list(path.parent.glob("*.json"))
    assert [p.parent for p in verified_dir().glob("*.json")] == [verified_dir()]
    assert not verified_dir().is_relative_to(path)
    os.utime(path / "features.npy")  # e.g. rewritten with the same bytes
    open_cache(path)
    assert hashes == ["features.npy"]


@pytest.fixture(scope="module")
def rgb_cache(sim_frames, tmp_path_factory) -> Path:
    enc = build_encoder("rgb", tiny_spec("model", "resnet18", input_size=(32, 32)))
    out = tmp_path_factory.mktemp("rgb") / "test" / "rgb"
    return featurize_split(sim_frames, enc, out, small_cfg(), progress=False)


@pytest.mark.parametrize(
    "key, value",
    [("encoder", "efficientnet_lite0"), ("weights_fingerprint", "file:0123456789abcdef"),
     ("dataset_fingerprint", "0123456789abcdef"), ("input_size", [224, 224]),
     ("storage_dtype", "float32")],
)  # fmt: skip
def test_hand_edited_meta_is_refused(rgb_cache, tmp_path, key, value):
    """meta.json edited so that it claims what the config asks for is refused, whatever the
    config asks for (its checksum covers all of it)."""
    path = tmp_path / "test" / "rgb"
    shutil.copytree(rgb_cache, path)
    meta = json.loads((path / "meta.json").read_text())
    assert key in meta and meta[key] != value
    (path / "meta.json").write_text(json.dumps({**meta, key: value}))
    good = {k: meta[k] for k in ("modality", "encoder", "weights_fingerprint")}
    for expect in (None, good, {**good, key: value}):
        with pytest.raises(
            CacheError, match=rf"{re.escape(str(path))}/meta.json was edited.*featurize@rgb"
        ):
            open_cache(path, expect=expect)


# --- What made a cache: the config's expectations -------------------------------------------------


@pytest.fixture(scope="module")
def stage_caches(rollout_env):
    """rgb and region caches of the recorded split, made by the command line."""
    env, root = rollout_env, rollout_env["root"]
    io = ["--rollouts", str(root / "rollouts"), "--out", str(root / "faults-features")]
    for m in ("rgb", "region"):
        assert main(["featurize", *env["argv"], "--modality", m, *io]) == 0
    return root / "faults-features" / "train"


def test_expected_for_refuses_a_cache_made_differently(rollout_env, stage_caches, tmp_path):
    """A cache made under one config is refused by a config with another encoder, weights,
    input size, dataset subset, storage type, compute precision or encoder setting, naming the
    setting."""
    from pipeline.config import load_config

    env, rollouts = rollout_env, rollout_env["root"] / "rollouts"
    for m in ("rgb", "region"):
        c = open_cache(stage_caches / m, expect=expected_for(env["cfg"], m, "train", rollouts))
        assert c.meta["compute_precision"] == "float32" and c.meta["storage_dtype"] == "float16"
    import torchvision

    weights = tmp_path / "resnet18.pth"
    torch.save(torchvision.models.resnet18(weights=None).state_dict(), weights)
    rgb = {"source": "model", "encoder": "resnet18", "weights": "random", "input_size": [32, 32]}
    cases = [
        ("rgb", "encoder", {"rgb": {**rgb, "encoder": "efficientnet_lite0"}}),
        ("rgb", "weights_fingerprint", {"rgb": {**rgb, "weights": str(weights)}}),
        ("rgb", "input_size", {"rgb": {**rgb, "input_size": [64, 64]}}),
        ("rgb", "dataset_fingerprint", {"max_frames": 3}),
        ("rgb", "storage_dtype", {"dtype": "float32"}),
        ("rgb", "compute_precision", {"rgb": {**rgb, "precision": "bfloat16"}}),
        ("region", r"spec\.order", {"region": {"source": "sensor", "backbone": "resnet18",
                                               "backbone_weights": "random",
                                               "input_size": [32, 32], "order": "largest"}}),
    ]  # fmt: skip
    for i, (m, key, change) in enumerate(cases):
        (tmp_path / str(i)).mkdir()
        base._params_with(env, tmp_path / str(i), **change)
        cfg = load_config("tiny", tmp_path / str(i) / "params.yaml")
        with pytest.raises(
            CacheError,
            match=rf"{re.escape(str(stage_caches / m))}.*{key}=.*dvc repro featurize@{m}",
        ):
            open_cache(stage_caches / m, expect=expected_for(cfg, m, "train", rollouts))


def test_encoders_run_in_true_float32():
    """The numeric path a cache records is the one the stage runs: no TF32, no autocast, and
    the process's own settings are back afterwards."""
    from featurize.compute import float32_compute

    torch.backends.cudnn.allow_tf32 = True
    torch.set_float32_matmul_precision("high")  # what a training process may have set
    try:
        with torch.autocast("cpu", dtype=torch.bfloat16), float32_compute():
            assert not torch.backends.cudnn.allow_tf32 and not torch.backends.cuda.matmul.allow_tf32
            assert torch.get_float32_matmul_precision() == "highest"
            x = torch.ones(2, 2)
            assert (x @ x).dtype == torch.float32  # autocast would give bfloat16
        assert torch.backends.cudnn.allow_tf32
        assert torch.get_float32_matmul_precision() == "high"
    finally:
        torch.set_float32_matmul_precision("highest")


# --- Shards of an interrupted run -----------------------------------------------------------------


def stop_at(k: int):
    def on_shard(shard: int) -> None:
        if shard == k:
            raise Interrupt(shard)

    return on_shard


def test_foreign_shard_is_redone(sim_frames, tmp_path, capsys):
    """A valid shard of another plan (other states), or this plan's shard at another place,
    copied into the partial folder is made again: the cache equals an uninterrupted one."""
    whole = grid_cache(sim_frames, tmp_path / "a" / "train" / "segmentation")
    other = SimFrames(sim_frames.scenes, sim_frames.render, {SCENE: list(range(100, 108))})
    assert len(other) == len(sim_frames)
    with pytest.raises(Interrupt):
        grid_cache(other, tmp_path / "c" / "train" / "segmentation", on_shard=stop_at(1))
    foreign = shard_file(tmp_path / "c" / "train" / "segmentation.partial", 1)
    out = tmp_path / "b" / "train" / "segmentation"
    with pytest.raises(Interrupt):
        grid_cache(sim_frames, out, on_shard=stop_at(0))
    partial = out.with_name("segmentation.partial")
    shutil.copy(foreign, shard_file(partial, 1))
    shutil.copy(shard_file(partial, 0), shard_file(partial, 2))
    with np.load(foreign) as z:  # what joining it would have put in rows 3..5
        assert not np.array_equal(z["features"], open_cache(whole).features[3:6])
    capsys.readouterr()
    redone = []
    grid_cache(sim_frames, out, on_shard=redone.append)
    assert redone == [1, 2]
    err = capsys.readouterr().err
    assert "another plan" in err and "holds rows [0, 3], not [6, 8]" in err
    assert files_of(out) == files_of(whole)


@pytest.mark.parametrize("damage", ["truncated", "empty", "garbage"])
def test_torn_shard_is_redone(sim_frames, tmp_path, damage):
    whole = grid_cache(sim_frames, tmp_path / "a" / "train" / "segmentation")
    out = tmp_path / "b" / "train" / "segmentation"
    with pytest.raises(Interrupt):
        grid_cache(sim_frames, out, on_shard=stop_at(1))
    f = shard_file(out.with_name("segmentation.partial"), 0)
    data = f.read_bytes()
    f.write_bytes({"truncated": data[: len(data) // 2], "empty": b"",
                   "garbage": data[:100] + b"\0" * (len(data) - 100)}[damage])  # fmt: skip
    redone = []
    grid_cache(sim_frames, out, on_shard=redone.append)
    assert redone == [0, 2]  # shard 1 was sound and kept
    assert files_of(out) == files_of(whole)


# --- One writer per output --------------------------------------------------------------------


HOLD = """
import sys
from pipeline.outputs import output_lock
with output_lock(sys.argv[1]):
    print("held", flush=True)
    sys.stdin.read()
"""


def test_second_writer_is_refused(sim_frames, rollout_env, tmp_path, capsys):
    out = tmp_path / "features" / "train" / "depth"
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(out)], cwd=REPO, text=True,
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE)  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(
            OutputBusyError, match=rf"{re.escape(str(out))} is being written by another process"
        ):
            grid_cache(sim_frames, out)
        env = rollout_env
        io = ["--rollouts", str(env["root"] / "rollouts"), "--out", str(tmp_path / "features")]
        assert main(["featurize", *env["argv"], "--modality", "depth", *io]) == 2
        assert f"{out} is being written by another process" in capsys.readouterr().err
        assert not out.exists()
    finally:
        holder.communicate("", timeout=30)
    assert main(["featurize", *env["argv"], "--modality", "depth", *io]) == 0
    open_cache(out)


def test_stale_temporaries_of_dead_processes_are_cleaned(sim_frames, tmp_path):
    """What a killed run left (its temporary cache folder, a half-written shard) goes on the
    next run; another live process's temporary is left alone."""
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    out = tmp_path / "train" / "segmentation"
    with pytest.raises(Interrupt):
        grid_cache(sim_frames, out, on_shard=stop_at(0))
    partial = out.with_name("segmentation.partial")
    stale = [
        out.with_name(f"segmentation.{dead}.tmp"),
        out.with_name(f"segmentation.{dead}.tmp.old"),
    ]
    for p in stale:
        p.mkdir()
        (p / "features.npy").write_bytes(b"half")
    torn = [partial / f"shard-00001.npz.{dead}.tmp", partial / "shard-00002.tmp.npz"]
    for p in torn:
        p.write_bytes(b"half")
    live = out.with_name(f"segmentation.{os.getppid()}.tmp")
    live.mkdir()
    redone = []
    grid_cache(sim_frames, out, on_shard=redone.append)
    assert redone == [1, 2] and live.exists()
    assert not any(p.exists() for p in stale + torn) and not partial.exists()
    write_cache(tmp_path / "x", {"features": np.zeros((1, 2), np.float16)}, {"s": [0]},
                {**open_cache(out).meta, "modality": "x"})  # fmt: skip
    assert live.exists() and open_cache(tmp_path / "x").meta["rows"] == 1


# --- Same inputs, same bytes ------------------------------------------------------------------


def test_same_inputs_give_the_same_bytes(rollout_env, tmp_path):
    """Two runs of the stage on the same inputs (one with a loader worker, one without) write
    byte-identical caches; nothing in them names the output folder."""
    env = rollout_env
    caches = {}
    for run, workers in (("a", "0"), ("b", "1")):
        io = ["--rollouts", str(env["root"] / "rollouts"), "--out", str(tmp_path / run)]
        for m in ("rgb", "depth"):
            assert (
                main(["featurize", *env["argv"], "--modality", m, "--workers", workers, *io]) == 0
            )
        caches[run] = {m: files_of(tmp_path / run / "train" / m) for m in ("rgb", "depth")}
    assert caches["a"] == caches["b"]
    meta = caches["a"]["rgb"]["meta.json"].decode()
    assert str(tmp_path) not in meta and "created" not in meta
