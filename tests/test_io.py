"""Atomic output folders: complete or untouched."""
from __future__ import annotations

import pytest

from mhvcsp.errors import OutputError
from mhvcsp.io import atomic_output_dir, check_output_dir


def test_success_replaces_folder(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("old")
    (out / "cache").mkdir()
    (out / "cache" / "x").write_text("kept")
    with atomic_output_dir(out, keep=("cache",)) as tmp:
        (tmp / "new.txt").write_text("new")
        assert not (out / "new.txt").exists()
    assert (out / "new.txt").read_text() == "new"
    assert not (out / "old.txt").exists()
    assert (out / "cache" / "x").read_text() == "kept"
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


@pytest.mark.parametrize("exc", [RuntimeError, KeyboardInterrupt])
def test_failure_leaves_folder_untouched(tmp_path, exc):
    out = tmp_path / "run"
    out.mkdir()
    (out / "old.txt").write_text("old")
    with pytest.raises(exc):
        with atomic_output_dir(out) as tmp:
            (tmp / "half.txt").write_text("half")
            raise exc()
    assert sorted(p.name for p in out.iterdir()) == ["old.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_output_that_is_a_file(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(OutputError, match="is a file"):
        check_output_dir(f)
