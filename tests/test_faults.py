"""Faults for real (issue 21): a real `mhvcsp` process stopped by SIGTERM, SIGHUP, Ctrl-C or
SIGKILL in each stage, and a worker process killed under it.

Each test starts the command as a subprocess, waits for the stage from its progress lines on
stderr, sends the signal and checks: the exit status, one sentence and no traceback, every
process that was its child before the signal gone (by pid), no ``/dev/shm/mhvcsp-search-PID-*``
folder of it, `--out` byte for byte as it was and no new entry beside it.

A finished edit of the small reach scene (tests/scenes.py) is made once; each test starts from
a copy of it as `--out`, with the parts of its cache removed that make the wanted stage run
(the MHVs stay cached, so reaching the search takes a second, not the MHV build).
"""
from __future__ import annotations

import glob
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from mhvcsp.cli import main

from scenes import write_reach_scene

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def finished(tmp_path_factory) -> tuple[Path, Path]:
    """(script, a finished edit of it with its cache)."""
    root = tmp_path_factory.mktemp("faults")
    script = write_reach_scene(root / "scene")
    run = root / "run"
    assert main(["-q", "edit", str(script), "--out", str(run), "--workers", "2"]) == 0
    return script, run


def _listing(folder: Path) -> list:
    return sorted((str(p.relative_to(folder)), p.read_bytes() if p.is_file() else None)
                  for p in folder.rglob("*"))


def _default_sigint() -> None:
    # a shell without job control starts background jobs with SIGINT ignored, and Python then
    # installs no KeyboardInterrupt handler: give the command the disposition a terminal gives
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(argv: list[str]) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("MHVCSP_DEBUG", None)
    return subprocess.Popen([sys.executable, "-m", "mhvcsp", *argv], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, start_new_session=True,
                            preexec_fn=_default_sigint)


def _wait_for_stage(proc: subprocess.Popen, stage: str) -> list[str]:
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if f"] {stage} " in line:
            return lines
    proc.wait()
    pytest.fail(f"the command ended (status {proc.returncode}) before stage {stage!r}: "
                + "".join(lines))


def _wait_for(condition, what: str, timeout: float = 30.0):
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout:
        value = condition()
        if value:
            return value
        time.sleep(0.01)
    pytest.fail(f"timed out waiting for {what}")


def _segments(pid: int) -> list[str]:
    return glob.glob(f"/dev/shm/mhvcsp-search-{pid}-*")


def _gone(procs: list[psutil.Process], timeout: float = 5.0) -> list[int]:
    """The pids of `procs` still running after `timeout` seconds (zombies count as gone)."""
    _, alive = psutil.wait_procs(procs, timeout=timeout)
    return [p.pid for p in alive if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]


def _prepared_out(finished, tmp_path: Path, stage: str) -> Path:
    """A copy of the finished run whose cache lacks what `stage` computes."""
    out = tmp_path / "out"
    shutil.copytree(finished[1], out)
    cache = out / "cache"
    if stage == "mhv":
        shutil.rmtree(cache)
    elif stage == "search":
        shutil.rmtree(cache / "search")
    return out


# (command, stage, signal): a stage is waited for on stderr; "search" also waits for the forked
# workers and their shared-memory folder, so the signal finds them running
SLOW = [pytest.mark.slow]
CASES = [
    ("edit", "mhv", signal.SIGTERM, []),
    ("edit", "search", signal.SIGTERM, []),
    ("edit", "choose", signal.SIGTERM, SLOW),
    ("edit", "paths", signal.SIGTERM, []),
    ("edit", "search", signal.SIGHUP, SLOW),
    ("mhv", "mhv", signal.SIGTERM, []),
    ("search", "mhv", signal.SIGTERM, SLOW),
]


@pytest.mark.parametrize("command,stage,signum", [
    pytest.param(c, s, g, marks=m, id=f"{c}-{s}-{g.name}") for c, s, g, m in CASES])
def test_signal_in_a_stage_stops_everything(command, stage, signum, finished, tmp_path):
    script, _ = finished
    out = _prepared_out(finished, tmp_path, stage if command == "edit" else "mhv")
    if command != "edit":
        shutil.rmtree(out)
        out.mkdir()
        (out / "marker.txt").write_text("kept\n")
    before, siblings = _listing(out), sorted(os.listdir(out.parent))
    argv = [command, str(script), "--out", str(out)]
    argv += ["--key", "reach0"] if command == "mhv" else ["--workers", "2"]
    proc = _start(argv)
    _wait_for_stage(proc, stage)
    me = psutil.Process(proc.pid)
    if stage == "search":
        _wait_for(lambda: len(me.children()) == 2 and _segments(proc.pid),
                  "the two search workers and their /dev/shm folder")
    children = me.children(recursive=True)
    if proc.poll() is not None:   # a loaded machine: the short stages can end before this line
        proc.communicate()
        pytest.skip(f"the {command} run ended before its {stage} stage could be signalled")
    t0 = time.perf_counter()
    proc.send_signal(signum)
    _, err = proc.communicate(timeout=30)
    print(f"{command} {stage} {signum.name}: exit after {time.perf_counter() - t0:.2f} s")
    assert proc.returncode == 128 + signum, err
    assert f"stopped by {signum.name}" in err and "Traceback" not in err, err
    assert len([ln for ln in err.splitlines() if not ln.startswith("[")]) == 1, err
    assert _gone(children) == []
    assert _segments(proc.pid) == []
    assert _listing(out) == before
    assert sorted(os.listdir(out.parent)) == siblings


def _running_search(finished, tmp_path):
    """An edit started on a copy of the finished run without its search cache, once both
    search workers and its /dev/shm folder exist: (proc, out, out listing, siblings, children)."""
    script, _ = finished
    out = _prepared_out(finished, tmp_path, "search")
    before, siblings = _listing(out), sorted(os.listdir(out.parent))
    proc = _start(["edit", str(script), "--out", str(out), "--workers", "2"])
    _wait_for_stage(proc, "search")
    me = psutil.Process(proc.pid)
    _wait_for(lambda: len(me.children()) == 2 and _segments(proc.pid), "the search workers")
    return proc, out, before, siblings, me.children(recursive=True)


def test_ctrl_c_to_the_process_group_during_the_search(finished, tmp_path):
    """SIGINT to the whole group, as a terminal's Ctrl-C: the workers ignore it and the parent
    stops them; exit 130, no /dev/shm folder, no result."""
    proc, out, before, siblings, children = _running_search(finished, tmp_path)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err, err
    assert _gone(children) == [] and _segments(proc.pid) == []
    assert _listing(out) == before and sorted(os.listdir(out.parent)) == siblings


def test_a_search_worker_killed_is_one_sentence_and_leaves_nothing(finished, tmp_path):
    """One forked search worker SIGKILLed (as the OOM killer does): the command stops with one
    sentence (WorkerError), the other worker is stopped, nothing in /dev/shm, no result."""
    proc, out, before, siblings, children = _running_search(finished, tmp_path)
    children[0].kill()
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 2, err
    assert "worker process died" in err and "Traceback" not in err, err
    assert len([ln for ln in err.splitlines() if not ln.startswith("[")]) == 1, err
    assert _gone(children) == [] and _segments(proc.pid) == []
    assert _listing(out) == before and sorted(os.listdir(out.parent)) == siblings


@pytest.mark.slow
def test_workers_exit_by_themselves_when_the_parent_is_killed(finished, tmp_path):
    """SIGKILL of the command itself (no cleanup possible): its workers die with it
    (PR_SET_PDEATHSIG), and the /dev/shm folder it left is removed by the next search."""
    from mhvcsp.search.handoff import handoff_folder

    proc, out, _, _, children = _running_search(finished, tmp_path)
    left = _segments(proc.pid)
    proc.kill()
    proc.communicate(timeout=30)
    assert _gone(children) == []
    assert left and _segments(proc.pid) == left   # nobody could remove it ...
    with handoff_folder():
        pass
    assert _segments(proc.pid) == []              # ... until the next search did
    for p in out.parent.glob(".out.*.partial"):   # SIGKILL cannot clean this one up
        shutil.rmtree(p)


# ---------------------------------------------------------------------------------------------
# a real Dask cluster: a worker process SIGKILLed mid-search, the retry budget spent, the
# scheduler gone. The chunks are slowed (0.5 s each, on the first workers only) so that "mid-search"
# is certain on any machine; the rotations themselves are the real code's.
# ---------------------------------------------------------------------------------------------
def _slow_chunks(seconds: float = 0.5) -> int:
    """Run on each worker (client.run): every chunk of rotations first sleeps; the worker's pid."""
    import mhvcsp.search.executors as ex

    real = ex._run_chunk_with

    def slowed(prep, rotations):
        time.sleep(seconds)
        return real(prep, rotations)

    ex._run_chunk_with = slowed
    return os.getpid()


def _local_cluster(**config):
    distributed = pytest.importorskip("distributed")
    import dask

    with dask.config.set(config):
        return distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                        host="127.0.0.1", dashboard_address=None)


def _kill_busy_workers(client, stop, killed: list, *, once: bool):
    """Until `stop` is set: SIGKILL every worker process that is running a chunk (its pid from
    client.run); with `once`, only the first."""
    while not stop.is_set():
        for address, keys in client.processing().items():
            if keys and address not in killed:
                try:
                    pid = client.run(os.getpid, workers=[address])[address]
                except Exception:  # noqa: BLE001, S112  (it died meanwhile)
                    continue
                os.kill(pid, signal.SIGKILL)
                killed.append(address)
                if once:
                    return
        time.sleep(0.05)


def _run_with_killer(argv, client, *, once: bool):
    import threading

    stop, killed = threading.Event(), []
    killer = threading.Thread(target=_kill_busy_workers, args=(client, stop, killed),
                              kwargs={"once": once}, daemon=True)
    killer.start()
    try:
        code = main(argv)
    finally:
        stop.set()
        killer.join(10)
    return code, killed


@pytest.mark.slow
def test_dask_worker_killed_mid_search_gives_the_same_bytes(finished, tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    script, local = finished
    out = tmp_path / "dask"
    with _local_cluster() as cluster, distributed.Client(cluster) as client:
        client.run(_slow_chunks)
        code, killed = _run_with_killer(
            ["-q", "search", str(script), "--key", "reach0", "--out", str(out), "--scheduler",
             cluster.scheduler_address], client, once=True)
    err = capsys.readouterr().err
    assert code == 0, err
    assert len(killed) == 1
    assert "run again on other Dask workers" in err and "Traceback" not in err, err
    assert ((out / "solutions" / "reach0.csv").read_bytes()
            == (local / "solutions" / "reach0.csv").read_bytes())


@pytest.mark.slow
def test_dask_workers_killed_until_the_retry_budget_is_spent(finished, tmp_path, capsys):
    distributed = pytest.importorskip("distributed")
    script, _ = finished
    out = tmp_path / "dask"

    class Slow(distributed.WorkerPlugin):   # restarted workers are slowed too
        def setup(self, worker):
            _slow_chunks()

    with _local_cluster(**{"distributed.scheduler.allowed-failures": 1}) as cluster, \
            distributed.Client(cluster) as client:
        client.register_plugin(Slow())
        code, killed = _run_with_killer(
            ["search", str(script), "--key", "reach0", "--out", str(out), "--scheduler",
             cluster.scheduler_address], client, once=False)
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("mhvcsp search:")]
    assert code == 2, err
    assert len(killed) >= 2
    assert len(lines) == 1 and "Dask workers died" in lines[0] and "Traceback" not in err, err
    assert not out.exists() and sorted(os.listdir(tmp_path)) == []


SCHEDULER = """
import os, signal, sys, time
import mhvcsp.search.executors as ex

def dies(prep, rotations):   # the scheduler's process goes away as the first chunk starts
    os.kill(os.getpid(), signal.SIGKILL)

ex._run_chunk_with = dies
if __name__ == "__main__":
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=1, processes=False, threads_per_worker=1, protocol="tcp",
                           host="127.0.0.1", dashboard_address=None)
    print(cluster.scheduler_address, flush=True)
    time.sleep(600)
"""


@pytest.mark.slow
def test_scheduler_going_away_mid_run_is_one_sentence(finished, tmp_path, capsys, monkeypatch):
    pytest.importorskip("distributed")
    import mhvcsp.search.executors as ex

    monkeypatch.setattr(ex, "DASK_CONNECT_TIMEOUT", "2s")
    script, _ = finished
    (tmp_path / "scheduler.py").write_text(SCHEDULER)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    host = subprocess.Popen([sys.executable, str(tmp_path / "scheduler.py")], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    try:
        address = host.stdout.readline().strip()
        assert address.startswith("tcp://"), address
        out = tmp_path / "run"
        code = main(["search", str(script), "--key", "reach0", "--out", str(out),
                     "--scheduler", address])
    finally:
        host.kill()
        host.wait()
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("mhvcsp search:")]
    assert code == 2, err
    assert len(lines) == 1 and "went away" in lines[0] and "Traceback" not in err, err
    assert not out.exists() and sorted(os.listdir(tmp_path)) == ["scheduler.py"]


# ---------------------------------------------------------------------------------------------
# a cache that cannot be trusted is recomputed, with one warning
# ---------------------------------------------------------------------------------------------
def _entry(tmp_path: Path, key: str = "k"):
    import numpy as np

    from mhvcsp.cache import Cache

    Cache(tmp_path).save("mhv", key, {"a": np.arange(1000.0)})
    return tmp_path / "mhv" / f"{key}.npz"


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def _flip_a_byte(path: Path) -> None:
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def _older_run(path: Path) -> None:
    import numpy as np

    np.savez(path, a=np.arange(1000.0))     # no format mark: as before this format


def _other_version(path: Path) -> None:
    import numpy as np

    np.savez(path, a=np.arange(1000.0), __cache_format__=np.array(1),
             __cache_mhvcsp__=np.array("0.0.1"))


@pytest.mark.parametrize("damage,says", [(_truncate, "damaged"), (_flip_a_byte, "damaged"),
                                         (_older_run, "older mhvcsp"),
                                         (_other_version, "mhvcsp 0.0.1")])
def test_untrusted_cache_entry_is_recomputed_with_one_warning(damage, says, tmp_path):
    import warnings

    from mhvcsp.cache import Cache, CacheWarning

    paths = [_entry(tmp_path, key) for key in ("k1", "k2")]
    cache = Cache(tmp_path)
    assert cache.load("mhv", "k1")["a"].tolist() == list(range(1000))   # a sound one: silent
    for path in paths:
        damage(path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert cache.load("mhv", "k1") is None and cache.load("mhv", "k2") is None
    assert [w.category for w in caught] == [CacheWarning]
    assert says in str(caught[0].message) and str(paths[0]) in str(caught[0].message)
    assert [p for p, _ in cache.stale] == paths


def test_partial_entry_of_an_interrupted_run_is_noticed_and_removed(tmp_path):
    from mhvcsp.cache import Cache, CacheWarning

    path = _entry(tmp_path)
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    partial = path.with_name(f".k.{dead}.npz")
    os.replace(path, partial)
    _truncate(partial)
    cache = Cache(tmp_path)
    with pytest.warns(CacheWarning, match="interrupted run"):
        assert cache.load("mhv", "k") is None
    import numpy as np

    cache.save("mhv", "k", {"a": np.zeros(3)})
    assert not partial.exists() and cache.load("mhv", "k")["a"].tolist() == [0, 0, 0]


def test_edit_over_a_damaged_cache_warns_once_and_gives_the_same_result(finished, tmp_path,
                                                                         capsys):
    script, run = finished
    out = tmp_path / "out"
    shutil.copytree(run, out)
    entries = sorted((out / "cache").glob("*/*.npz"))
    for path in entries[:3]:
        _truncate(path)
    assert main(["-q", "edit", str(script), "--out", str(out), "--workers", "1"]) == 0
    err = capsys.readouterr().err
    warned = [ln for ln in err.splitlines() if "warning: cache entry" in ln]
    assert len(warned) == 1 and "damaged" in warned[0], err
    for name in ("timeline.json", "solutions/reach0.csv", "solutions/reach1.csv"):
        assert (out / name).read_bytes() == (run / name).read_bytes()
    assert main(["-q", "edit", str(script), "--out", str(out), "--workers", "1"]) == 0
    assert "warning: cache" not in capsys.readouterr().err   # repaired


def test_sigterm_while_rendering_leaves_no_renders(finished, tmp_path):
    """`mhvcsp render` stopped by SIGTERM once its temporary renders folder exists (rich draws
    no progress lines on a pipe, so the stage is seen on disk): 143, no partial folder."""
    _, run = finished
    out = tmp_path / "run"
    shutil.copytree(run, out)
    before = _listing(out)
    proc = _start(["render", str(out), "--views", "orbit", "--size", "64x48"])
    _wait_for(lambda: list(out.glob(".renders.*.partial")), "the temporary renders folder")
    children = psutil.Process(proc.pid).children(recursive=True)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    assert proc.returncode == 143, err
    assert "stopped by SIGTERM" in err and "Traceback" not in err, err
    assert _gone(children) == [] and _listing(out) == before


def test_a_sigterm_handled_inside_a_finaliser_is_delivered_again():
    """Python drops an exception raised in a __del__ (or an at-fork hook, where a real run lost
    its SIGTERM once); stop_on_signals delivers it again, so the work still stops."""
    from mhvcsp.errors import Interrupted
    from mhvcsp.parallel import stop_on_signals

    swallowed = []

    class Finalised:
        def __del__(self):
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(10_000):   # the handler runs here, inside __del__
                pass
            swallowed.append(True)    # not reached: Interrupted left __del__ (and was dropped)

    t0 = time.monotonic()
    with pytest.raises(Interrupted) as caught, stop_on_signals():
        obj = Finalised()
        del obj
        time.sleep(10)                # delivered again here
    assert caught.value.signum == signal.SIGTERM and swallowed == []
    assert time.monotonic() - t0 < 5
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_a_ctrl_c_swallowed_by_a_bare_except_is_delivered_again():
    """Cython's memoryview set-up (run while numpy.random or scipy is imported) swallows any
    exception with a bare ``except: pass``; a Ctrl-C handled there was lost and an edit ran
    to completion. stop_on_signals delivers it again, so the work still stops."""
    from mhvcsp.errors import Interrupted
    from mhvcsp.parallel import stop_on_signals

    swallowed = []
    t0 = time.monotonic()
    with pytest.raises(Interrupted) as caught, stop_on_signals():
        try:
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(10_000):   # the handler runs here
                pass
        except:  # noqa: E722  (as Cython's generated code does)
            swallowed.append(True)
        time.sleep(10)                # delivered again here
    assert caught.value.signum == signal.SIGINT and swallowed == [True]
    assert str(caught.value) == "interrupted"
    assert time.monotonic() - t0 < 5
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
