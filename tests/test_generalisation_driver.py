"""The generalisation driver's summary: rows paired within an arm and across arms."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from evaluate.stats import paired_difference
from pipeline.runs import run_name

REPO = Path(__file__).resolve().parents[1]
X2, X3 = "scenes20_app1_ep250_x2_fp32", "scenes20_app1_ep250_x3_fp32"


@pytest.fixture(scope="module")
def driver():
    spec = importlib.util.spec_from_file_location(
        "generalisation", REPO / "scripts" / "generalisation.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _write_run(
    ws: Path, variant: str, seed: int, success: np.ndarray, ids: list[str], tail: str = ""
) -> None:
    name = run_name(variant, seed)
    for split in (f"eval{tail}", f"eval_train{tail}"):
        d = ws / "datasets" / split / name
        d.mkdir(parents=True)
        rows = [{"episode_id": i, "success": bool(s), "target": "Television"}
                for i, s in zip(ids, success, strict=True)]  # fmt: skip
        (d / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        spl = float(success.mean()) / 2
        (d / "metrics.json").write_text(json.dumps({"true_target": {"all": {"spl": spl}}}))
    m = ws / "datasets" / "models" / name
    m.mkdir(parents=True, exist_ok=True)
    (m / "metrics.json").write_text(
        json.dumps({"final": {"train_success": 0.5, "val_success": 0.3}, "best_val_success": 0.4})
    )


def _arm(work: Path, arm: str, rows: dict[str, np.ndarray], ids: list[str], tail: str = "") -> None:
    ws = work / arm
    meta = ws / "datasets" / "features" / "train" / "rgb" / "meta.json"
    meta.parent.mkdir(parents=True, exist_ok=True)
    meta.write_text(json.dumps({"rows": 123}))
    for variant, x in rows.items():
        for seed, success in enumerate(x):
            _write_run(ws, variant, seed, success, ids, tail)


def test_rows_pair_within_and_across_arms(driver, tmp_path):
    rng = np.random.default_rng(3)
    ids = [f"ep{i:03d}" for i in range(60)]
    x2 = {"baseline": rng.random((2, 60)) < 0.3, "depth": rng.random((2, 60)) < 0.5}
    x3 = {"baseline": rng.random((3, 60)) < 0.4, "depth": rng.random((3, 60)) < 0.7}
    _arm(tmp_path, X2, x2, ids)
    _arm(tmp_path, X3, x3, ids)
    variants = ["baseline", "depth"]
    results = {a: driver.finished(tmp_path / a, variants, [0, 1, 2]) for a in (X2, X3)}
    versus = driver.parse_versus(
        ["depth:baseline", f"{X3}/depth:{X2}/baseline"], [X2, X3], variants
    )
    summary = driver.summarise(results, tmp_path, versus)

    across = summary[X3]["variants"]["depth"][f"test_success_minus_{X2}/baseline"]
    want = paired_difference(x3["depth"].astype(float), x2["baseline"].astype(float), seed=0)
    assert across == pytest.approx(want.as_list())
    assert across[0] == pytest.approx(x3["depth"].mean() - x2["baseline"].mean())
    for arm, rows in ((X2, x2), (X3, x3)):
        within = summary[arm]["variants"]["depth"]["test_success_minus_baseline"]
        assert within[0] == pytest.approx(rows["depth"].mean() - rows["baseline"].mean())
    # The explicit cross-arm pair is kept under its own arm only.
    assert f"test_success_minus_{X3}/baseline" not in summary[X2]["variants"]["depth"]


def test_rows_of_other_episodes_do_not_pair(driver, tmp_path):
    rng = np.random.default_rng(4)
    ids = [f"ep{i:03d}" for i in range(20)]
    _arm(tmp_path, X2, {"baseline": rng.random((1, 20)) < 0.5}, ids)
    _arm(tmp_path, X3, {"depth": rng.random((1, 20)) < 0.5}, [i + "b" for i in ids])
    variants = ["baseline", "depth"]
    results = {a: driver.finished(tmp_path / a, variants, [0]) for a in (X2, X3)}
    versus = driver.parse_versus([f"{X3}/depth:{X2}/baseline"], [X2, X3], variants)
    with pytest.raises(SystemExit, match=f"{X3}/depth played other test episodes than {X2}/"):
        driver.summarise(results, tmp_path, versus)


def test_last_checkpoint_rows_pair_with_the_best_checkpoints(driver, tmp_path):
    rng = np.random.default_rng(5)
    ids = [f"ep{i:03d}" for i in range(40)]
    best = {"baseline": rng.random((3, 40)) < 0.3}
    last = {"baseline": rng.random((3, 40)) < 0.5}
    _arm(tmp_path, X3, best, ids)
    # Only seeds 0 and 1 have a last-checkpoint evaluation so far: seed 2 is left out.
    _arm(tmp_path, X3, {"baseline": last["baseline"][:2]}, ids, tail="_last")
    results = {X3: driver.finished(tmp_path / X3, ["baseline"], [0, 1, 2], "last")}
    assert sorted(results[X3]["runs"]["baseline"]) == [0, 1]
    row = driver.summarise(results, tmp_path, checkpoint="last")[X3]["variants"]["baseline"]
    assert row["seeds"] == [0, 1]
    assert row["best_val_success"] == [0.4, 0.4] and row["final_val_success"] == [0.3, 0.3]
    assert row["test_success"][0] == pytest.approx(last["baseline"][:2].mean())
    assert row["test_success_best_checkpoint"][0] == pytest.approx(best["baseline"][:2].mean())
    want = paired_difference(last["baseline"][:2].astype(float), best["baseline"][:2].astype(float))
    assert row["test_success_minus_best_checkpoint"] == pytest.approx(want.as_list())
    assert "train_scenes_success_minus_best_checkpoint" in row
    paths = driver.run_paths(tmp_path / X3, "baseline-seed1", "last")
    assert paths["eval"] == tmp_path / X3 / "datasets" / "eval_last" / "baseline-seed1"
    with pytest.raises(ValueError, match="one of best, last"):
        driver.run_paths(tmp_path / X3, "baseline", "first")


@pytest.mark.parametrize(
    ("pair", "message"),
    [
        ("depth", "a pair is A:B"),
        ("depth:rgb", "row 'rgb' is not one of --variants"),
        (f"nowhere/depth:{X2}/baseline", "arm 'nowhere' is not one of --arms"),
        (f"{X2}/depth:baseline", "in both operands"),
        (f"{X2}/depth:{X2}/depth", "against itself"),
    ],
)
def test_bad_versus_pairs_say_what_is_wrong(driver, pair, message):
    with pytest.raises(ValueError, match=message):
        driver.parse_versus([pair], [X2, X3], ["baseline", "depth"])


def _prepared_arm(ws: Path, name: str, files: tuple[str, ...]) -> Path:
    """An arm workspace with its scenes, rollouts and rgb caches made and run ``name``'s
    ``files`` (under its model folder); returns that folder."""
    for d in ("scenes", "rollouts/test", "features/test/rgb"):
        (ws / "datasets" / d).mkdir(parents=True)
    (ws / "params.yaml").write_text("variants:\n  baseline:\n    inputs: [rgb]\n")
    model = ws / "datasets" / "models" / name
    (model / "checkpoints").mkdir(parents=True)
    for f in files:
        (model / f).write_bytes(b"{}" if f.endswith(".json") else b"")
    return model


def _fake_runs(driver, monkeypatch, ws: Path, model: Path) -> list[list[str]]:
    """Stand in for the driver's commands: ``train`` writes the run's metrics.json, ``evaluate``
    its evaluation's; returns the list the commands are recorded in."""
    calls = []

    def fake_run(cmd, cwd, log):
        calls.append(cmd)
        if cmd[3] == "train":
            (model / "metrics.json").write_text("{}")
        elif cmd[3] == "evaluate":
            out = Path(cmd[cmd.index("--out") + 1]) if "--out" in cmd else None
            out = out or ws / "datasets" / "eval" / model.name
            out.mkdir(parents=True)
            (out / "metrics.json").write_text("{}")
        return 0.0

    monkeypatch.setattr(driver, "run", fake_run)
    return calls


@pytest.mark.parametrize("checkpoint", ["best", "last"])
def test_arm_run_evaluates_the_named_checkpoint(driver, tmp_path, monkeypatch, checkpoint):
    ws = tmp_path / X3
    model = _prepared_arm(ws, "baseline-seed1", ("checkpoints/best.pt", "metrics.json"))
    calls = _fake_runs(driver, monkeypatch, ws, model)
    res = driver.arm_run(ws, {}, ["baseline"], [1], log=None, checkpoint=checkpoint)
    paths = driver.run_paths(ws, "baseline-seed1", checkpoint)
    assert res["runs"] == {"baseline": {1: {k: str(p) for k, p in paths.items()}}}
    evals = [c for c in calls if "evaluate" in c]
    assert len(evals) == 2 and not any("train" in c[:4] for c in calls)  # trained already
    for c in evals:
        if checkpoint == "last":
            assert c[c.index("--checkpoint") + 1] == str(model / "checkpoints" / "last.pt")
        else:
            assert "--checkpoint" not in c and c[c.index("--seed") + 1] == "1"
    assert all((p / "metrics.json").exists() for p in (paths["eval"], paths["eval_train"]))
    # Run again: everything is there, so only the profile is written.
    calls.clear()
    driver.arm_run(ws, {}, ["baseline"], [1], log=None, checkpoint=checkpoint)
    assert [c[3] for c in calls] == ["profile"]


@pytest.mark.parametrize("checkpoint", ["best", "last"])
def test_arm_run_resumes_a_cut_run_before_evaluating(driver, tmp_path, monkeypatch, checkpoint):
    ws = tmp_path / X3
    # A run cut before its end: checkpoints, no metrics.json.
    model = _prepared_arm(ws, "baseline", ("checkpoints/best.pt", "checkpoints/last.pt"))
    calls = _fake_runs(driver, monkeypatch, ws, model)
    driver.arm_run(ws, {}, ["baseline"], [0], log=None, checkpoint=checkpoint)
    assert [c[3] for c in calls] == ["profile", "train", "evaluate", "evaluate"]


def _write_without(ws: Path, name: str, withheld: str, success: np.ndarray, ids: list[str]) -> None:
    for split in ("test", "train"):
        d = ws / "datasets" / f"eval_without_{withheld}" / split / name
        d.mkdir(parents=True)
        rows = [{"episode_id": i, "success": bool(s), "target": "Television"}
                for i, s in zip(ids, success, strict=True)]  # fmt: skip
        (d / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        (d / "metrics.json").write_text("{}")


def test_withheld_input_rows_pair_with_every_input(driver, tmp_path):
    rng = np.random.default_rng(6)
    ids = [f"ep{i:03d}" for i in range(50)]
    full = {"baseline": rng.random((2, 50)) < 0.3, "depth": rng.random((2, 50)) < 0.6}
    _arm(tmp_path, X2, full, ids)
    without = rng.random((2, 50)) < 0.2
    for seed in (0, 1):
        _write_without(tmp_path / X2, run_name("depth", seed), "depth", without[seed], ids)
    # The baseline has a without-depth evaluation for seed 0 only: its row gets none.
    _write_without(tmp_path / X2, run_name("baseline", 0), "depth", without[0], ids)
    results = {X2: driver.finished(tmp_path / X2, ["baseline", "depth"], [0, 1])}
    rows = driver.summarise(results, tmp_path, withheld=["depth"])[X2]["variants"]
    for key in ("test", "train_scenes"):
        got = rows["depth"][f"{key}_success_without_depth"][0]
        assert got == pytest.approx(without.mean())
        want = paired_difference(without.astype(float), full["depth"].astype(float), seed=0)
        got = rows["depth"][f"{key}_success_without_depth_minus_with"]
        assert got == pytest.approx(want.as_list())
        assert f"{key}_success_without_depth" not in rows["baseline"]


def test_withheld_input_rows_of_other_episodes_are_refused(driver, tmp_path):
    rng = np.random.default_rng(7)
    ids = [f"ep{i:03d}" for i in range(10)]
    _arm(tmp_path, X2, {"depth": rng.random((1, 10)) < 0.5}, ids)
    other = [i + "b" for i in ids]
    _write_without(tmp_path / X2, run_name("depth", 0), "depth", rng.random(10) < 0.5, other)
    results = {X2: driver.finished(tmp_path / X2, ["depth"], [0])}
    with pytest.raises(SystemExit, match="without depth, other test episodes"):
        driver.summarise(results, tmp_path, withheld=["depth"])


def test_versus_pairs_without_a_finished_row_are_named(driver, tmp_path, capsys):
    rng = np.random.default_rng(8)
    ids = [f"ep{i:03d}" for i in range(10)]
    _arm(tmp_path, X2, {"baseline": rng.random((1, 10)) < 0.5}, ids)
    _arm(tmp_path, X3, {"baseline": rng.random((1, 10)) < 0.5,
                        "depth": rng.random((1, 10)) < 0.5}, ids)  # fmt: skip
    variants = ["baseline", "depth"]
    results = {a: driver.finished(tmp_path / a, variants, [0]) for a in (X2, X3)}
    versus = driver.parse_versus(["depth:baseline"], [X2, X3], variants)
    summary = driver.summarise(results, tmp_path, versus)
    assert "test_success_minus_baseline" in summary[X3]["variants"]["depth"]
    err = capsys.readouterr().err
    assert f"--versus {X2}/depth:{X2}/baseline: a row has no finished run" in err
    assert f"{X3}/depth" not in err
