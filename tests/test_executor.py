"""The executors (:mod:`gen.executor`): ``--executor`` parsing, results in unit order on every
executor, a missing Ray named in one line, and on a local Ray instance started here (2 CPUs) the
same bytes and tables as the local executor (serial, and a pool of two for the study):
``gen-scenes --replications 2`` and a small study."""

import json
import shutil
import sys

import pytest

from gen.executor import Executor, ExecutorSpec, map_units
from gen.executor_args import executor_arg

RAY_EXTRA = "pip install 'trajadapt[ray]'"


def test_executor_argument():
    assert executor_arg("local") == ExecutorSpec()
    assert executor_arg("ray") == ExecutorSpec("ray")
    assert executor_arg("ray:10.0.0.5:6379") == ExecutorSpec("ray", "10.0.0.5:6379")
    assert str(executor_arg("ray:auto")) == "ray:auto"
    for bad in ("", "spark", "local:2", "ray:", "ray: "):
        with pytest.raises(Exception, match="choose local, ray or ray:ADDRESS"):
            executor_arg(bad)


def test_local_results_in_unit_order():
    seen = []
    assert map_units(ExecutorSpec(), str, range(5), on_result=lambda i, r: seen.append((i, r))) == list("01234")
    assert seen == [(i, str(i)) for i in range(5)]
    with Executor(ExecutorSpec(workers=2)) as ex:  # a spawned pool of two processes
        got = {}
        assert ex.map(abs, [-3, 2, -1, 0], on_result=got.__setitem__) == [3, 2, 1, 0]
        assert got == {0: 3, 1: 2, 2: 1, 3: 0}
        with pytest.raises(ValueError, match="invalid literal"):
            ex.map(int, ["1", "x"])
    assert map_units(ExecutorSpec(workers=2), abs, []) == []


def _killed_for_memory(unit):
    """A unit whose worker is killed outright (as the kernel's out-of-memory killer would)."""
    import os
    import signal

    if unit == 1:
        os.kill(os.getpid(), signal.SIGKILL)
    return unit


def test_a_killed_worker_fails_the_run_instead_of_hanging():
    from concurrent.futures.process import BrokenProcessPool

    with pytest.raises(BrokenProcessPool):
        map_units(ExecutorSpec(workers=2), _killed_for_memory, [0, 1, 2, 3])


def _long_unit(job):
    """A unit that marks its start, runs ~60 s and marks its end in a finally clause."""
    import time
    from pathlib import Path

    d, i = job
    (Path(d) / f"start-{i}").touch()
    try:
        for _ in range(600):
            time.sleep(0.1)
    finally:
        (Path(d) / f"end-{i}").touch()
    return i


_STOPPED_COMMAND = """
import sys
from gen.args import guarded
from gen.executor import ExecutorSpec, map_units
from tests.test_executor import _long_unit
d = sys.argv[1]
sys.exit(guarded("prog", lambda: map_units(ExecutorSpec(workers=2), _long_unit, [(d, i) for i in range(6)]) and 0))
"""


def test_sigterm_stops_a_local_pool_and_starts_no_queued_unit(tmp_path):
    """kill on a command running a pool: the running units unwind (their finally clauses run),
    no queued unit starts, and the command ends with 143 within seconds."""
    import os
    import signal
    import subprocess
    import time
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    p = subprocess.Popen([sys.executable, "-c", _STOPPED_COMMAND, str(tmp_path)], cwd=root, stderr=subprocess.PIPE,
                         text=True, env={**os.environ, "PYTHONPATH": str(root)}, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while len(list(tmp_path.glob("start-*"))) < 2 and time.monotonic() < deadline and p.poll() is None:
            time.sleep(0.1)
        assert len(list(tmp_path.glob("start-*"))) == 2
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        _, err = p.communicate(timeout=30)
    finally:
        if p.poll() is None:  # the pool did not stop: leave no process behind
            os.killpg(p.pid, signal.SIGKILL)
    assert p.returncode == 143 and time.monotonic() - t0 < 20
    assert err.strip().splitlines()[-1] == "prog: terminated; nothing half-written was left" and "Traceback" not in err
    time.sleep(0.5)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["end-0", "end-1", "start-0", "start-1"]


@pytest.mark.parametrize("prog", ["gen-scenes", "calibrate", "study"])
def test_without_ray_the_executor_names_the_extra(tmp_path, monkeypatch, capsys, prog):
    """Ray absent (its import fails): ``--executor ray`` is one line naming the extra, exit 2,
    before any work."""
    from gen.calibration.cli import main as calibrate_main
    from gen.cli import main as scenes_main
    from study.cli import main as study_main

    monkeypatch.setitem(sys.modules, "ray", None)
    monkeypatch.chdir(tmp_path)
    argv = {"gen-scenes": (scenes_main, ["--minutes", "1"]),
            "calibrate": (calibrate_main, ["--macro", str(tmp_path), "--out", str(tmp_path / "c.json")]),
            "study": (study_main, ["cross-period", "--quick"])}
    main, args = argv[prog]
    for executor in ("ray", "ray:10.0.0.5:6379"):
        assert main(args + ["--executor", executor]) == 2
        err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
        assert len(err) == 1 and err[0].startswith(f"{prog}: error: argument --executor") and RAY_EXTRA in err[0], err
    assert list(tmp_path.iterdir()) == []
    from gen.args import UsageError
    from gen.executor import import_ray

    with pytest.raises(UsageError, match=r"trajadapt\[ray\]"):
        import_ray()


@pytest.fixture(scope="module")
def ray_cluster():
    """A local Ray instance of 2 CPUs, started by the test (the commands then use it)."""
    ray = pytest.importorskip("ray")
    ray.init(num_cpus=2, include_dashboard=False, logging_level="ERROR")
    yield ray
    ray.shutdown()


@pytest.mark.slow
def test_ray_results_in_unit_order(ray_cluster, tmp_path):
    got = {}
    with Executor(ExecutorSpec("ray", workers=2)) as ex:
        assert ex.map(abs, [-3, 2, -1, 0, -7], on_result=got.__setitem__) == [3, 2, 1, 0, 7]
        assert got == {0: 3, 1: 2, 2: 1, 3: 0, 4: 7}
        with pytest.raises(ValueError, match="invalid literal") as e:  # the task's own error, not Ray's wrapper
            ex.map(int, ["1", "x"])
        assert "Traceback" not in str(e.value)
        ex.check_shared(".")  # a local instance: nothing to check
    assert ray_cluster.is_initialized()  # an instance the command did not start is left running
    with Executor(ExecutorSpec("ray", "auto")) as ex:  # "a running cluster": each node looks for a marker
        ex.check_shared(tmp_path / "out")
    assert list((tmp_path / "out").iterdir()) == []


def _files(root):
    """Every file's bytes (netconvert's dated header is cut from the network when it is built)."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_gen_scenes_replications_on_ray_write_the_same_bytes(ray_cluster, tmp_path):
    from gen.cli import main

    args = ["--minutes", "0.3", "--warmup-s", "30", "--replications", "2", "--no-progress"]
    assert main(args + ["--out", str(tmp_path / "local")]) == 0
    assert main(args + ["--executor", "ray", "--out", str(tmp_path / "ray")]) == 0
    local, ray = _files(tmp_path / "local"), _files(tmp_path / "ray")
    assert {p.split("/")[0] for p in local} == {"i80-0500-0515-s0", "i80-0500-0515-s1"}
    assert local.keys() == ray.keys() and all(local[k] == ray[k] for k in local)
    assert main(args + ["--executor", "ray", "--out", str(tmp_path / "ray")]) == 0  # complete: skipped
    assert _files(tmp_path / "ray") == ray


def _tables(out):
    """What a study renders, less the lines that time this invocation."""
    md = [ln for ln in (out / "tables.md").read_text().splitlines() if " s wall" not in ln]
    csv = {p.name: p.read_text() for p in sorted(out.glob("*.csv"))}
    return json.loads((out / "tables.json").read_text())["tables"], md, csv


@pytest.mark.slow
def test_study_on_ray_renders_the_local_tables(ray_cluster, tmp_path):
    from study.cli import main

    args = ["cross-period", "--quick", "--seeds", "0", "--models", "const_vel,lstm", "--labelled-target", "1",
            "--no-progress"]
    local, ray, pool = tmp_path / "local", tmp_path / "ray", tmp_path / "pool"
    assert main(args + ["--out", str(local)]) == 0
    for d in (ray, pool):  # the simulated domains (keyed; the cells are not copied)
        shutil.copytree(local / "cache", d / "cache")
    assert main(args + ["--executor", "ray", "--workers", "2", "--out", str(ray)]) == 0
    assert main(args + ["--workers", "2", "--out", str(pool)]) == 0  # two local processes, one torch thread each
    assert _tables(ray) == _tables(local) == _tables(pool)
    cells = sorted(p.relative_to(ray) for p in (ray / "cells").rglob("result.json"))
    assert cells == sorted(p.relative_to(local) for p in (local / "cells").rglob("result.json")) and len(cells) == 2
    for c in cells:  # the same cells, keyed alike, the same scores
        a, b = json.loads((local / c).read_text()), json.loads((ray / c).read_text())
        assert a["key"] == b["key"] and a["target_test"] == b["target_test"] and a["log"] == b["log"]


def test_sigterm_unwinds_a_command_like_ctrl_c(capsys):
    """kill (SIGTERM) on a command: its body unwinds (pools stopped, finally clauses run), one
    line, exit 143, and the previous SIGTERM handler is back afterwards."""
    import os
    import signal
    import time

    from gen.args import guarded

    before = signal.getsignal(signal.SIGTERM)
    cleaned = []

    def body():
        try:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(10)  # the handler raises before this returns
        finally:
            cleaned.append(True)
        return 0

    assert guarded("prog", body) == 143
    assert cleaned == [True]
    assert capsys.readouterr().err.strip() == "prog: terminated; nothing half-written was left"
    assert signal.getsignal(signal.SIGTERM) is before
