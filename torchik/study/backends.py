"""Where the study's cells are fitted: in this process, in local worker processes, or as Ray tasks.

Every (model, fit point) cell is independent of the others (:func:`~torchik.study.cells.fit_cell` is a pure
function of its arguments), so a backend only maps :class:`CellTask` s to fitted
:class:`~torchik.study.records.CellResult` s and hands them back as they finish. The driver (the process
running :func:`~torchik.study.runner.run_study`) writes every cache entry from the returned cells; tasks
write nothing, so the machines running them need no access to ``--out``.

Every fit runs with torch at :data:`FIT_THREADS` intra-op threads on every backend: the thread count
changes the last bits of some least-squares fits (RBFN, LWR), and one fixed count is what makes a cell
fitted in this process, in a worker process or on a Ray node the same bits, so results and cache entries
do not depend on the backend and a study resumes across backends.

* :class:`LocalBackend`: ``jobs=1`` fits in this process; ``jobs > 1`` in that many spawned processes.
* :class:`RayBackend`: one ``@ray.remote(num_cpus=FIT_THREADS)`` task per cell, on the cluster at ``address`` or on
  a Ray instance started here. Ray is imported only by this backend (the ``ray`` extra).

Without an address the Ray backend always starts a private instance (``ray.init(address="local")``), whatever
``RAY_ADDRESS`` or a previous cluster's ``ray_current_cluster`` file say, so the study's tasks never go to a
cluster it did not start; its processes are tied to the driver by a small reaper process
(:mod:`torchik.study._reaper`) that kills whatever is left of them when the driver ends, ``kill -9``
included. With an address, the cluster must answer within ``timeout`` seconds (a TCP connection to the
address first, then Ray's own connection), or the backend raises one ``ConnectionError`` naming the
address.

A Ray instance started here keeps every socket on 127.0.0.1: Ray's switch
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` (:data:`LOOPBACK_ENV`) is set in this process's environment before
Ray is imported (Ray reads it at import, and the processes it starts inherit it), and the dashboard is
off. The same switch is set when ``address`` names this machine's loopback (a head started with the same
switch); a multi-machine cluster's address leaves the environment alone.
"""

from __future__ import annotations

import importlib.util
import logging
import math
import os
import pickle
import signal
import socket
import subprocess
import sys
import threading
import warnings
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol

import torch

from torchik.study.cells import fit_cell
from torchik.study.grids import FitPoint
from torchik.study.records import CellResult, Splits

__all__ = ["BACKENDS", "CONNECT_TIMEOUT", "FIT_THREADS", "LOOPBACK_ENV", "CellTask", "Backend", "LocalBackend", "RayBackend",
           "fit_task", "make_backend"]

#: The backends' names, as ``torchik study --backend`` takes them.
BACKENDS = ("local", "ray")
#: torch intra-op threads of every cell fit on every backend (parallelism comes from running cells at once).
FIT_THREADS = 1
#: Ray's switch that keeps a single-machine instance's listeners and addresses on 127.0.0.1.
LOOPBACK_ENV = ("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
_LOOPBACK_HOSTS = ("127.0.0.1", "localhost")
#: Seconds a Ray cluster named by an address has to answer (``torchik study --ray-timeout``).
CONNECT_TIMEOUT = 30.0


@dataclass(frozen=True)
class CellTask:
    """One independent unit of work: the ``runs`` fits of one model at one fit point.

    Attributes:
        name: The model's registry name.
        point: The fit point.
        runs: The cell's number of runs (``None``: the ``runs`` the backend's :meth:`~Backend.map` is given);
            a tuned grid's cells run fewer than the study's.
    """

    name: str
    point: FitPoint
    runs: int | None = None


@contextmanager
def _fit_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(FIT_THREADS)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def fit_task(task: CellTask, splits: Splits, seed: int, runs: int) -> CellResult:
    """:func:`~torchik.study.cells.fit_cell` of one task with torch at :data:`FIT_THREADS` threads (restored
    afterwards); what every backend runs for a cell. ``task.runs``, where set, replaces ``runs``."""
    with _fit_threads():
        return fit_cell(task.name, task.point, splits, seed=seed, runs=runs if task.runs is None else task.runs)


class Backend(Protocol):
    """What the runner needs of a backend.

    Attributes:
        remote: Whether cells are fitted outside this process (the runner then submits every uncached
            cell at once instead of fitting them one by one as it goes).
    """

    remote: bool

    def map(self, tasks: Sequence[CellTask], splits: Splits, *, seed: int,
            runs: int) -> Iterator[tuple[CellTask, CellResult]]:
        """Fit every task; yield ``(task, cell)`` as each finishes (any order)."""

    def close(self) -> None:
        """Release what the backend started (processes, a Ray instance)."""


def _worker_init() -> None:
    warnings.simplefilter("ignore")  # fit_cell records the fits' warnings in the cell
    # A Ctrl-C in the terminal reaches the whole process group; the driver alone handles it (one line, no
    # traceback from every worker).
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _fit_pickled(task: CellTask, splits: bytes, seed: int, runs: int) -> bytes:
    # Tensors cross the process boundary as plain pickles (their bytes inline): multiprocessing's own reducer
    # passes every tensor storage as a file descriptor, and a study's thousands of fitted states exhaust them
    # ("received 0 items of ancdata").
    return pickle.dumps(fit_task(task, pickle.loads(splits), seed, runs))


class LocalBackend:
    """Fit cells on this machine: in this process (``jobs=1``) or in ``jobs`` spawned worker processes.

    Args:
        jobs: Number of processes fitting cells at once.

    Raises:
        ValueError: If ``jobs < 1``.
    """

    def __init__(self, jobs: int = 1) -> None:
        if isinstance(jobs, bool) or not isinstance(jobs, int):
            raise TypeError(f"LocalBackend: jobs must be an int, got {type(jobs).__name__}")
        if jobs < 1:
            raise ValueError(f"LocalBackend: jobs must be >= 1, got {jobs}")
        self.jobs = jobs
        self.remote = jobs > 1

    def map(self, tasks: Sequence[CellTask], splits: Splits, *, seed: int,
            runs: int) -> Iterator[tuple[CellTask, CellResult]]:
        """Fit every task; yield ``(task, cell)`` as each finishes (in order for ``jobs=1``)."""
        if self.jobs == 1:
            for task in tasks:
                yield task, fit_task(task, splits, seed, runs)
            return
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        ctx = multiprocessing.get_context("spawn")  # fork after torch has started threads can hang
        pool = ProcessPoolExecutor(max_workers=self.jobs, mp_context=ctx, initializer=_worker_init)
        try:
            blob = pickle.dumps(splits)
            futures = {pool.submit(_fit_pickled, task, blob, seed, runs): task for task in tasks}
            for fut in as_completed(futures):
                yield futures[fut], pickle.loads(fut.result())  # our own workers' output
        finally:
            # An interrupted study (Ctrl-C, an error) starts no queued cell; the running ones finish first.
            with _no_sigint():
                pool.shutdown(wait=True, cancel_futures=True)

    def close(self) -> None:
        """Nothing outlives :meth:`map`."""

    def __enter__(self) -> LocalBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _ray_task(task: CellTask, splits: Splits, seed: int, runs: int) -> CellResult:
    warnings.simplefilter("ignore")
    return fit_task(task, splits, seed, runs)


def _is_loopback(address: str | None) -> bool:
    """Whether ``address`` (``None``: a Ray instance started here) keeps Ray on this machine's loopback."""
    if address is None:
        return True
    host = address.split("://")[-1].rsplit(":", 1)[0]
    return host in _LOOPBACK_HOSTS


def _host_port(address: str) -> tuple[str, int] | None:
    """``(host, port)`` of ``"[ray://]HOST:PORT"``, or None for anything else (``"auto"``)."""
    rest = address.split("://")[-1]
    host, sep, port = rest.rpartition(":")
    if not sep or not port.isdigit() or not host:
        return None
    return host.strip("[]"), int(port)


def _children(pid: int) -> set[int]:
    """Live direct children of ``pid`` (empty where ``/proc`` does not exist)."""
    out = set()
    try:
        entries = os.listdir("/proc")
    except OSError:
        return out
    for entry in entries:
        if entry.isdigit():
            try:
                with open(f"/proc/{entry}/stat", "rb") as f:
                    stat = f.read()
            except OSError:
                continue
            if int(stat[stat.rindex(b")") + 2:].split()[1]) == pid:
                out.add(int(entry))
    return out


@contextmanager
def _no_sigint():
    """Ignore Ctrl-C while Ray shuts down, so a second one cannot leave it half stopped."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    before = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)


@contextmanager
def _deferred_sigint():
    """Hold a Ctrl-C back until the block is done, then raise it: an interrupted ``ray.init`` would leave a
    half-started instance that nothing stops."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    hit: list[int] = []
    before = signal.signal(signal.SIGINT, lambda signum, frame: hit.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, before)
    if hit:
        raise KeyboardInterrupt


def _set_loopback_switch() -> None:
    key, value = LOOPBACK_ENV
    if "ray" in sys.modules and os.environ.get(key) != value:
        # Ray reads the switch when it is imported; processes it starts now still inherit it, the driver not.
        warnings.warn(f"RayBackend: ray was imported before {key}={value} was set, so the Ray processes started "
                      "now may listen on every interface; set it in the environment before importing ray",
                      stacklevel=2)
    os.environ[key] = value


class RayBackend:
    """Fit every cell as a Ray task, on a cluster or on a local Ray instance.

    Each task reserves :data:`FIT_THREADS` CPUs (``@ray.remote(num_cpus=FIT_THREADS)``) and runs torch at as
    many threads, so Ray runs as many cells at once as the cluster has CPUs.

    Ray starts (or connects) on the first :meth:`map` that has work, so a study read entirely from its cache
    starts nothing. :meth:`close` shuts Ray down if this backend initialised it.

    Args:
        address: A running cluster's address (``"HEAD:6379"``, or ``"auto"`` for the one on this machine);
            ``None`` starts a private Ray instance on this machine with every socket on 127.0.0.1, whatever
            ``RAY_ADDRESS`` says.
        num_cpus: CPUs of the instance started when ``address`` is ``None`` (``None``: every CPU).
        timeout: Seconds the cluster at ``address`` has to accept a connection and let Ray connect (> 0).

    Raises:
        ImportError: If Ray is not installed.
        TypeError: If an argument has the wrong type.
        ValueError: If ``num_cpus`` is below 1 or given with an ``address``, or ``timeout`` is not a
            positive finite number, or ``address`` is empty.
        ConnectionError: From :meth:`map`, when the cluster at ``address`` does not answer within ``timeout``.
    """

    remote = True

    def __init__(self, address: str | None = None, *, num_cpus: int | None = None,
                 timeout: float = CONNECT_TIMEOUT) -> None:
        if address is not None and not isinstance(address, str):
            raise TypeError(f"RayBackend: address must be a str or None, got {type(address).__name__}")
        if address is not None and not address.strip():
            raise ValueError("RayBackend: address must name a cluster (HOST:PORT or auto), got an empty string")
        if isinstance(timeout, bool) or not isinstance(timeout, (int, float)):
            raise TypeError(f"RayBackend: timeout must be a number of seconds, got {type(timeout).__name__}")
        if not (math.isfinite(timeout) and timeout > 0):
            raise ValueError(f"RayBackend: timeout must be a positive finite number of seconds, got {timeout}")
        if num_cpus is not None and (isinstance(num_cpus, bool) or not isinstance(num_cpus, int)):
            raise TypeError(f"RayBackend: num_cpus must be an int, got {type(num_cpus).__name__}")
        if num_cpus is not None and num_cpus < 1:
            raise ValueError(f"RayBackend: num_cpus must be >= 1, got {num_cpus}")
        if address is not None and num_cpus is not None:
            raise ValueError("RayBackend: num_cpus sizes a Ray instance started here; with an address the "
                             "cluster's own CPUs count")
        if importlib.util.find_spec("ray") is None:
            raise ImportError("RayBackend: Ray is not installed; install the ray extra: pip install 'torchik[ray]'")
        self.address = address
        self.num_cpus = num_cpus
        self.timeout = float(timeout)
        self._owns_ray = False
        self._reaper: subprocess.Popen | None = None

    def _ray(self):
        if _is_loopback(self.address):
            _set_loopback_switch()
        import ray

        if not ray.is_initialized():
            # Ray's INFO lines ("Started a local Ray instance") would precede the study's own output.
            kwargs = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
            if self.address is None:
                with _deferred_sigint():
                    before = _children(os.getpid())
                    # "local": a new instance, never the cluster of RAY_ADDRESS or of a stale ray_current_cluster.
                    ray.init(address="local", num_cpus=self.num_cpus, **kwargs)
                    self._owns_ray = True
                    self._start_reaper(_children(os.getpid()) - before)
            else:
                self._connect(ray, kwargs)
                self._owns_ray = True
        return ray

    def _connect(self, ray, kwargs: dict) -> None:
        """``ray.init(address)`` within :attr:`timeout` seconds, or one ``ConnectionError`` naming the address."""
        where = f"RayBackend: the Ray cluster at {self.address!r}"
        target = _host_port(self.address)
        if target is not None:
            try:
                socket.create_connection(target, timeout=self.timeout).close()
            except OSError as err:
                why = "no answer" if isinstance(err, TimeoutError) else (err.strerror or type(err).__name__)
                raise ConnectionError(f"{where} cannot be reached ({why}; timeout {self.timeout:g} s); is it "
                                      "running, and is the address HOST:PORT of its head?") from None
        outcome: list[BaseException | None] = []

        def init() -> None:
            try:
                ray.init(address=self.address, **kwargs)
                outcome.append(None)
            except BaseException as err:  # handed to the driver thread below
                outcome.append(err)

        # Ray's connection retries for minutes on its own; a thread bounds the wait.
        thread = threading.Thread(target=init, name="torchik-ray-connect", daemon=True)
        thread.start()
        thread.join(self.timeout)
        if not outcome:
            raise ConnectionError(f"{where} accepted a connection but Ray did not connect within "
                                  f"{self.timeout:g} s (raise --ray-timeout for a slow cluster)")
        if outcome[0] is not None:
            err = outcome[0]
            raise ConnectionError(f"{where} refused Ray's connection: {type(err).__name__}: "
                                  f"{' '.join(str(err).split())[:300]}") from None

    def _start_reaper(self, roots: set[int]) -> None:
        """The reaper process of :mod:`torchik.study._reaper` for the processes Ray started here."""
        if not roots or not os.path.isdir("/proc"):
            return
        script = os.path.join(os.path.dirname(os.path.abspath(__file__)), "_reaper.py")
        self._reaper = subprocess.Popen([sys.executable, script, *map(str, sorted(roots))], stdin=subprocess.PIPE,
                                        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                        start_new_session=True, close_fds=True)

    def map(self, tasks: Sequence[CellTask], splits: Splits, *, seed: int,
            runs: int) -> Iterator[tuple[CellTask, CellResult]]:
        """Submit every task at once; yield ``(task, cell)`` as each finishes.

        The splits go to Ray's object store once and every task reads them from there; each task runs torch
        at :data:`FIT_THREADS` threads. A task that raises (a bug, not a failed fit: those come back as cells
        with an ``error``) re-raises here.
        """
        if not tasks:
            return
        ray = self._ray()
        remote = ray.remote(num_cpus=FIT_THREADS)(_ray_task)
        data = ray.put(splits)
        pending = {remote.remote(task, data, seed, runs): task for task in tasks}
        try:
            while pending:
                (ready,), _ = ray.wait(list(pending), num_returns=1)
                yield pending.pop(ready), ray.get(ready)
        finally:
            for ref in pending:  # an interrupted study does not leave its tasks running on the cluster
                ray.cancel(ref)

    def close(self) -> None:
        """Shut Ray down if this backend initialised it; no process of a local instance outlives this call."""
        with _no_sigint():
            if self._owns_ray:
                import ray

                ray.shutdown()
                self._owns_ray = False
            if self._reaper is not None:
                # Closing its pipe makes the reaper kill what ray.shutdown() left running, then exit.
                self._reaper.stdin.close()
                try:
                    self._reaper.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    self._reaper.kill()
                self._reaper = None

    def __enter__(self) -> RayBackend:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_backend(kind: str = "local", *, jobs: int = 1, address: str | None = None,
                 timeout: float = CONNECT_TIMEOUT) -> LocalBackend | RayBackend:
    """The backend named ``kind`` (one of :data:`BACKENDS`).

    Args:
        kind: ``"local"`` or ``"ray"``.
        jobs: Worker processes of the local backend (the Ray backend's parallelism is its cluster's CPUs).
        address: The Ray cluster's address (``None``: a private Ray instance started on this machine).
        timeout: Seconds the Ray cluster at ``address`` has to answer (:class:`RayBackend`).

    Raises:
        ValueError: If ``kind`` is unknown, or ``address`` is given to the local backend.
        ImportError: If ``kind`` is ``"ray"`` and Ray is not installed.
    """
    if kind not in BACKENDS:
        raise ValueError(f"make_backend: unknown backend {kind!r}; expected one of {', '.join(BACKENDS)}")
    if kind == "ray":
        return RayBackend(address, timeout=timeout)
    if address is not None:
        raise ValueError(f"make_backend: address {address!r} applies to the ray backend only")
    return LocalBackend(jobs)
