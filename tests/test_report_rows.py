"""Table II rows over seeds in the report: runs grouped by variant, intervals over seeds and
episodes, paired differences to the baseline on identical episodes, numbers-only metrics."""

from __future__ import annotations

import numpy as np
import pytest

from evaluate.rows import markdown, metrics, runs_of, table_rows
from pipeline.errors import UserError
from pipeline.runs import parse_run_name, run_name, runs


def _episodes(success, lengths=None, optimal=None, ids=None):
    n = len(success)
    ids = ids or [f"ep-{i:04d}" for i in range(n)]
    lengths = lengths or [8] * n
    optimal = optimal or [6 if i % 2 else 3 for i in range(n)]
    return [
        {"episode_id": ids[i], "success": bool(success[i]), "episode_length": lengths[i],
         "optimal_length": optimal[i]}
        for i in range(n)
    ]  # fmt: skip


def _eval(name, success, **kw):
    variant, seed = parse_run_name(name)
    return {"metrics": {"agent": name, "variant": variant, "train_seed": seed},
            "episodes": _episodes(success, **kw)}  # fmt: skip


def _bernoulli(p, n, seed):
    return (np.random.default_rng(seed).random(n) < p).tolist()


def test_run_names_round_trip():
    assert run_name("baseline", 0) == "baseline"
    assert run_name("baseline", 3) == "baseline-seed3"
    assert parse_run_name("baseline-seed3") == ("baseline", 3)
    assert parse_run_name("segmentation_region") == ("segmentation_region", 0)
    assert parse_run_name("odd-seed03") == ("odd-seed03", 0)  # not a name run_name makes
    assert runs(["a", "b"], [0, 2]) == [("a", "a", 0), ("a-seed2", "a", 2), ("b", "b", 0),
                                        ("b-seed2", "b", 2)]  # fmt: skip
    with pytest.raises(ValueError):
        run_name("a", -1)


def test_rows_group_seeds_and_pair_against_the_baseline():
    n = 400
    base = [_bernoulli(0.3, n, s) for s in (1, 2)]
    # depth succeeds wherever the baseline's first seed did, and on more episodes besides.
    extra = _bernoulli(0.3, n, 7)
    depth = [[a or b for a, b in zip(base[0], extra, strict=True)] for _ in range(2)]
    evals = {
        "baseline": _eval("baseline", base[0]),
        "baseline-seed1": _eval("baseline-seed1", base[1]),
        "depth": _eval("depth", depth[0]),
        "depth-seed1": _eval("depth-seed1", depth[1]),
        "segmentation": _eval("segmentation", base[0]),
        "random": {"metrics": {"agent": "random"}, "episodes": _episodes([False] * n)},
    }
    assert runs_of(evals) == {
        "baseline": {0: "baseline", 1: "baseline-seed1"},
        "depth": {0: "depth", 1: "depth-seed1"},
        "segmentation": {0: "segmentation"},
    }
    rows = {r.variant: r for r in table_rows(evals)}
    assert list(rows) == ["baseline", "segmentation", "depth"]  # baseline first, paper order
    assert rows["baseline"].seeds == (0, 1) and rows["segmentation"].seeds == (0,)
    s = rows["depth"].value[("success", "all")]
    assert s.mean == pytest.approx(np.mean(depth))
    d = rows["depth"].difference[("success", "all")]
    assert d.mean == pytest.approx(np.mean(depth) - np.mean(base))
    assert d.low > 0 and rows["depth"].verdict() == "better"
    # Same episodes won as one baseline seed: no difference can be shown.
    assert rows["segmentation"].verdict() == "not shown"
    assert rows["baseline"].verdict() == "-"
    # L >= 5 bucket: the odd episodes (optimal length 6) only.
    assert rows["depth"].episodes == {"all": n, "hard": n // 2}
    text = "\n".join(markdown(list(rows.values())))
    assert "| depth | 2 (0, 1) | 400 |" in text and "better" in text
    flat = metrics(list(rows.values()))
    assert all(isinstance(v, float) for row in flat.values() for v in row.values())
    assert flat["depth"]["success_all_vs_baseline"] == pytest.approx(100 * d.mean, abs=0.01)


def test_spl_per_episode_uses_the_protocol():
    evals = {
        "baseline": _eval("baseline", [True, True, False], lengths=[4, 10, 5], optimal=[4, 5, 5])
    }
    (row,) = table_rows(evals)
    # SPL: 4/4, 5/10, 0 -> mean 0.5
    assert row.value[("spl", "all")].mean == pytest.approx(0.5)


def test_rows_on_other_episodes_are_refused():
    evals = {
        "baseline": _eval("baseline", [True, False, True]),
        "depth": _eval("depth", [True, False, True], ids=["x", "y", "z"]),
    }
    with pytest.raises(UserError, match="same episodes"):
        table_rows(evals)
    twice = {
        "baseline": _eval("baseline", [True]),
        "copy": {
            "metrics": {"agent": "copy", "variant": "baseline", "train_seed": 0},
            "episodes": _episodes([True]),
        },  # fmt: skip
    }
    with pytest.raises(UserError, match="two evaluations of baseline with seed 0"):
        runs_of(twice)


def test_flat_metrics_give_what_mishearing_costs():
    """An agent evaluated by voice too gets the success gap to the true target, in points."""
    from evaluate.report import flat_metrics

    def block(success, spl):
        return {"all": {"success": success, "spl": spl}, "hard": {"success": 0.1, "spl": 0.05}}

    evals = {
        "baseline": {"metrics": {"true_target": block(0.40, 0.2), "voice": block(0.355, 0.18)}},
        "random": {"metrics": {"true_target": block(0.05, 0.01)}},
    }
    out = flat_metrics(evals)
    assert out["baseline"]["voice_minus_true_success_all"] == -4.5
    assert out["baseline"]["voice_success_all"] == 35.5 and out["baseline"]["success_all"] == 40.0
    assert "voice_minus_true_success_all" not in out["random"]


def test_training_success_and_gap_from_the_runs_curves(tmp_path):
    import json

    from evaluate.report import training_success

    evals = {
        "baseline": _eval("baseline", [True, False, False, False]),
        "baseline-seed1": _eval("baseline-seed1", [True, True, False, False]),
    }
    for name, points in (("baseline", [None, 0.2, 0.9, 0.8, 0.7]), ("baseline-seed1", [0.6])):
        (tmp_path / name).mkdir()
        curve = [{"update": i, "train_success": p} for i, p in enumerate(points)]
        (tmp_path / name / "curves.json").write_text(json.dumps(curve))
    got = training_success(tmp_path, evals)
    assert got == {"baseline": pytest.approx(0.8), "baseline-seed1": pytest.approx(0.6)}
    (row,) = table_rows(evals, training=got)
    assert row.train_success == pytest.approx(0.7)
    assert row.train_minus_test == pytest.approx(0.7 - 0.375)
    assert "| 70.0 | +32.5 |" in "\n".join(markdown([row]))
    assert metrics([row])["baseline"]["train_minus_test_success"] == pytest.approx(32.5)
    # A run without its curves gives the row no training success (never a partial mean).
    (row,) = table_rows(evals, training={"baseline": 0.8})
    assert row.train_success is None and row.train_minus_test is None
    assert training_success(None, evals) == {}


def test_training_curves_that_are_not_points_are_refused(tmp_path):
    from evaluate.report import training_success

    (tmp_path / "baseline").mkdir()
    (tmp_path / "baseline" / "curves.json").write_text('{"fake": 1}')
    with pytest.raises(UserError, match="not a list of curve points"):
        training_success(tmp_path, {"baseline": {}})
    (tmp_path / "baseline" / "curves.json").write_text("[]")
    assert training_success(tmp_path, {"baseline": {}}) == {}
