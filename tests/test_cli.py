"""The command line: help for every command, one-sentence errors, no traceback."""
from __future__ import annotations

import subprocess
import sys

import pytest

from mhvcsp.cli import build_parser, main

COMMANDS = ["demo", "synth", "validate", "mhv", "search", "edit", "render", "compare", "bench", "view"]


def test_every_command_has_help(capsys):
    parser = build_parser()
    for name in COMMANDS:
        with pytest.raises(SystemExit) as exc:
            parser.parse_args([name, "--help"])
        assert exc.value.code == 0
        out = capsys.readouterr().out
        assert f"mhvcsp {name}" in out


def test_missing_script_is_one_sentence(tmp_path, capsys):
    code = main(["validate", str(tmp_path / "nope.toml")])
    err = capsys.readouterr().err
    assert code != 0
    assert "nope.toml" in err
    assert "Traceback" not in err
    assert len(err.strip().splitlines()) == 1


def test_import_is_light():
    code = (
        "import sys, mhvcsp; "
        "bad = [m for m in ('OpenGL', 'pyrender', 'dask', 'casadi', 'pxr', 'render') if m in sys.modules]; "
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""
