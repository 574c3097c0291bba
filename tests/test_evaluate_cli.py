"""The evaluate and report commands on the tiny profile, with stored scenes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pipeline.cli import main

PARAMS = str(Path(__file__).resolve().parents[1] / "params.yaml")
TEST_IDS = ("FloorPlan26", "FloorPlan226", "FloorPlan326", "FloorPlan426")


@pytest.fixture()
def store(tmp_path, tiny_scene, tiny_cfg):
    from pipeline.sim.store import save_scene

    root = tmp_path / "scenes"
    for i in TEST_IDS:
        save_scene(tiny_scene(i), root, tiny_cfg)
    return root


def evaluate(tmp_path, store, agent, *extra):
    out = tmp_path / "eval" / agent
    code = main(
        [
            "evaluate",
            "--agent",
            agent,
            "--profile",
            "tiny",
            "--params",
            PARAMS,
            "--scenes",
            str(store),
            "--out",
            str(out),
            "--timing",
            str(tmp_path / "timing" / f"{agent}.json"),
            *extra,
        ]
    )
    return code, out


def test_evaluate_writes_log_and_metrics(tmp_path, store, capsys):
    code, out = evaluate(tmp_path, store, "oracle")
    assert code == 0
    log = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    assert len(log) == 4 * 8
    want = {
        "scene",
        "room_type",
        "target",
        "start_key",
        "actions",
        "final_key",
        "success",
        "episode_length",
        "optimal_length",
    }
    assert want <= set(log[0])
    m = json.loads((out / "metrics.json").read_text())
    assert m["true_target"]["all"]["spl"] == pytest.approx(1.0)
    assert set(m["true_target"]["by_room_type"]) == {
        "kitchen",
        "living_room",
        "bedroom",
        "bathroom",
    }
    # No silent overwrite.
    code, _ = evaluate(tmp_path, store, "oracle")
    assert code == 2 and "--overwrite" in capsys.readouterr().err


def test_unknown_agent_and_missing_variant(tmp_path, store, capsys):
    code, _ = evaluate(tmp_path, store, "genius")
    assert code == 2 and "valid" in capsys.readouterr().err
    code, _ = evaluate(tmp_path, store, "policy")
    assert code == 2 and "--variant" in capsys.readouterr().err


def test_spoken_command_round_trip(tiny_cfg, tmp_path, monkeypatch):
    import tempfile

    from evaluate.voice import VoiceCommander
    from pipeline.speech.config import speech_config

    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    commander = VoiceCommander(speech_config(tiny_cfg), seed=3)
    a, b = commander.command_for(5, "Television"), commander.command_for(5, "Television")
    assert a == b and a.voice in speech_config(tiny_cfg).test_voices
    heard = commander.hear(commander.command_for(0, "Fridge"), "kitchen")
    assert heard.error is None and heard.target == "Fridge"
    assert commander.hear(commander.command_for(0, "Fridge"), "kitchen") is heard  # cached
    # The audio's scratch folder goes with the commander.
    assert [p.name.startswith("mvvin-voice-") for p in scratch.iterdir()] == [True]
    del commander
    assert list(scratch.iterdir()) == []


def test_voice_from_recognised_commands(tmp_path, store, capsys):
    """The agent is told the recognised target; success is judged on the true one."""
    from pipeline.config import load_config
    from pipeline.sim.episodes import sample_episodes
    from pipeline.sim.store import load_scene

    cfg = load_config("tiny", PARAMS)
    scenes = [load_scene(store / i, cfg) for i in TEST_IDS]
    episodes = sample_episodes(scenes, cfg.episodes.per_room_type, cfg.episodes.seed)
    heard = []
    for k, e in enumerate(episodes):
        others = [t for t in next(s for s in scenes if s.id == e.scene_id).targets if t != e.target]
        recognised = [e.target, None, others[0]][k % 3]
        row = {
            "episode_id": e.episode_id,
            "target": e.target,
            "command": f"go to the {e.target}",
            "voice": "en-us",
        }
        row.update(
            transcript="", recognised_target=recognised, confidence=1.0, seconds=0.1, error=None
        )
        heard.append(row)
    commands = tmp_path / "commands.jsonl"
    commands.write_text("".join(json.dumps(h) + "\n" for h in heard))
    code, out = evaluate(tmp_path, store, "oracle", "--voice-from", str(commands))
    assert code == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["true_target"]["all"]["success"] == 1.0
    assert m["speech"]["target_accuracy"] == pytest.approx(
        sum(k % 3 == 0 for k in range(len(heard))) / len(heard)
    )
    log = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    for k, r in enumerate(log):
        if k % 3 == 0:
            assert r["voice"]["success"] and r["voice"]["actions"] == r["actions"]
        elif k % 3 == 1:
            assert not r["voice"]["success"] and r["voice"]["episode_length"] == 0
    # The oracle walks to the wrong target; it succeeds only where that is also in sight.
    assert m["voice"]["all"]["success"] < 0.7
    # The report's seconds per command come from the commands' own timing summary.
    from evaluate.evaluations import load_evaluations
    from pipeline.errors import UserError

    assert (
        load_evaluations(tmp_path / "eval", tmp_path / "timing")["oracle"]["speech_seconds"] is None
    )
    summary = tmp_path / "timing" / "commands.json"
    summary.write_text(json.dumps({"commands": len(heard), "seconds_mean": 0.25}))
    assert (
        load_evaluations(tmp_path / "eval", tmp_path / "timing")["oracle"]["speech_seconds"] == 0.25
    )
    summary.write_text("{}")
    with pytest.raises(UserError, match="dvc repro commands"):
        load_evaluations(tmp_path / "eval", tmp_path / "timing")
    bad = tmp_path / "short.jsonl"
    bad.write_text("".join(json.dumps(h) + "\n" for h in heard[:3]))
    code, _ = evaluate(tmp_path, store, "random", "--voice-from", str(bad))
    assert code == 2 and "dvc repro commands" in capsys.readouterr().err


def test_commands_file_is_the_same_bytes_whatever_the_wall_clock(tmp_path, store, monkeypatch):
    """Each command's seconds go to the timing file; the commands file DVC hashes has none."""
    import itertools

    from evaluate import voice

    clock = itertools.count(1)

    def hear(self, command, room_type):  # a recogniser whose latency changes every call
        return voice.Heard(command.text, None, 0.0, next(clock) / 10, "heard nothing")

    monkeypatch.setattr(voice.VoiceCommander, "hear", hear)
    outs = []
    for run in ("a", "b"):
        out, timing = tmp_path / run / "commands.jsonl", tmp_path / run / "commands.json"
        args = ["commands", "--profile", "tiny", "--params", PARAMS, "--scenes", str(store)]
        argv = [*args, "--out", str(out), "--timing", str(timing), "--workers", "1"]
        assert main(argv) == 0  # one process: the patched recogniser
        summary = json.loads(timing.read_text())
        assert summary["commands"] == 4 * 8 and summary["seconds_mean"] > 0
        outs.append(out.read_bytes())
    assert outs[0] == outs[1] and b"seconds" not in outs[0]
    rows = [json.loads(line) for line in outs[0].decode().splitlines()]
    assert len(rows) == 4 * 8 and all(r["recognised_target"] is None for r in rows)


def test_commands_heard_by_two_processes_are_the_same_records(tmp_path, store):
    from evaluate.commands import _episodes
    from evaluate.voice import VoiceCommander, hear_episodes
    from pipeline.config import load_config
    from pipeline.speech.config import speech_config

    cfg = load_config("tiny", PARAMS)
    _, episodes = _episodes(cfg, "test", store)
    episodes = episodes[:5]
    runs = [
        hear_episodes(VoiceCommander(speech_config(cfg), seed=3), episodes, False, workers=w)
        for w in (1, 2)
    ]
    (one, one_s), (two, two_s) = runs
    assert one == two and len(one) == 5 and len(two_s) == 5
    assert [r["episode_id"] for r in two] == [e.episode_id for e in episodes]
    assert any(r["transcript"] for r in one)  # really heard, not refused
    assert main(["commands", "--profile", "tiny", "--params", PARAMS, "--scenes", str(store),
                 "--workers", "0"]) == 2  # fmt: skip


def test_export_evaluation_episode_to_mcap(tmp_path, store, tiny_scene, tiny_cfg):
    import numpy as np
    from mcap.reader import make_reader

    from evaluate.mcap_export import export_evaluation_episode

    code, out = evaluate(tmp_path, store, "oracle")
    mcap = tmp_path / "ep.mcap"
    assert (
        main(
            [
                "export-eval-mcap",
                str(out),
                "--episode",
                "2",
                "--out",
                str(mcap),
                "--profile",
                "tiny",
                "--params",
                PARAMS,
                "--scenes",
                str(store),
            ]
        )
        == 0
    )
    record = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()][2]
    n = record["episode_length"]  # states visited = actions before Done + the start
    with mcap.open("rb") as f:
        reader = make_reader(f)
        schemas = {s.name for s in reader.get_summary().schemas.values()}
        counts = {}
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert {
        "foxglove.CompressedImage",
        "foxglove.RawImage",
        "foxglove.ImageAnnotations",
        "foxglove.FrameTransform",
    } <= schemas
    assert counts["/camera/rgb"] == counts["/camera/depth"] == counts["/camera/objects"] == n
    assert counts["/tf"] == 2 * n and counts["/map"] == 1 and "/camera/attention" not in counts

    # With a policy's attention, every frame gets its top-3 boxes and scores.
    def attention(states):
        k = len(states)
        w = np.tile([0.5, 0.3, 0.2, 0, 0, 0, 0], (k, 1))
        boxes = np.tile([0.1, 0.1, 0.2, 0.2], (k, 7, 1))
        return w, boxes, np.tile([True] * 3 + [False] * 4, (k, 1))

    scene = tiny_scene(record["scene"])
    counts = export_evaluation_episode(tiny_cfg, record, scene, tmp_path / "att.mcap", attention)
    assert counts["/camera/attention"] == n
    with (tmp_path / "att.mcap").open("rb") as f:
        msgs = [
            json.loads(m.data)
            for _, c, m in make_reader(f).iter_messages()
            if c.topic == "/camera/attention"
        ]
    assert [t["text"] for t in msgs[0]["texts"]] == ["0.50", "0.30", "0.20"]


def test_timing_goes_beside_an_out_folder(tmp_path, store):
    from evaluate.evaluations import load_evaluations

    out = tmp_path / "evals" / "oracle"
    args = ["evaluate", "--agent", "oracle", "--profile", "tiny", "--params", PARAMS]
    assert main([*args, "--scenes", str(store), "--out", str(out)]) == 0
    timing = json.loads((tmp_path / "evals" / "oracle.timing.json").read_text())
    steps = json.loads((tmp_path / "evals" / "oracle.timing.steps.json").read_text())
    assert len(steps["episode_step_seconds"]) == 32 and timing["latency"]["steps"] > 0
    assert "episode_step_seconds" not in timing
    # The evaluation folder itself holds no wall-clock figure.
    assert not (out / "timing.json").exists()
    assert "latency" not in json.loads((out / "metrics.json").read_text())
    evals = load_evaluations(tmp_path / "evals")
    assert list(evals) == ["oracle"] and evals["oracle"]["latency"]["steps"] > 0


def test_timing_files_that_disagree_are_refused_by_name(tmp_path, store):
    """The summary (DVC's metrics) and the per-step times (a plain output beside it) must
    come from one run of one evaluation; a missing, old or mixed file names itself."""
    from evaluate.evaluations import load_evaluations
    from pipeline.errors import UserError

    code, out = evaluate(tmp_path, store, "random")
    assert code == 0
    timing_root = tmp_path / "timing"
    summary, steps_file = timing_root / "random.json", timing_root / "random.steps.json"
    good_summary, good_steps = summary.read_text(), steps_file.read_text()
    assert load_evaluations(tmp_path / "eval", timing_root)["random"]["latency"]["steps"] > 0

    def refused(match: str) -> None:
        with pytest.raises(UserError, match=match) as e:
            load_evaluations(tmp_path / "eval", timing_root)
        assert "dvc repro reference@random" in str(e.value)
        summary.write_text(good_summary)
        steps_file.write_text(good_steps)

    steps_file.unlink()
    refused(f"{steps_file} is missing")
    # The layout before the split: the lists and the agent's name inside the metrics file.
    old = {**json.loads(good_summary), "agent": "random", **json.loads(good_steps)}
    summary.write_text(json.dumps(old))
    refused(f"{summary} is not a timing summary of numbers only")
    per_episode = json.loads(good_steps)["episode_step_seconds"]
    steps_file.write_text(json.dumps({"episode_step_seconds": per_episode[:-1]}))
    refused("they come from different runs")
    # Same steps in all, but not those of episodes.jsonl's episodes.
    i = next(k for k, ts in enumerate(per_episode) if len(ts) > 1)
    moved = [list(ts) for ts in per_episode]
    moved[i - 1 if i else i + 1].append(moved[i].pop())
    steps_file.write_text(json.dumps({"episode_step_seconds": moved}))
    refused(f"{steps_file} does not time the steps of")
