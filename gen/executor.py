"""Running independent units: the ``--executor`` of ``gen-scenes --replications``, ``calibrate`` and
``study``. A unit is one replication seed, one calibration run or one study cell; an executor maps a
top-level (picklable) function over the units and hands the results back in unit order.

- ``local`` (the default): processes on this machine. One worker runs the units in this process, one
  after the other; more run in a pool of spawned processes (libsumo holds one simulation per
  process, so workers are processes, never threads).
- ``ray``: one Ray task per unit, with its resources declared (1 CPU for a SUMO unit; for a unit
  that runs torch, the cluster's CPUs shared by the tasks in flight, and one GPU where the cluster
  has GPUs and the unit trains). ``ray`` starts a local Ray instance for the run; ``ray:ADDRESS``
  connects to a running cluster (``ray start --head`` on one machine, ``ray start
  --address=HEAD:6379`` on the others). Ray is the optional extra ``pip install 'trajadapt[ray]'``.

Where the outputs go is the callers' business and the same for both executors: a study cell or a
replication writes its own files in place, under the same absolute paths, with the same atomic
renames, so an interrupted run resumes the same way on either (complete cells and seeds are
skipped); on a cluster the output folder must be on a filesystem that every node mounts at the same
path (:func:`check_shared` says which node does not). A calibration run returns its scored trial to
the driver, which writes the results file. The executor never enters a cell key or an output.

Threads: a worker that runs torch gets ``max(1, cores // workers)`` intra-op threads (a Ray task,
its ``num_cpus``), so workers x threads never exceeds the cores: two 2-thread torch processes on
two cores run many times slower than two 1-thread ones.
"""

from __future__ import annotations

import importlib.util
import multiprocessing as mp
import os
import signal
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

RAY_EXTRA = "pip install 'trajadapt[ray]'"
"""What to install for ``--executor ray``."""

KINDS = ("local", "ray")


@dataclass(frozen=True)
class ExecutorSpec:
    """Where the units of a command run (``--executor`` and ``--workers``)."""

    kind: str = "local"
    """``local`` (processes on this machine) or ``ray`` (Ray tasks)."""
    address: str | None = None
    """``ray`` only: the address of a running cluster (``ray:ADDRESS``); None starts a local
    Ray instance for the run."""
    workers: int | None = None
    """Units at once: local processes, or Ray tasks in flight; None: 1 locally, and on Ray as many
    as the cluster's CPUs hold."""

    def __str__(self) -> str:
        return self.kind if self.address is None else f"{self.kind}:{self.address}"

    def with_workers(self, workers: int | None) -> ExecutorSpec:
        return ExecutorSpec(self.kind, self.address, workers)


def ray_installed() -> bool:
    """Whether ``import ray`` can work (looked up, not imported: importing Ray takes a second)."""
    try:
        return importlib.util.find_spec("ray") is not None
    except (ImportError, ValueError):
        return False


def cores() -> int:
    """CPU cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def set_torch_threads(threads: int) -> None:
    """Torch's intra-op threads (and OpenMP's, for libraries imported later)."""
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(threads)
    import torch

    torch.set_num_threads(threads)


# ---------------------------------------------------------------- what a worker runs

_NO_SHARED = object()
_SHARED: Any = _NO_SHARED
"""A local pool worker's shared object (set once by its initializer)."""


class _Stopped(BaseException):
    """SIGTERM in a local pool worker (the pool's terminate)."""


_IN_UNIT = False
"""Whether a local pool worker is running a unit now (set by :func:`_local_unit`)."""


def _stop(*_) -> None:
    if _IN_UNIT:  # unwind the unit; _local_unit then ends the worker
        raise _Stopped
    _exit_worker()  # idle, or between units: nothing to unwind


def _exit_worker() -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(143)


def _init_local(threads: int | None, has_shared: bool, shared: Any) -> None:
    """Initializer of a local pool worker: Ctrl-C is left to the parent, SIGTERM (the pool's
    terminate) unwinds the unit so its ``finally`` clauses clean up, then ends the worker
    (:func:`_local_unit`), torch threads set."""
    global _SHARED
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, _stop)
    if threads is not None:
        set_torch_threads(threads)
    _SHARED = shared if has_shared else _NO_SHARED


def _call(fn: Callable, shared: Any, unit: Any) -> Any:
    return fn(unit) if shared is _NO_SHARED else fn(shared, unit)


def _local_unit(job: tuple[int, Callable, Any]) -> tuple[int, Any]:
    global _IN_UNIT
    i, fn, unit = job
    _IN_UNIT = True
    try:
        return i, _call(fn, _SHARED, unit)
    except _Stopped:
        # concurrent.futures' worker loop would catch an exception (SystemExit included), send it
        # back and take the next queued unit: once the unit has unwound, the worker ends here
        _exit_worker()
    finally:
        _IN_UNIT = False


def _ray_unit(fn: Callable, shared: Any, has_shared: bool, unit: Any, threads: int | None) -> Any:
    """A Ray task: torch threads set to the task's CPUs, then the unit."""
    if threads is not None:
        set_torch_threads(threads)
    return fn(shared, unit) if has_shared else fn(unit)


def _sees(path: str) -> bool:
    """Whether this node sees ``path`` (:meth:`Executor.check_shared`)."""
    return os.path.exists(path)


def _noop(unit: Any) -> Any:
    """A unit that does nothing (measures an executor's own overhead)."""
    return unit


# ---------------------------------------------------------------- the executor


class Executor:
    """An open executor: ``with Executor(spec) as ex: ex.map(fn, units)``. Opening starts the
    local pool or connects to Ray once, so a command mapping many batches (a calibration round)
    pays for it once.

    ``torch``: the units run torch (threads set per worker; on Ray a GPU per unit where the cluster
    has GPUs and ``gpu(unit)`` says it trains). ``shared``: one object handed to every unit as
    ``fn(shared, unit)``, sent to each worker once (a local pool's initializer, Ray's object
    store) instead of with every unit."""

    def __init__(self, spec: ExecutorSpec, *, torch: bool = False, shared: Any = _NO_SHARED):
        self.spec, self.torch, self.shared = spec, torch, shared
        self._pool = None
        self._ray = None
        self._ray_started = False
        self._shared_ref = None

    # -- opening and closing

    def __enter__(self) -> Executor:
        if self.spec.kind == "ray":
            self._open_ray()
        elif self.workers > 1:
            threads = max(1, cores() // self.workers) if self.torch else None
            # concurrent.futures rather than multiprocessing.Pool: a worker that dies (killed for
            # memory, say) fails the run with BrokenProcessPool instead of leaving it waiting
            self._pool = ProcessPoolExecutor(self.workers, mp_context=mp.get_context("spawn"), initializer=_init_local,
                                             initargs=(threads, self.shared is not _NO_SHARED,
                                                       self.shared if self.shared is not _NO_SHARED else None))
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            if exc[0] is None:
                self._pool.shutdown(wait=True)
            else:  # SIGTERM the workers: their units unwind through their finally clauses
                procs = list((self._pool._processes or {}).values())
                self._pool.shutdown(wait=False, cancel_futures=True)
                for p in procs:
                    if p.is_alive():
                        p.terminate()
                for p in procs:
                    p.join()
            self._pool = None
        if self._ray is not None and self._ray_started:
            self._ray.shutdown()
        self._ray = None

    @property
    def workers(self) -> int:
        """Units at once (on Ray: tasks in flight)."""
        if self.spec.kind == "local":
            return self.spec.workers or 1
        if self.spec.workers is not None:
            return self.spec.workers
        return max(1, int(self._cluster_cpus()))  # one CPU (one torch thread) per task

    def _open_ray(self) -> None:
        ray = import_ray()
        if not ray.is_initialized():
            try:
                ray.init(address=self.spec.address, include_dashboard=False, logging_level="ERROR",
                         configure_logging=True, log_to_driver=True)
            except (ConnectionError, RuntimeError, ValueError) as e:
                where = f"the Ray cluster at {self.spec.address}" if self.spec.address else "a local Ray instance"
                raise RuntimeError(f"--executor {self.spec}: could not start or reach {where} "
                                   f"({' '.join(str(e).split())[:300]})") from None
            self._ray_started = True
        self._ray = ray
        if self.shared is not _NO_SHARED:
            self._shared_ref = ray.put(self.shared)

    def check_shared(self, folder) -> None:
        """On a running Ray cluster (``ray:ADDRESS``), that every alive node sees ``folder`` at the
        same path (the units write their outputs there): a marker file is written and looked for by
        one task per node; a node that does not see it is one line naming the folder and the node.
        Locally, and on a Ray instance started for the run, there is nothing to check."""
        if self._ray is None or self.spec.address is None:
            return
        from pathlib import Path

        from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

        ray = self._ray
        folder = Path(folder).absolute()
        folder.mkdir(parents=True, exist_ok=True)
        marker = folder / f".executor-check-{os.getpid()}-{time.time_ns()}"
        marker.write_text("")
        try:
            probe = ray.remote(num_cpus=0)(_sees)
            nodes = [n for n in ray.nodes() if n.get("Alive")]
            refs = [probe.options(scheduling_strategy=NodeAffinitySchedulingStrategy(n["NodeID"], soft=False)).remote(str(marker))
                    for n in nodes]
            blind = [n.get("NodeManagerAddress", n["NodeID"]) for n, ok in zip(nodes, ray.get(refs)) if not ok]
        finally:
            marker.unlink(missing_ok=True)
        if blind:
            raise RuntimeError(f"--executor {self.spec}: node(s) {', '.join(blind)} do not see {folder}; the tasks write "
                               f"their outputs in place, so it must be on a filesystem every node mounts at the same "
                               f"path (docs/executors.md)")

    def _cluster_cpus(self) -> float:
        return float(self._ray.cluster_resources().get("CPU", 1.0))

    def _task_resources(self, in_flight: int, gpu: bool = False) -> tuple[float, int | None]:
        """(num_cpus, torch threads) of one task: 1 CPU for a SUMO unit; a torch unit shares the
        cluster's CPUs among the tasks in flight, at most one node's worth (of the smallest node
        with a GPU where it asks for one), else it would never be scheduled."""
        if not self.torch:
            return 1, None
        nodes = [n["Resources"] for n in self._ray.nodes() if n.get("Alive")]
        fits = [r.get("CPU", 0.0) for r in nodes if not gpu or r.get("GPU", 0.0) > 0]
        node_cpus = (min if gpu else max)(fits, default=1.0)
        cpus = int(max(1, min(self._cluster_cpus() // max(1, in_flight), node_cpus)))
        return cpus, cpus

    # -- mapping

    def map(self, fn: Callable, units: Sequence, on_result: Callable[[int, Any], None] | None = None,
            gpu: Callable[[Any], bool] | None = None) -> list:
        """``[fn(u) for u in units]`` (``fn(shared, u)`` with a shared object), in unit order,
        computed on the executor; ``on_result(i, result)`` is called on this process as each unit
        finishes (in finishing order). ``gpu(unit)``: whether a torch unit wants a GPU (Ray, on a
        cluster with GPUs). An error in a unit is raised here as the unit raised it."""
        units = list(units)
        if not units:
            return []
        if self.spec.kind == "ray":
            return self._map_ray(fn, units, on_result, gpu)
        out: list = [None] * len(units)
        if self._pool is None or len(units) == 1:
            for i, u in enumerate(units):
                out[i] = _call(fn, self.shared, u)
                if on_result is not None:
                    on_result(i, out[i])
            return out
        futures = [self._pool.submit(_local_unit, (i, fn, u)) for i, u in enumerate(units)]
        for f in as_completed(futures):
            i, r = f.result()
            out[i] = r
            if on_result is not None:
                on_result(i, r)
        return out

    def _map_ray(self, fn, units, on_result, gpu) -> list:
        ray = self._ray
        in_flight = self.workers
        gpus = float(ray.cluster_resources().get("GPU", 0.0)) if self.torch else 0.0
        plain, on_gpu = self._task_resources(in_flight), self._task_resources(in_flight, gpu=True) if gpus else None
        remote = ray.remote(max_retries=0)(_ray_unit)
        has_shared = self._shared_ref is not None
        shared = self._shared_ref if has_shared else None
        out: list = [None] * len(units)
        pending: dict = {}
        todo = list(enumerate(units))
        try:
            while todo or pending:
                while todo and len(pending) < in_flight:
                    i, u = todo.pop(0)
                    wants = on_gpu is not None and gpu is not None and gpu(u)
                    cpus, threads = on_gpu if wants else plain
                    opts = {"num_cpus": cpus, **({"num_gpus": 1} if wants else {})}
                    pending[remote.options(**opts).remote(fn, shared, has_shared, u, threads)] = i
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    i = pending.pop(ref)
                    out[i] = _ray_get(ray, ref)
                    if on_result is not None:
                        on_result(i, out[i])
        except BaseException:
            for ref in pending:
                ray.cancel(ref, force=True)
            raise
        return out


def _ray_get(ray, ref):
    """A task's result; an error in the task is raised as the task raised it (its own type and
    one-line message, not Ray's wrapped traceback)."""
    from ray.exceptions import RayTaskError

    try:
        return ray.get(ref)
    except RayTaskError as e:
        cause = getattr(e, "cause", None)
        if isinstance(cause, BaseException):
            raise cause from None
        raise


def import_ray():
    """The ``ray`` module, or one line naming the extra to install."""
    from gen.args import UsageError

    try:
        import ray
    except ImportError:
        raise UsageError(f"--executor ray: Ray is not installed; install the extra: {RAY_EXTRA}") from None
    return ray


def map_units(spec: ExecutorSpec, fn: Callable, units: Iterable, *, on_result: Callable[[int, Any], None] | None = None,
              shared: Any = _NO_SHARED, torch: bool = False, gpu: Callable[[Any], bool] | None = None,
              outputs=None) -> list:
    """``fn`` over ``units`` on the executor ``spec``, results in unit order (:meth:`Executor.map`);
    ``outputs``: the folder the units write into, checked to be seen by every node of a running
    Ray cluster first (:meth:`Executor.check_shared`)."""
    units = list(units)
    if not units:
        return []
    spec = spec if spec.kind == "ray" else spec.with_workers(min(spec.workers or 1, len(units)))
    with Executor(spec, torch=torch, shared=shared) as ex:
        if outputs is not None:
            ex.check_shared(outputs)
        return ex.map(fn, units, on_result=on_result, gpu=gpu)
