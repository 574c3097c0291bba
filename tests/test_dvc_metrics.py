"""DVC's own commands on the generated dvc.yaml: the real ``report`` stage over evaluations
whose metrics change between two commits, ``dvc metrics diff``, ``dvc exp show`` with numbers
only in every metrics file, and a second clone's ``dvc pull`` leaving ``dvc status`` clean.

The reference agents' evaluations are real (the tiny profile's test scenes, evaluated as their
stages' commands do); the trained rows' evaluations are copies of them, and every other stage's
outputs are faked; all are committed to DVC, so nothing is trained and only the report runs."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from conftest import REPO

from pipeline.cli import main
from pipeline.config import compose
from pipeline.dvcgen import PACKAGES, expanded, render

DVC = [sys.executable, "-m", "dvc"]
ENV = {
    **os.environ,
    "DVC_NO_ANALYTICS": "1",
    # The stages' `python` is this interpreter.
    "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
    "GIT_AUTHOR_NAME": "test",
    "GIT_AUTHOR_EMAIL": "test@example.invalid",
    "GIT_COMMITTER_NAME": "test",
    "GIT_COMMITTER_EMAIL": "test@example.invalid",
}
IGNORES = ("datasets/.gitignore", "reports/.gitignore", "reports/speech/.gitignore")


def run(root: Path, *argv: str) -> str:
    cmd = [*DVC, *argv[1:]] if argv[0] == "dvc" else list(argv)
    proc = subprocess.run(cmd, cwd=root, capture_output=True, text=True, env=ENV)
    assert proc.returncode == 0, f"{' '.join(argv)}:\n{proc.stdout}\n{proc.stderr}"
    return proc.stdout


def commit(root: Path, message: str) -> None:
    run(root, "git", "add", "-A")
    run(root, "git", "commit", "-q", "-m", message)


def outs_of(stage: dict) -> list[str]:
    return [
        o if isinstance(o, str) else next(iter(o))
        for f in ("outs", "metrics", "plots")
        for o in stage.get(f, [])
    ]


def metrics_files(stages: dict[str, dict]) -> set[str]:
    return {next(iter(m)) for s in stages.values() for m in s.get("metrics", [])}


def numbers_only(tree) -> bool:
    if isinstance(tree, dict):
        return all(numbers_only(v) for v in tree.values())
    return isinstance(tree, int | float) and not isinstance(tree, bool)


def fake(root: Path, out: str, metrics: set[str]) -> None:
    p = root / out
    if p.exists():
        return
    if p.suffix:
        p.parent.mkdir(parents=True, exist_ok=True)
        if out.endswith("curves.json"):  # the report reads the training curves' points
            p.write_text("[]")
            return
        if out == "reports/perception/metrics.json":  # and the perception networks' figures
            p.write_text(json.dumps(fake_perception_metrics()))
            return
        p.write_text(json.dumps({"value": 1} if out in metrics else {"fake": out}))
        return
    p.mkdir(parents=True)
    (p / "data.json").write_text(json.dumps({"fake": out}))
    if out.endswith("/rollouts"):
        for s in ("train", "val", "test"):
            (p / s / "meta").mkdir(parents=True)
            (p / s / "meta" / "rollouts.json").write_text(s)


def fake_perception_metrics() -> dict:
    from evaluate.perception_report import PERCEPTION_FIGURES

    return {
        task: {"steps": 1, **{s: {k: 0.5 for k, _ in figures} for s in ("val", "test")}}
        for task, figures in PERCEPTION_FIGURES.items()
    }


def copy_evaluation(root: Path, source: str, run_name: str) -> None:
    """The evaluation ``source`` (a reference agent's) as the trained run ``run_name``'s."""
    dest = root / "datasets/eval" / run_name
    if dest.exists():
        shutil.rmtree(dest)
    shutil.copytree(root / "datasets/eval" / source, dest)
    m = json.loads((dest / "metrics.json").read_text())
    m.update(agent=run_name, variant=run_name, train_seed=0)
    (dest / "metrics.json").write_text(json.dumps(m, indent=1))
    for suffix in (".json", ".steps.json"):
        t = root / "reports/timing"
        shutil.copy(t / f"{source}{suffix}", t / f"{run_name}{suffix}")


@pytest.fixture(scope="module")
def project(tmp_path_factory, tiny_scene, tiny_cfg):
    from pipeline.sim.scene import scene_ids
    from pipeline.sim.store import save_scene

    root = tmp_path_factory.mktemp("dvc") / "repo"
    for package in PACKAGES:
        shutil.copytree(
            REPO / package, root / package, ignore=shutil.ignore_patterns("__pycache__")
        )
    for f in IGNORES:  # the project's own: which stage outputs git tracks
        (root / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(REPO / f, root / f)
    run(root, "git", "init", "-q")
    run(root, "dvc", "init", "-q")
    params = compose("tiny", REPO / "conf")
    (root / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    (root / "dvc.yaml").write_text(render(params))
    stages = expanded(yaml.safe_load((root / "dvc.yaml").read_text()))
    runs = [n.split("@", 1)[1] for n in stages if n.startswith("evaluate@")]
    assert runs, "the tiny profile trains no run"
    # Real scenes for the test split (what the evaluations and the report's maps read).
    for s in scene_ids(tiny_cfg.scenes):
        if s.split == "test":
            save_scene(tiny_scene(s.id), root / "datasets/scenes", tiny_cfg)
    with pytest.MonkeyPatch.context() as mp:  # reference@AGENT's command, in this process
        mp.chdir(root)
        for agent in ("random", "oracle"):
            assert main(stages[f"reference@{agent}"]["cmd"].split()[3:]) == 0
    copy_evaluation(root, "random", runs[0])
    for r in runs[1:]:
        copy_evaluation(root, "oracle", r)
    metrics = metrics_files(stages)
    for name, stage in stages.items():
        if name != "report":
            for out in outs_of(stage):
                fake(root, out, metrics)
    run(root, "dvc", "commit", "-f", "-q", *(n for n in stages if n != "report"))
    run(root, "dvc", "repro", "-q", "report")
    commit(root, "first evaluations and their report")
    return root, runs, metrics


def test_metrics_diff_and_exp_show_across_two_commits(project):
    root, runs, metrics = project
    before = json.loads((root / "reports/metrics.json").read_text())
    # The first row is evaluated again and now plays as the oracle does.
    copy_evaluation(root, "oracle", runs[0])
    run(root, "dvc", "commit", "-f", "-q", f"evaluate@{runs[0]}")
    assert set(json.loads(run(root, "dvc", "status", "--json"))) == {"report"}
    run(root, "dvc", "repro", "-q", "report")
    after = json.loads((root / "reports/metrics.json").read_text())
    assert after[runs[0]]["spl_all"] == 100.0 != before[runs[0]]["spl_all"]

    diff = json.loads(run(root, "dvc", "metrics", "diff", "--json"))
    change = diff["reports/metrics.json"][f"{runs[0]}.spl_all"]
    assert (change["old"], change["new"]) == (before[runs[0]]["spl_all"], 100.0)
    assert f"reports/timing/{runs[0]}.json" in diff  # its wall-clock summary changed too
    commit(root, "the first row evaluated again")

    # Every metrics file, in the workspace and at both commits, is there with numbers only.
    table = json.loads(run(root, "dvc", "exp", "show", "--json", "-n", "2"))
    revs = [e for e in table if e.get("data")]
    assert len(revs) >= 3  # the workspace and the two commits
    for e in revs:
        assert e.get("error") is None, e["error"]
        got = e["data"]["metrics"]
        assert set(got) == metrics, e["rev"]
        for path, m in got.items():
            assert "error" not in m and numbers_only(m["data"]), (e["rev"], path, m)
        assert "latency" in got[f"reports/timing/{runs[0]}.json"]["data"]
        assert got["reports/metrics.json"]["data"][runs[0]]["spl_all"] > 0


def test_a_second_clone_pulls_to_a_clean_status(project, tmp_path):
    root, *_ = project
    run(root, "dvc", "remote", "add", "-d", "local", str(tmp_path / "remote"))
    run(root, "dvc", "push", "-q")
    commit(root, "a remote")
    clone = tmp_path / "clone"
    run(tmp_path, "git", "clone", "-q", str(root), str(clone))
    run(clone, "dvc", "pull", "-q")
    assert json.loads(run(clone, "dvc", "status", "--json") or "{}") == {}
    for f in ("reports/metrics.json", "reports/eval/report.md", "datasets/eval/oracle"):
        assert (clone / f).exists(), f


def test_every_uncached_output_of_the_committed_pipeline_is_in_git():
    """A metric or plot DVC does not cache lives only in git: one missing from git breaks
    ``dvc metrics diff`` at that commit for everyone."""
    if not (REPO / ".git").exists():
        pytest.fail("the test needs the project's git checkout")
    stages = expanded(yaml.safe_load((REPO / "dvc.yaml").read_text()))
    uncached = {
        path
        for stage in stages.values()
        for field in ("outs", "metrics", "plots")
        for entry in stage.get(field, [])
        if isinstance(entry, dict)
        for path, opts in entry.items()
        if (opts or {}).get("cache") is False
    }
    assert uncached, "dvc.yaml declares no uncached output"
    listed = subprocess.run(["git", "ls-files", *sorted(uncached)], cwd=REPO, capture_output=True,
                            text=True, check=True).stdout.split()  # fmt: skip
    assert uncached - set(listed) == set()


def test_training_metrics_hold_numbers_only(tmp_path):
    """``dvc metrics show`` tabulates every value: training writes numbers, nothing else."""
    from train.curves import write_reports

    curve = {"update": 3, "episodes": 96, "env_steps": 900, "train_reward": 0.5,
             "train_success": 0.25, "loss": 1.0, "phase": "a3c", "val_success": None,
             "val_spl": 0.1, "val_reward": 0.0, "val_length": 20.0}  # fmt: skip
    state = {"curves": [curve], "update": 3, "env_steps": 900, "best_success": 0.25,
             "random_val": {"success": 0.05, "spl": None}}  # fmt: skip
    write_reports(tmp_path, "baseline", state, {"train": {"learner": "a3c"}, "world_size": 1})

    def leaves(d):
        for v in d.values():
            yield from leaves(v) if isinstance(v, dict) else [v]

    metrics = json.loads((tmp_path / "metrics.json").read_text())
    values = list(leaves(metrics))
    assert values and all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    assert metrics["final"]["val_spl"] == 0.1 and "phase" not in metrics["final"]
