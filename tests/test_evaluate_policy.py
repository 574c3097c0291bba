"""The production evaluation path on small trained checkpoints: ``evaluate --agent policy``,
``PolicyAgent.play`` (``train.policy.run_episodes``), ``checkpoint_for``, Fig. 6 attention, the report and its cross-checks.

Two tiny variants (baseline, region self-attention) are trained once per module on generated
caches (``train.synthetic``) of the tiny profile's scenes, through a params copy whose
featurize sources are ``synthetic`` and whose profile trains exactly these two rows.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from pipeline.cli import main
from pipeline.errors import UserError
from train.model import KEEP

REPO = Path(__file__).resolve().parents[1]
VARIANTS = ("baseline", "region_attention")


@pytest.fixture(scope="module")
def trained(tmp_path_factory, tiny_scene):
    """(root, params, store, models): a params copy, the stored scenes, two trained variants
    and a copy of the evaluation folders (oracle, random, both variants)."""
    from pipeline.config import compose, load_config
    from pipeline.sim.scene import scene_ids
    from pipeline.sim.store import save_scene
    from train.driver import train
    from train.synthetic import SMALL_SHAPES, write_synthetic_caches

    root = tmp_path_factory.mktemp("policy_eval")
    tiny = compose("tiny", REPO / "conf")
    tiny["featurize"] = {**tiny.get("featurize", {})}
    for m in SMALL_SHAPES:
        tiny["featurize"][m] = {"source": "synthetic"}
    tiny["train"] = {
        **tiny["train"],
        "variants": list(VARIANTS),
        "features": str(root / "features"),
        "episodes": 16,
        "num_envs": 8,
        "eval_every": 8,
        "pretrain_updates": 2,
        "imitation_episodes": 8,
    }
    (root / "params.yaml").write_text(yaml.safe_dump(tiny, sort_keys=False))
    cfg = load_config("tiny", root / "params.yaml")
    store = root / "scenes"
    scenes = {}
    for s in scene_ids(cfg.scenes):
        scene = tiny_scene(s.id)  # the same settings: shared with the other tests
        save_scene(scene, store, cfg)
        scenes.setdefault(s.split, []).append(scene)
    for split, ss in scenes.items():
        write_synthetic_caches(root / "features", split, ss, seed=len(split))
    models = root / "models"
    for v in VARIANTS:
        train(cfg, v, models / v, scenes=scenes, progress=False)
    evals = root / "eval"
    for agent in ("oracle", "random"):
        assert run_evaluate(root, store, ["--agent", agent], evals / agent) == 0
    for v in VARIANTS:
        ck = models / v / "checkpoints" / "best.pt"
        assert (
            run_evaluate(root, store, ["--agent", "policy", "--checkpoint", str(ck)], evals / v)
            == 0
        )
    return root, cfg, store, models, scenes


def timing_of(out: Path) -> Path:
    """Tests keep evaluations in X/eval/NAME and their timing files in X/timing/NAME.json."""
    return out.parent.parent / "timing" / f"{out.name}.json"


def run_evaluate(root, store, agent_args, out, *extra) -> int:
    return main(
        ["evaluate", *agent_args, "--profile", "tiny", "--params", str(root / "params.yaml"),
         "--scenes", str(store), "--out", str(out), "--timing", str(timing_of(out)),
         "--overwrite", *extra]
    )  # fmt: skip


def run_report(root, store, evals, out, timing_out=None) -> int:
    extra = [] if timing_out is None else ["--timing-out", str(timing_out)]
    return main(
        ["report", "--profile", "tiny", "--params", str(root / "params.yaml"), "--evals",
         str(evals), "--out", str(out), "--scenes", str(store), "--metrics",
         str(out.parent / f"{out.name}_metrics.json"), "--timing", str(evals.parent / "timing"),
         *extra]
    )  # fmt: skip


def copy_evaluations(root: Path, dest: Path) -> Path:
    shutil.copytree(root / "eval", dest / "eval")
    shutil.copytree(root / "timing", dest / "timing")
    return dest / "eval"


def read_log(folder: Path) -> list[dict]:
    return [json.loads(x) for x in (folder / "episodes.jsonl").read_text().splitlines()]


def test_an_evaluation_leaves_no_scratch_behind(trained, tmp_path, monkeypatch):
    """The attention figure is drawn in a scratch folder that goes once it is copied."""
    import tempfile

    root, cfg, store, models, _ = trained
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    ck = models / "region_attention" / "checkpoints" / "best.pt"
    out = tmp_path / "eval" / "region_attention"
    assert run_evaluate(root, store, ["--agent", "policy", "--checkpoint", str(ck)], out) == 0
    assert (out / "attention.png").stat().st_size > 1000
    assert list(scratch.iterdir()) == []


def test_an_evaluation_without_an_input_zeroes_it_and_says_so(
    trained, tmp_path, monkeypatch, capsys
):
    """``--without rgb``: every step of every episode goes to the network with the rgb
    A-tensor's keep at 0 (so the features it reads do not matter); the metrics name the
    withheld input; an input the policy lacks and a missing --out are refused."""
    import train.learners as learners

    root, cfg, store, models, _ = trained
    seen = []
    real = learners.forward

    def recording(model, params, obs, *a):
        seen.append(obs.get(KEEP))
        return real(model, params, obs, *a)

    monkeypatch.setattr(learners, "forward", recording)
    ck = models / "baseline" / "checkpoints" / "best.pt"
    out = tmp_path / "eval" / "baseline_without_rgb"
    args = ["--agent", "policy", "--checkpoint", str(ck), "--without", "rgb"]
    assert run_evaluate(root, store, args, out) == 0
    assert json.loads((out / "metrics.json").read_text())["withheld_inputs"] == ["rgb"]
    assert seen and all(set(k) == {"rgb"} and not k["rgb"].any() for k in seen)
    steps = sum(r["episode_length"] for r in read_log(out))
    assert steps > 0
    seen.clear()
    assert run_evaluate(root, store, args[:4], tmp_path / "eval" / "baseline") == 0
    assert seen and all(k is None for k in seen)
    capsys.readouterr()
    assert main(["evaluate", *args[:4], "--without", "depth", "--profile", "tiny", "--params",
                 str(root / "params.yaml"), "--scenes", str(store), "--out",
                 str(tmp_path / "x")]) != 0  # fmt: skip
    assert "--without depth: not an input of this policy" in capsys.readouterr().err
    assert main(["evaluate", *args, "--profile", "tiny", "--params", str(root / "params.yaml"),
                 "--scenes", str(store)]) != 0  # fmt: skip
    assert "--without needs --out" in capsys.readouterr().err
    assert run_evaluate(root, store, ["--agent", "random", "--without", "rgb"],
                        tmp_path / "eval" / "random_without_rgb") != 0  # fmt: skip
    assert "--without needs --agent policy" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()


def test_policy_evaluation_logs_every_episode_with_measured_step_times(trained):
    from pipeline.protocol import max_steps

    root, cfg, *_ = trained
    for v in VARIANTS:
        folder = root / "eval" / v
        log = read_log(folder)
        metrics = json.loads((folder / "metrics.json").read_text())
        assert len(log) == metrics["true_target"]["all"]["episodes"] == 4 * 8
        assert metrics["agent"] == v
        measured = json.loads(timing_of(folder).read_text())
        steps_file = timing_of(folder).with_name(f"{v}.steps.json")
        timing = json.loads(steps_file.read_text())["episode_step_seconds"]
        for rec, steps in zip(log, timing, strict=True):
            assert len(steps) == rec["episode_length"] <= max_steps(rec["room_type"])
            assert rec["success"] == (rec["actions"][-1:] == ["Done"] and rec["success"])
        flat = [t for ts in timing for t in ts]
        # Each step is timed on its own: the times differ (not an episode's mean repeated).
        assert len(set(flat)) > len(timing)
        assert measured["latency"]["steps"] == len(flat)
        # DVC's metrics file holds summary numbers only; the lists are in the steps file.
        assert set(measured) == {"latency"} and all(
            isinstance(x, int | float) for x in measured["latency"].values()
        )
        # The evaluation folder holds nothing that changes from run to run.
        assert "latency" not in metrics and not (folder / "timing.json").exists()


def test_play_judges_success_on_the_true_target(trained):
    from evaluate.policy import PolicyAgent
    from pipeline.sim.episodes import sample_episodes

    root, cfg, store, models, scenes = trained
    agent = PolicyAgent.load(cfg, checkpoint=models / "baseline/checkpoints/best.pt")
    ep = sample_episodes(scenes["test"], 1, seed=3)[0]
    scene = next(s for s in scenes["test"] if s.id == ep.scene_id)
    rec, seconds = agent.play(scene, ep, "test", scenes["test"], seed=0)
    assert len(seconds) == rec["episode_length"] and all(s > 0 for s in seconds)
    # Replaying the actions in the scene graph gives the logged final state and verdict.
    state = scene.graph.index(rec["start_key"])
    for a in rec["actions"]:
        if a == "Done":
            break
        state = scene.graph.step(state, ["MoveAhead", "RotateLeft", "RotateRight", "LookUp",
                                         "LookDown", "Done"].index(a))  # fmt: skip
    assert scene.graph.key(state) == rec["final_key"]
    done = rec["actions"][-1:] == ["Done"]
    assert rec["success"] == (done and bool(scene.target_visible(ep.target)[state]))


def test_checkpoint_for_names_the_valid_variants(trained, tmp_path):
    from evaluate.policy import checkpoint_for

    root, cfg, _, models, _ = trained
    with pytest.raises(UserError, match=r"unknown variant 'basline' \(did you mean 'baseline'"):
        checkpoint_for("basline", cfg, models)
    assert checkpoint_for("baseline", cfg, models) == models / "baseline/checkpoints/best.pt"
    with pytest.raises(UserError, match=r"dvc repro train@depth"):
        checkpoint_for("depth", cfg, models)


def test_attention_goes_through_the_policys_standardisation(trained):
    from evaluate.attention import attention_weights
    from evaluate.mcap_export import policy_attention
    from evaluate.policy import PolicyAgent
    from featurize.modalities.region import RegionProcessor

    root, cfg, store, models, scenes = trained
    agent = PolicyAgent.load(cfg, checkpoint=models / "region_attention/checkpoints/best.pt")
    proc = agent.policy.model.processors["region_attention"]
    assert proc.standardised  # the tiny profile standardises features
    cache = agent.data(scenes["test"], "test").caches["region"]
    rows = cache.gather(scenes["test"][0].id, np.arange(12))
    w = attention_weights(proc, rows["features"], rows["mask"])
    # A plain processor with the same weights, fed the standardised features, agrees.
    plain = RegionProcessor(proc.fc.in_features, attention=True)
    plain.load_state_dict(proc.state_dict(), strict=False)
    mean, std = proc.in_mean.numpy(), proc.in_std.numpy()
    f = (np.asarray(rows["features"], np.float32) - mean) / std
    with torch.no_grad():
        want = plain.values_and_weights(
            {"features": torch.from_numpy(f), "mask": torch.from_numpy(rows["mask"])}
        )[1].numpy()
    assert np.allclose(w, want, atol=1e-5)
    # ...and the unstandardised shortcut would not (the features are far from standard).
    with torch.no_grad():
        raw = plain.values_and_weights(
            {"features": torch.from_numpy(np.asarray(rows["features"], np.float32)),
             "mask": torch.from_numpy(rows["mask"])}
        )[1].numpy()  # fmt: skip
    assert not np.allclose(w, raw, atol=1e-3)
    valid = rows["mask"].any(1)
    assert np.allclose(w[valid].sum(1), 1.0, atol=1e-5) and (w[~rows["mask"]] == 0).all()
    attention = policy_attention(agent, scenes["test"][0], "test", scenes["test"])
    aw, boxes, mask = attention(list(range(12)))
    assert np.allclose(aw, w, atol=1e-6) and (mask == rows["mask"]).all()
    # The Fig. 6 strip was drawn for this policy and not for the baseline.
    assert (root / "eval/region_attention/attention.png").stat().st_size > 1000
    assert not (root / "eval/baseline/attention.png").exists()


def test_report_of_every_trained_row(trained, tmp_path):
    root, cfg, store, *_ = trained
    assert run_report(root, store, root / "eval", tmp_path / "report") == 0
    md = (tmp_path / "report/report.md").read_text()
    for v in (*VARIANTS, "oracle", "random"):
        assert f"| {v} |" in md
    assert "| oracle | 100.0 [100.0, 100.0]" in md
    assert (
        "Segmentation + Region (Feature) | 17.27 | 48.70" in md and "not directly comparable" in md
    )
    out = tmp_path / "report"
    for png in ("bars.png", "success_by_length.png", "trajectories.png",
                "attention_region_attention.png"):  # fmt: skip
        assert (out / png).stat().st_size > 1000, png
    # The wall-clock figures go beside the report folder, not into it.
    assert "ms per step" not in md and "inference_time" not in md and "Wall-clock" in md
    timing = tmp_path / "report.timing"
    assert (timing / "inference_time.png").stat().st_size > 1000
    assert not (out / "inference_time.png").exists()
    timed = (timing / "report.md").read_text()
    assert "| baseline |" in timed and "ms per step" in timed and "inference_time.png" in timed
    # The report names where they went (outside the working directory: the whole path).
    assert f"written to `{(timing / 'report.md').resolve().as_posix()}`" in md
    flat = json.loads((out / "metrics.json").read_text())
    assert flat["oracle"]["spl_all"] == 100.0 and flat["random"]["spl_all"] < 50
    assert json.loads((tmp_path / "report_metrics.json").read_text()) == flat


def test_report_folder_does_not_change_with_the_wall_clock(trained, tmp_path):
    """Evaluations timed anew (every step and command slower) give a report folder of the same
    bytes; only the wall-clock report beside it changes."""
    root, cfg, store, *_ = trained
    evals = copy_evaluations(root, tmp_path)
    timing_out = tmp_path / "wall_clock"  # one place for both: the report names it
    assert run_report(root, store, evals, tmp_path / "first", timing_out) == 0
    timed = [(timing_out / "report.md").read_text()]
    for f in (tmp_path / "timing").glob("*.json"):
        data = json.loads(f.read_text())
        if f.name.endswith(".steps.json"):
            data["episode_step_seconds"] = [
                [3 * t for t in ep] for ep in data["episode_step_seconds"]
            ]
        elif "latency" in data:
            data["latency"] = {k: v if k == "steps" else 3 * v for k, v in data["latency"].items()}
        f.write_text(json.dumps(data))
    assert run_report(root, store, evals, tmp_path / "second", timing_out) == 0
    timed.append((timing_out / "report.md").read_text())
    first, second = tmp_path / "first", tmp_path / "second"
    names = sorted(p.name for p in first.iterdir())
    assert names == sorted(p.name for p in second.iterdir())
    for name in names:
        assert (first / name).read_bytes() == (second / name).read_bytes(), name
    assert timed[0] != timed[1]


def test_report_messages(trained, tmp_path, capsys):
    root, cfg, store, *_ = trained
    evals = copy_evaluations(root, tmp_path)
    log = evals / "baseline/episodes.jsonl"
    lines = log.read_text().splitlines()
    log.write_text("\n".join(lines[:20]) + "\n")
    assert run_report(root, store, evals, tmp_path / "r") == 2
    err = capsys.readouterr().err
    assert (
        "counts 32 episodes, episodes.jsonl has 20" in err and "dvc repro evaluate@baseline" in err
    )
    log.write_text("\n".join(lines[:-1]) + "\n" + lines[-1][:15] + "\n")
    assert run_report(root, store, evals, tmp_path / "r") == 2
    err = capsys.readouterr().err
    assert f"{log}:32: not valid JSON" in err
    shutil.rmtree(evals / "baseline")
    assert run_report(root, store, evals, tmp_path / "r") == 2
    err = capsys.readouterr().err
    assert "baseline is missing, but profile 'tiny' trains baseline" in err
    assert "dvc repro evaluate@baseline" in err


def test_evaluation_refuses_caches_from_other_encoders(trained, tmp_path, capsys):
    root, cfg, store, models, _ = trained
    # A checkpoint trained on another encoder's caches than the test caches.
    ck = torch.load(models / "baseline/checkpoints/best.pt", weights_only=False)
    ck["inputs"]["train"]["rgb"]["encoder"] = "resnet18"
    other = tmp_path / "other.pt"
    torch.save(ck, other)
    code = run_evaluate(
        root, store, ["--agent", "policy", "--checkpoint", str(other)], tmp_path / "e"
    )
    err = capsys.readouterr().err
    assert code == 2 and "encoder='synthetic'" in err and "'resnet18'" in err
    assert "dvc repro featurize@rgb" in err and not (tmp_path / "e").exists()
    # A test cache whose metadata says another encoder than the config asks for.
    features = tmp_path / "features"
    shutil.copytree(root / "features", features)
    meta = features / "test/rgb/meta.json"
    m = json.loads(meta.read_text())
    m["encoder"] = "resnet18"
    meta.write_text(json.dumps(m))
    ck = torch.load(models / "baseline/checkpoints/best.pt", weights_only=False)
    ck["config"]["train"]["features"] = str(features)
    moved = tmp_path / "moved.pt"
    torch.save(ck, moved)
    code = run_evaluate(
        root, store, ["--agent", "policy", "--checkpoint", str(moved)], tmp_path / "e"
    )
    err = capsys.readouterr().err
    assert code == 2 and str(features / "test/rgb") in err and "dvc repro featurize@rgb" in err


@pytest.mark.parametrize("damage", ["empty", "truncated", "not a checkpoint"])
def test_damaged_checkpoint_is_a_clear_error(trained, tmp_path, capsys, damage):
    root, cfg, store, models, _ = trained
    good = (models / "baseline/checkpoints/best.pt").read_bytes()
    bad = tmp_path / "bad.pt"
    if damage == "empty":
        bad.write_bytes(b"")
    elif damage == "truncated":
        bad.write_bytes(good[: len(good) // 2])
    else:
        torch.save({"weights": torch.zeros(3)}, bad)
    code = run_evaluate(
        root, store, ["--agent", "policy", "--checkpoint", str(bad)], tmp_path / "e"
    )
    err = capsys.readouterr().err
    assert code == 2 and str(bad) in err and "dvc repro train@" in err
    assert "Traceback" not in err


def test_torn_voice_commands_name_the_file(trained, tmp_path, capsys):
    root, cfg, store, models, _ = trained
    heard = tmp_path / "commands.jsonl"
    heard.write_text('{"episode_id": "kitchen-0000"}\n{"episode_id": "kitch')
    code = run_evaluate(
        root, store, ["--agent", "oracle"], tmp_path / "e", "--voice-from", str(heard)
    )
    err = capsys.readouterr().err
    assert code == 2 and f"{heard}:2: not valid JSON" in err and "dvc repro commands" in err


def test_a_second_evaluation_of_the_same_output_is_refused(trained, tmp_path, capsys):
    from pipeline.outputs import output_lock

    root, cfg, store, *_ = trained
    out = tmp_path / "e"
    with output_lock(out):
        # The lock is per process: a second holder in this process is refused like another.
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        q = ctx.Queue()
        p = ctx.Process(target=_evaluate_in_child, args=(str(root), str(store), str(out), q))
        p.start()
        p.join(120)
        code, err = q.get(timeout=5)
    assert code == 2 and "being written by another process" in err and str(out) in err
    assert not out.exists()


def _evaluate_in_child(root, store, out, q):
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stderr(buf):
        code = run_evaluate(Path(root), store, ["--agent", "oracle"], Path(out))
    q.put((code, buf.getvalue()))


def test_nan_test_features_are_refused_before_any_episode(trained, tmp_path, capsys):
    root, cfg, store, models, _ = trained
    features = tmp_path / "features"
    shutil.copytree(root / "features", features)
    f = features / "test/rgb/features.npy"
    a = np.load(f)
    a[3] = np.nan
    np.save(f, a)
    ck = torch.load(models / "baseline/checkpoints/best.pt", weights_only=False)
    ck["config"]["train"]["features"] = str(features)
    moved = tmp_path / "moved.pt"
    torch.save(ck, moved)
    out = tmp_path / "e"
    code = run_evaluate(root, store, ["--agent", "policy", "--checkpoint", str(moved)], out)
    err = capsys.readouterr().err
    assert code == 2 and str(features / "test/rgb") in err and "dvc repro featurize@rgb" in err
    assert "Traceback" not in err and not out.exists()


def test_the_report_names_its_wall_clock_figures_where_they_go(tmp_path, monkeypatch):
    from evaluate.report import _where_timing_goes

    monkeypatch.chdir(tmp_path)
    assert _where_timing_goes(Path("reports/timing")) == (
        "are written to `reports/timing/report.md`"
    )
    assert _where_timing_goes(tmp_path / "reports" / "x.timing") == (
        "are written to `reports/x.timing/report.md`"
    )
    elsewhere = tmp_path.parent / "elsewhere"
    assert _where_timing_goes(elsewhere) == f"are written to `{elsewhere.as_posix()}/report.md`"
    assert "--timing-out" in _where_timing_goes(None)
