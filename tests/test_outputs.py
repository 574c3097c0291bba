"""pipeline.outputs: a folder written under a temporary name and swapped in."""

from __future__ import annotations

import pytest

from pipeline.outputs import temporary_path, writing_folder


def test_writing_folder_swaps_in_a_filled_folder(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with writing_folder(out) as tmp:
        assert tmp == temporary_path(out) and tmp.is_dir()
        (tmp / "new.txt").write_text("new")
    assert [p.name for p in out.iterdir()] == ["new.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_writing_folder_without_create_leaves_the_folder_to_the_block(tmp_path):
    out = tmp_path / "a" / "out"
    with writing_folder(out, create=False) as tmp:
        assert not tmp.exists() and tmp.parent.is_dir()
        tmp.mkdir()  # as a writer that refuses an existing folder does
        (tmp / "x").write_text("x")
    assert (out / "x").read_text() == "x" and not tmp.exists()


@pytest.mark.parametrize("create", [True, False])
def test_writing_folder_removes_its_temporary_when_the_block_raises(tmp_path, create):
    out = tmp_path / "out"
    with pytest.raises(RuntimeError), writing_folder(out, create=create) as tmp:
        tmp.mkdir(exist_ok=True)
        (tmp / "half").write_text("half")
        raise RuntimeError("stop")
    assert list(tmp_path.iterdir()) == []
