"""The study's backends under hostile conditions: foreign Ray addresses, dead clusters, Ctrl-C and kill -9.

Unit tests replace ``ray`` by a recording stand-in (no Ray process starts); the command-line tests run
``torchik study`` in a subprocess, interrupt it, and read ``/proc`` for what is left.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import os
import signal
import socket
import subprocess
import sys
import time
import types
from pathlib import Path

import pytest

from torchik.study import backends

ROOT = Path(__file__).resolve().parents[1]
STUDY = [sys.executable, "-m", "torchik.cli", "study", "--robot", "planar2r", "--quick", "--runs", "2",
         "--no-baselines", "--no-tuned", "--no-ard", "--no-progress"]


class FakeRay(types.ModuleType):
    """Records ``ray.init`` calls; ``init_seconds`` makes init hang like a cluster that never answers."""

    def __init__(self, init_seconds: float = 0.0):
        super().__init__("ray")
        self.__spec__ = importlib.machinery.ModuleSpec("ray", None)
        self.calls: list[dict] = []
        self.init_seconds = init_seconds
        self.up = False

    def is_initialized(self):
        return self.up

    def init(self, **kwargs):
        self.calls.append(kwargs)
        time.sleep(self.init_seconds)
        self.up = True

    def shutdown(self):
        self.up = False


@pytest.fixture
def fake_ray(monkeypatch):
    monkeypatch.setenv(*backends.LOOPBACK_ENV)  # as if set before ray was imported
    ray = FakeRay()
    monkeypatch.setitem(sys.modules, "ray", ray)
    return ray


def test_without_an_address_ray_starts_a_private_instance_whatever_ray_address_says(fake_ray, monkeypatch):
    monkeypatch.setenv("RAY_ADDRESS", "10.255.255.1:6379")
    backend = backends.RayBackend(num_cpus=2)
    backend._ray()
    assert fake_ray.calls == [{"address": "local", "num_cpus": 2, "include_dashboard": False,
                               "log_to_driver": False, "logging_level": 30}]
    backend.close()
    assert not fake_ray.up


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_address_where_nothing_listens_is_one_connection_error_naming_it(fake_ray):
    address = f"127.0.0.1:{_closed_port()}"
    backend = backends.RayBackend(address, timeout=5)
    with pytest.raises(ConnectionError, match=rf"Ray cluster at '{address}' cannot be reached \(Connection refused"):
        backend._ray()
    assert fake_ray.calls == []


def test_a_listener_that_never_lets_ray_connect_times_out(monkeypatch):
    monkeypatch.setenv(*backends.LOOPBACK_ENV)
    ray = FakeRay(init_seconds=30.0)
    monkeypatch.setitem(sys.modules, "ray", ray)
    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        address = f"127.0.0.1:{server.getsockname()[1]}"
        backend = backends.RayBackend(address, timeout=0.5)
        start = time.monotonic()
        with pytest.raises(ConnectionError, match=rf"'{address}' accepted a connection but Ray did not connect "
                                                  r"within 0.5 s"):
            backend._ray()
        assert time.monotonic() - start < 10  # bounded by the timeout, not by Ray's own retries
    assert ray.calls[0]["address"] == address


@pytest.mark.parametrize("kwargs,error,message", [
    ({"timeout": 0}, ValueError, "RayBackend: timeout must be a positive finite number of seconds, got 0"),
    ({"timeout": float("inf")}, ValueError, "RayBackend: timeout must be a positive finite"),
    ({"timeout": "5"}, TypeError, "RayBackend: timeout must be a number of seconds, got str"),
    ({"address": " "}, ValueError, "RayBackend: address must name a cluster"),
])
def test_bad_ray_settings_are_refused(kwargs, error, message):
    if importlib.util.find_spec("ray") is None:  # never import ray here: it reads the loopback switch once
        pytest.skip("needs the ray extra")
    with pytest.raises(error, match=message):
        backends.RayBackend(**kwargs)


def _env(**extra):
    return {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", **extra}


def test_cli_dead_address_is_one_error_line(tmp_path):
    if importlib.util.find_spec("ray") is None:  # never import ray here: it reads the loopback switch once
        pytest.skip("needs the ray extra")
    address = f"127.0.0.1:{_closed_port()}"
    run = subprocess.run([*STUDY, "--models", "RBFN", "--backend", "ray", "--address", address, "--ray-timeout", "3",
                          "--out", str(tmp_path)], env=_env(), capture_output=True, text=True, timeout=300)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("torchik: error: ") and address in lines[0], run.stderr


def test_cli_ray_timeout_must_be_positive(tmp_path):
    run = subprocess.run([*STUDY, "--ray-timeout", "0", "--out", str(tmp_path)], env=_env(), capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 2 and run.stderr.strip() == (
        "torchik: error: --ray-timeout: must be a positive number of seconds, got 0.0")


def _tree(pid: int) -> dict[int, str]:
    """Live processes below ``pid``: ``pid -> command line``."""
    kids: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if stat[stat.rindex(")") + 2] != "Z":
                kids.setdefault(int(stat[stat.rindex(")") + 2:].split()[1]), []).append(int(entry))
    out, todo = {}, [pid]
    while todo:
        for child in kids.get(todo.pop(), []):
            try:
                out[child] = Path(f"/proc/{child}/cmdline").read_bytes().replace(b"\0", b" ").decode()
            except OSError:
                continue
            todo.append(child)
    return out


def _alive(pids) -> list[int]:
    left = []
    for pid in pids:
        try:
            stat = Path(f"/proc/{pid}/stat").read_text()
        except OSError:
            continue
        if stat[stat.rindex(")") + 2] != "Z":
            left.append(pid)
    return left


def _start_and_wait(args, out: Path, ready) -> tuple[subprocess.Popen, dict[int, str]]:
    """Start ``torchik study`` (Ctrl-C not ignored) and wait until ``ready(tree)`` and one cache entry exists."""
    proc = subprocess.Popen([*args, "--out", str(out)], env=_env(RAY_ADDRESS="10.255.255.1:6379"),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 240
    seen: dict[int, str] = {}
    while time.monotonic() < deadline and proc.poll() is None:
        seen.update(_tree(proc.pid))
        if ready(seen) and any((out / "planar2r" / "cache").rglob("*.pt")):
            return proc, seen
        time.sleep(0.2)
    proc.kill()
    pytest.fail(f"the study ended or stalled before it could be interrupted: {proc.communicate()}")


def _ray_up(tree) -> bool:
    return any("_reaper.py" in cmd for cmd in tree.values())


RAY_MODELS = ["--models", "RBFN,LMN,LWR,LLM,KSOM,CP", "--backend", "ray"]


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
def test_ctrl_c_on_ray_is_one_line_keeps_the_cache_and_leaves_no_ray_process(tmp_path):
    if importlib.util.find_spec("ray") is None:  # never import ray here: it reads the loopback switch once
        pytest.skip("needs the ray extra")
    proc, seen = _start_and_wait([*STUDY, *RAY_MODELS], tmp_path, _ray_up)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert err.splitlines() == [f"torchik: interrupted: the cells fitted so far are kept under {str(tmp_path)!r}; "
                                "the same command resumes from them"]
    seen.update(_tree(proc.pid))
    time.sleep(1)
    assert _alive(seen) == []
    assert any((tmp_path / "planar2r" / "cache").rglob("*.pt"))
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
def test_kill_9_of_the_driver_leaves_no_ray_process(tmp_path):
    if importlib.util.find_spec("ray") is None:  # never import ray here: it reads the loopback switch once
        pytest.skip("needs the ray extra")
    proc, seen = _start_and_wait([*STUDY, *RAY_MODELS], tmp_path, _ray_up)
    seen.update(_tree(proc.pid))
    proc.kill()
    proc.communicate(timeout=60)
    deadline = time.monotonic() + 30
    while _alive(seen) and time.monotonic() < deadline:
        time.sleep(0.2)
    assert _alive(seen) == [], {p: seen[p] for p in _alive(seen)}


@pytest.mark.skipif(not Path("/proc").is_dir(), reason="reads /proc")
def test_ctrl_c_on_local_workers_is_one_line(tmp_path):
    proc, seen = _start_and_wait([*STUDY, "--models", "RBFN,LMN,LWR,LLM,KSOM,CP", "--jobs", "2"], tmp_path,
                                 lambda tree: len(tree) >= 2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert err.splitlines() == [f"torchik: interrupted: the cells fitted so far are kept under {str(tmp_path)!r}; "
                                "the same command resumes from them"]
    time.sleep(1)
    assert _alive(seen) == []
