"""A bfloat16 setting on a CPU without bf16 kernels is named, with its fix, once."""

from __future__ import annotations

import pytest

from pipeline import hardware


@pytest.fixture
def no_bf16(monkeypatch):
    monkeypatch.setattr(hardware, "cpu_bf16_kernels", lambda: False)
    monkeypatch.setattr(hardware, "_WARNED", set())


def test_the_warning_names_each_setting_and_its_fix(no_bf16):
    text = hardware.slow_bfloat16(["train.precision", "featurize.rgb.precision"])
    assert "train.precision, featurize.rgb.precision" in text
    assert "dvc exp run -S train.precision=float32 -S featurize.rgb.precision=float32" in text
    assert hardware.slow_bfloat16([]) is None
    assert hardware.slow_bfloat16(["train.precision"], "cuda") is None


def test_no_warning_where_the_cpu_has_bf16_kernels(monkeypatch):
    monkeypatch.setattr(hardware, "cpu_bf16_kernels", lambda: True)
    assert hardware.slow_bfloat16(["train.precision"]) is None


def test_training_warns_once_about_bfloat16_behaviour_cloning(
    no_bf16, tiny_setup, tmp_path, capsys
):
    from test_train import with_train

    from train.driver import train

    cfg, root, scenes = tiny_setup
    cfg = with_train(cfg, features=str(root), learner="a3c", episodes=4, num_envs=4,
                     eval_every=4, pretrain_updates=1, pretrain_batch=4,
                     pretrain_precision="bfloat16")  # fmt: skip
    for out in ("a", "b"):
        train(cfg, "baseline", tmp_path / out, scenes=scenes, progress=False)
    err = capsys.readouterr().err
    assert err.count("warning: train.pretrain_precision: bfloat16 on a CPU without bf16") == 1
    train(with_train(cfg, pretrain_precision="float32"), "baseline", tmp_path / "c",
          scenes=scenes, progress=False)  # fmt: skip
    assert "bfloat16" not in capsys.readouterr().err
