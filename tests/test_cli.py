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


@pytest.mark.slow
def test_demo_on_given_data_keeps_the_folder_small_unless_asked(tmp_path, capsys):
    """`mhvcsp demo --data DIR` edits the capture there (no synth), writes the report and the
    viewer, and leaves out the run's cache and solution CSVs unless --keep-* asks for them."""
    import json

    from scenes import write_reach_scene

    data = tmp_path / "data"
    write_reach_scene(data)
    (data / "ground_truth.json").write_text(json.dumps({"key": []}))
    before = sorted(p.name for p in data.iterdir())
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--data", str(data)]) == 0
    printed = capsys.readouterr().out
    assert "report:" in printed and "left out of" in printed
    assert (out / "report.html").stat().st_size > 10_000
    assert (out / "viewer" / "viewer.json").is_file()
    assert any((out / "run" / "renders" / "figures").glob("fig3_*.png"))
    assert not (out / "data").exists() and sorted(p.name for p in data.iterdir()) == before
    assert not (out / "run" / "cache").exists() and not (out / "run" / "solutions").exists()
    assert main(["-q", "demo", "--out", str(out), "--data", str(data), "--keep-cache",
                 "--keep-solutions"]) == 0
    assert any((out / "run" / "cache").iterdir()) and any((out / "run" / "solutions").glob("*.csv"))


def test_the_command_lines_process_ends_at_once_after_its_threads_and_exit_functions(tmp_path):
    """`main()` from the command line ends the process itself once the command returns
    (`os._exit`, no interpreter finalisation): its exit code, the standard streams flushed,
    its `atexit` functions run and a thread that is not a daemon waited for first."""
    code = (
        "import atexit, sys, threading, time\n"
        "from mhvcsp import cli\n"
        "def command(args):\n"
        "    def later():\n"
        "        time.sleep(0.3)\n"
        "        sys.stdout.write('thread done\\n')\n"
        "    threading.Thread(target=later).start()\n"
        "    atexit.register(lambda: sys.stdout.write('atexit ran\\n'))\n"
        "    sys.stdout.write('command done\\n')   # buffered: a pipe\n"
        "    return 3\n"
        "cli._cmd_validate = command\n"
        f"sys.argv = ['mhvcsp', 'validate', {str(tmp_path / 'x.toml')!r}]\n"
        "cli.main()\n"
        "sys.stdout.write('not reached\\n')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 3
    assert out.stdout.splitlines() == ["command done", "thread done", "atexit ran"]
