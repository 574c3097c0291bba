"""Faults of the rollout datasets, each injected and refused (or handled) as a user expects:
damaged videos, two runs that must give the same bytes, killed and concurrent runs, a stalled
video encoder; and what the writer does in LeRobot's place (encoder, statistics, parquet).

Data are generated: the tiny two-scene recording of ``test_rollouts`` (32x32, 24 frames each).
"""

from __future__ import annotations

import json
import os
import shutil
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from test_rollouts import tiny_rollouts

from pipeline.cli import main
from pipeline.constants import OBS_DEPTH, OBS_RGB

MEND = "dvc repro rollouts"


@pytest.fixture(scope="module")
def env(tmp_path_factory, tiny_scene):
    return tiny_rollouts(tmp_path_factory.mktemp("faults_rollouts"), tiny_scene)


def _rollouts(env, out: Path, *extra: str) -> int:
    return main(["rollouts", "--profile", "tiny", "--params", str(env["params"]),
                 "--scenes", str(env["root"] / "scenes"), "--out", str(out), *extra])  # fmt: skip


@pytest.fixture
def split_copy(env, tmp_path):
    dst = tmp_path / "train"
    shutil.copytree(env["out"] / "train", dst)
    return dst


def _rgb_video(root: Path) -> Path:
    (f,) = (root / "videos" / OBS_RGB).rglob("*.mp4")
    return f


# --- Damaged videos ------------------------------------------------------------------------------


def _cut_half(b: bytes) -> bytes:
    return b[: len(b) // 2]


def _cut_tail(b: bytes) -> bytes:
    return b[:-10]  # a copy that stopped just short of the end


def _garbage(b: bytes) -> bytes:
    return np.random.default_rng(0).bytes(len(b))


def _appended(b: bytes) -> bytes:
    return b + b"\0" * 5


@pytest.mark.parametrize("damage", [_cut_half, _cut_tail, _garbage, _appended, lambda b: b""],
                         ids=["half", "tail", "garbage", "appended", "empty"])  # fmt: skip
def test_truncated_or_overwritten_video_is_refused(split_copy, damage):
    from featurize.frames import RolloutFrames
    from pipeline.rollouts.reader import CorruptDatasetError, RolloutDataset

    f = _rgb_video(split_copy)
    f.write_bytes(damage(f.read_bytes()))
    for open_ in (RolloutDataset, RolloutFrames):  # the reader, and featurize's frame source
        with pytest.raises(CorruptDatasetError) as e:
            open_(split_copy)
        msg = str(e.value)
        assert str(f) in msg and MEND in msg and "\n" not in msg, msg
        assert "truncated or damaged" in msg, msg


def _mdat_payload(f: Path) -> tuple[int, int]:
    """(start, end) of the bytes inside the mp4's mdat box."""
    data, pos = f.read_bytes(), 0
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos : pos + 8])
        if kind == b"mdat":
            return pos + 8, pos + n
        pos += n
    raise AssertionError(f"no mdat in {f}")


def test_video_damaged_inside_fails_on_decode_naming_the_file(split_copy):
    """Same size, boxes intact, the coded frames zeroed (bit rot, a bad copy): the folder opens,
    and decoding a frame raises one clear error, whichever way it is read."""
    from featurize.frames import RolloutFrames
    from pipeline.rollouts.reader import CorruptDatasetError, RolloutDataset

    f = _rgb_video(split_copy)
    data = bytearray(f.read_bytes())
    a, b = _mdat_payload(f)
    data[a:b] = bytes(b - a)
    f.write_bytes(bytes(data))
    ds = RolloutDataset(split_copy)
    source = RolloutFrames(split_copy, keys=("rgb",))
    for read in (lambda: ds[0], lambda: ds.read(0, [OBS_RGB]), lambda: source[0]):
        with pytest.raises(CorruptDatasetError) as e:
            read()
        msg = str(e.value)
        assert str(f) in msg and "cannot be decoded" in msg and MEND in msg, msg
    # Streams that do not need the video still read.
    assert ds.read(0, [OBS_DEPTH])[OBS_DEPTH].shape == (1, 32, 32)


def test_lost_video_file_is_refused(split_copy):
    from pipeline.rollouts.reader import CorruptDatasetError, RolloutDataset

    _rgb_video(split_copy).unlink()
    with pytest.raises(CorruptDatasetError, match=f"holds no mp4 files.*{MEND}"):
        RolloutDataset(split_copy)


# --- Same inputs, same bytes ---------------------------------------------------------------------


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


def test_two_runs_write_identical_bytes(env, tmp_path):
    """Every file of two identical runs, byte for byte (DVC hashes bytes: one differing byte
    reruns every later stage)."""
    a, b = tmp_path / "a", tmp_path / "b"
    assert _rollouts(env, a) == 0 and _rollouts(env, b) == 0
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys()
    assert any(k.endswith(".mp4") for k in fa) and any(k.endswith(".parquet") for k in fa)
    differ = [k for k in fa if fa[k] != fb[k]]
    assert not differ, differ
    # LeRobot orders stats.json by a set's iteration, which follows the per-process string
    # hash: the writer sorts it, so another process (another hash seed) writes the same bytes.
    stats = json.loads((a / "train/meta/stats.json").read_text())
    assert list(stats) == sorted(stats)


def test_stats_bytes_do_not_depend_on_key_order(tmp_path):
    from pipeline.rollouts.writer import STATS, canonical_stats

    stats = {f"observation.{k}": {"min": [0.0], "max": [float(i)]} for i, k in enumerate("zyxab")}
    texts = []
    for k, order in enumerate((list(stats), sorted(stats), sorted(stats, reverse=True))):
        root = tmp_path / f"order{k}"
        (root / "meta").mkdir(parents=True)
        (root / STATS).write_text(json.dumps({k: stats[k] for k in order}, indent=4))
        canonical_stats(root)
        texts.append((root / STATS).read_bytes())
    assert texts[0] == texts[1] == texts[2]
    assert json.loads(texts[0]) == stats


# --- Killed and concurrent runs ------------------------------------------------------------------


def _dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def test_killed_run_temporary_is_removed_by_the_next_run(env, tmp_path):
    out = tmp_path / "rollouts"
    stale = tmp_path / f"rollouts.{_dead_pid()}.tmp"
    (stale / "train" / "data").mkdir(parents=True)
    (stale / "train" / "data" / "file-000.parquet").write_bytes(b"half written")
    live = tmp_path / f"rollouts.{os.getppid()}.tmp"  # a process that still runs: left alone
    live.mkdir()
    assert _rollouts(env, out) == 0
    assert not stale.exists() and live.exists()
    assert sorted(p.name for p in out.iterdir()) == ["manifest.json", "train", "val"]


def test_second_run_on_the_same_output_is_refused(env, tmp_path, capsys):
    from pipeline.outputs import OutputBusyError
    from pipeline.rollouts.config import rollouts_config
    from pipeline.rollouts.writer import write_rollouts

    out = tmp_path / "rollouts"
    holder = textwrap.dedent(f"""
        import sys, time
        from pipeline.outputs import output_lock
        with output_lock({str(out)!r}):
            print("held", flush=True)
            time.sleep(60)
    """)
    p = subprocess.Popen([sys.executable, "-c", holder], stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "held"
        with pytest.raises(OutputBusyError, match=f"{out} is being written by another process"):
            write_rollouts(env["cfg"], rollouts_config(env["cfg"]), env["root"] / "scenes", out)
        assert _rollouts(env, out) == 2
        err = capsys.readouterr().err
        assert str(out) in err and "another process" in err and "Traceback" not in err
        assert not out.exists()
    finally:
        p.kill()
        p.wait()
    assert _rollouts(env, out) == 0  # the lock went with the process


# --- The writer's own video encoder and statistics ------------------------------------------------


def _real_dataset(env, tmp_path):
    """A LeRobotDataset being written by the rollout writer's own settings; and one rendered
    frame."""
    from pipeline.rollouts.config import rollouts_config
    from pipeline.rollouts.frames import render_frames
    from pipeline.rollouts.writer import _create

    cfg, rcfg = env["cfg"], rollouts_config(env["cfg"])
    ds = _create(tmp_path / "ds", "train", cfg, rcfg)
    scene_dir = str(env["root"] / "scenes" / "FloorPlan1")
    (frame,) = render_frames((scene_dir, cfg.render, rcfg.max_objects, (0,), (0,), 0, 0, False))
    return ds, {**frame, "task": "explore the kitchen"}


def test_stalled_encoder_loses_no_frame(env, tmp_path, monkeypatch):
    """The writer's encoder (not LeRobot's, which drops frames when its queue is full) behind an
    encoder thread that stalls: every frame fed waits for it, and the video has them all."""
    import threading

    from pipeline.rollouts import encoder
    from pipeline.rollouts.bench import decode_rgb

    go, run = threading.Event(), encoder._EpisodeEncoder.run
    monkeypatch.setattr(encoder._EpisodeEncoder, "run", lambda self: (go.wait(), run(self)))
    ds, frame = _real_dataset(env, tmp_path)
    assert isinstance(ds.writer._streaming_encoder, encoder.RGBStreamEncoder)
    for _ in range(40):
        ds.add_frame(dict(frame))  # add_frame takes the task out
    go.set()
    ((path, stats),) = ds.writer._streaming_encoder.finish_episode().values()
    video = decode_rgb(path)
    assert len(video) == 40 and stats["count"][0] == 40 * frame[OBS_RGB][..., 0].size
    ds.writer._streaming_encoder = None


def test_lerobot_that_builds_its_own_encoder_is_refused(env, tmp_path, monkeypatch):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    import pipeline.rollouts.writer as writer

    monkeypatch.setattr(writer, "_recording_class", lambda: LeRobotDataset)
    with pytest.raises(RuntimeError, match="did not take the rollout writer's video encoder"):
        _real_dataset(env, tmp_path)


def test_pixel_statistics_from_counts_are_lerobots():
    """RGB channels and integer image columns: statistics from value counts against LeRobot's
    from the values themselves (min, max, count, quantiles the same; mean and std exact, where
    LeRobot's float32 sums differ in the last digits)."""
    from lerobot.datasets.compute_stats import RunningQuantileStats, get_feature_stats

    from pipeline.rollouts.stats import EpisodeCounts, channel_counts, stats_from_counts

    rng = np.random.default_rng(0)
    rgb = rng.integers(3, 250, (20, 16, 16, 3)).astype(np.uint8)
    rgb[..., 1] //= 2
    ref = RunningQuantileStats()
    ref.update(rgb.reshape(-1, 3))
    pairs = [(ref.get_statistics(), stats_from_counts(sum(channel_counts(f) for f in rgb)))]
    depth = rng.integers(0, 9000, (30, 8, 6)).astype(np.uint16)
    depth[:, :, 2] = 7  # a constant column
    masks = rng.integers(0, 30, (30, 8, 6)).astype(np.uint8)
    feats = {"d": {"dtype": "uint16", "shape": (8, 6)}, "m": {"dtype": "uint8", "shape": (8, 6)},
             "f": {"dtype": "float32", "shape": (8, 6)}}  # fmt: skip
    counts = EpisodeCounts(feats)
    assert sorted(counts.levels) == ["d", "m"]
    frames = [{"d": d, "m": m} for d, m in zip(depth, masks, strict=True)]
    for i in range(0, 30, 7):  # chunk by chunk
        counts.add(frames[i : i + 7])
    for key, data in (("d", depth), ("m", masks)):
        pairs.append(
            (get_feature_stats(data, axis=0, keepdims=False), counts.feature_stats(key, 30))
        )
    with pytest.raises(RuntimeError, match="counted 30 frames, the episode has 31"):
        counts.feature_stats("d", 31)
    for theirs, ours in pairs:
        assert theirs.keys() == ours.keys()
        for k in theirs:
            assert theirs[k].shape == ours[k].shape and theirs[k].dtype == ours[k].dtype, k
            if k in ("mean", "std"):
                np.testing.assert_allclose(ours[k], theirs[k], rtol=1e-4, err_msg=k)
            else:
                np.testing.assert_array_equal(ours[k], theirs[k], err_msg=k)


# --- What LeRobot is asked to do, and what the stage prints -----------------------------------


def test_skipped_embedding_pass_writes_the_same_data(env, tmp_path, monkeypatch):
    """``skip_empty_embedding`` only drops LeRobot's row-by-row pass that embeds nothing here:
    every file is the same as with LeRobot's own pass, but for the parquet schema's record of
    that pass (the ``datasets`` fingerprint of its map): same tables, same features."""
    import contextlib
    import json

    import pyarrow.parquet as pq

    import pipeline.rollouts.writer as writer

    a, b = tmp_path / "a", tmp_path / "b"
    assert _rollouts(env, a) == 0
    monkeypatch.setattr(writer, "skip_empty_embedding", contextlib.nullcontext)
    assert _rollouts(env, b) == 0
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys()
    differ = [k for k in fa if fa[k] != fb[k]]
    assert differ and all(k.endswith(".parquet") and "/data/" in k for k in differ), differ
    for k in differ:
        ta, tb = pq.read_table(a / k), pq.read_table(b / k)
        assert ta.equals(tb)
        ha, hb = (json.loads(t.schema.metadata[b"huggingface"]) for t in (ta, tb))
        assert ha == {k: v for k, v in hb.items() if k != "fingerprint"}


def test_counted_statistics_and_parquet_options_write_the_same_data(env, tmp_path, monkeypatch):
    """``counted_stats`` and ``parquet_options`` against LeRobot's own statistics and parquet
    settings: the same videos and metadata, the same tables, the same statistics but for the
    last digits of LeRobot's float32 means and standard deviations."""
    import contextlib

    import pyarrow.parquet as pq

    import pipeline.rollouts.writer as writer

    a, b = tmp_path / "a", tmp_path / "b"
    assert _rollouts(env, a) == 0
    monkeypatch.setattr(writer, "counted_stats", lambda counts: contextlib.nullcontext(False))
    monkeypatch.setattr(writer, "parquet_options", contextlib.nullcontext)
    assert _rollouts(env, b) == 0
    fa, fb = _files(a), _files(b)
    assert fa.keys() == fb.keys()
    differ = {k for k in fa if fa[k] != fb[k]}
    assert all(k.endswith((".parquet", "stats.json")) for k in differ), differ
    assert any("/data/" in k for k in differ)
    for k in (k for k in differ if k.endswith(".parquet")):
        ta, tb = pq.read_table(a / k), pq.read_table(b / k)
        assert ta.schema.names == tb.schema.names, k
        for name in ta.schema.names:
            ca, cb = ta[name].to_pylist(), tb[name].to_pylist()
            if "/mean" in name or "/std" in name:
                np.testing.assert_allclose(np.array(ca, float), np.array(cb, float), rtol=1e-4)
            else:
                assert ca == cb, (k, name)
    for split in ("train", "val"):
        sa, sb = (json.loads((r / split / "meta/stats.json").read_text()) for r in (a, b))
        assert sa.keys() == sb.keys()
        for feature in sa:
            for stat, value in sa[feature].items():
                np.testing.assert_allclose(value, sb[feature][stat], rtol=1e-4, atol=1e-9)


@pytest.mark.parametrize("codec", ["h264", "libsvtav1"])
def test_stage_log_is_quiet_and_names_the_backend_once(env, tmp_path, capfd, codec):
    """No SVT-AV1 banner, x264 statistics, torchcodec traceback or progress bar of ``datasets``
    in the log (read at the file descriptors: the encoders print from C); one line says which
    encoder and video backend are used."""
    import yaml

    params = yaml.safe_load(env["params"].read_text())
    params["rollouts"]["rgb_codec"] = codec
    params["rollouts"]["rgb_preset"] = 12 if codec == "libsvtav1" else None
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    capfd.readouterr()
    assert main(["rollouts", "--profile", "tiny", "--params", str(path),
                 "--scenes", str(env["root"] / "scenes"), "--out", str(tmp_path / "o")]) == 0  # fmt: skip
    err = capfd.readouterr().err
    for noise in ("Svt[", "libx264", "torchcodec", "Traceback", "Map:"):
        assert noise not in err, (noise, err[:2000])
    (line,) = [x for x in err.splitlines() if "video backend" in x]
    assert codec in line and "video backend pyav" in line
