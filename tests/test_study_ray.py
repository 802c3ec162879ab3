"""The study on the Ray backend against the local one, on a real local Ray instance.

One module-scoped fixture does the expensive work once: a quick planar study on the local backend; the same
study on a Ray instance started by :class:`~torchik.study.backends.RayBackend` (its sockets recorded while it
runs); a study interrupted on the local backend and resumed on Ray; a second driver (the ``torchik study``
command line, another process) sent to the same instance with ``--address``; then Ray shut down and the
Ray-fitted cache read back on the local backend. The tests check what it recorded.
"""

from __future__ import annotations

import ipaddress
import json
import os
import subprocess
import sys
import time
import types
import warnings
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from torchik.cli import study
from torchik.study import backends, config, runner
from study_helpers import strip_timings

MODELS = ("RBFN", "LWR", "LLM")
ROOT = Path(__file__).resolve().parents[1]


class _Interrupt(Exception):
    pass


def _cfg(out: Path, **kw) -> config.StudyConfig:
    return config.StudyConfig(robot="planar2r", models=MODELS, runs=2, quick=True, seed=1, out=out, progress=False,
                              figures=False, tensorboard=False, **kw)


def _descendants(pid: int) -> set[int]:
    """Every live process below ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            fields = stat[stat.rindex(")") + 2:].split()  # after "pid (comm) "
            children.setdefault(int(fields[1]), []).append(int(entry))
    out, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            out.add(child)
            todo.append(child)
    return out


def _alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat[stat.rindex(")") + 2] != "Z"


def _name(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/comm").read_text().strip()
    except OSError:
        return "?"


def _address(hex_addr: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address:
    # /proc/net/tcp{,6} write addresses as 32-bit words in host (little-endian) order.
    words = [bytes.fromhex(hex_addr[i:i + 8])[::-1] for i in range(0, len(hex_addr), 8)]
    raw = b"".join(words)
    return ipaddress.IPv4Address(raw) if len(raw) == 4 else ipaddress.IPv6Address(raw)


def _sockets(pids: set[int]) -> list[tuple[str, str, int]]:
    """``(process name, address, port)`` of every listening TCP socket and bound UDP socket of ``pids``."""
    owner = {}
    for pid in pids:
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
        except OSError:
            continue
        for fd in fds:
            try:
                link = os.readlink(f"/proc/{pid}/fd/{fd}")
            except OSError:
                continue
            if link.startswith("socket:["):
                owner[link[8:-1]] = pid
    out = []
    for table, state in (("tcp", "0A"), ("tcp6", "0A"), ("udp", "07"), ("udp6", "07")):  # 0A LISTEN, 07 bound
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            f = line.split()
            if f[3] == state and f[9] in owner:
                addr, port = f[1].split(":")
                out.append((_name(owner[f[9]]), str(_address(addr)), int(port, 16)))
    return out


def _is_loopback(text: str) -> bool:
    ip = ipaddress.ip_address(text)
    mapped = getattr(ip, "ipv4_mapped", None)
    return ip.is_loopback or (mapped is not None and mapped.is_loopback)


@pytest.fixture(scope="module")
def study_runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ray")
    rec = {"tmp": tmp}
    rec["local"] = runner.run_study(_cfg(tmp / "local"))

    seen = []

    def stop_after_three(model, key, cached):
        seen.append((model, key))
        if len(seen) == 3:
            raise _Interrupt

    with pytest.raises(_Interrupt):
        runner.run_study(_cfg(tmp / "mixed", on_cell=stop_after_three))
    rec["interrupted"] = list(seen)

    me = os.getpid()
    before = _descendants(me)
    backend = backends.RayBackend(num_cpus=2)
    try:
        rec["ray"] = runner.run_study(_cfg(tmp / "ray", backend="ray"), backend)
        import ray  # imported by the backend by now

        ray_procs = _descendants(me) - before
        rec["ray_names"] = {_name(p) for p in ray_procs}
        rec["sockets"] = _sockets({me, *ray_procs})
        rec["mixed"] = runner.run_study(_cfg(tmp / "mixed", backend="ray"), backend)
        address = ray.get_runtime_context().gcs_address
        rec["cli"] = subprocess.run(
            [sys.executable, "-m", "torchik.cli", "study", "--robot", "planar2r", "--quick", "--runs", "2",
             "--seed", "1", "--models", "RBFN", "--backend", "ray", "--address", address,
             "--out", str(tmp / "cli"), "--no-progress"],
            cwd=ROOT, capture_output=True, text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
        rec["address"] = address
    finally:
        backend.close()
    deadline = time.monotonic() + 30
    while any(_alive(p) for p in ray_procs) and time.monotonic() < deadline:
        time.sleep(0.2)
    rec["leftover"] = [(p, _name(p)) for p in ray_procs if _alive(p)]
    rec["ray_initialized_after_close"] = ray.is_initialized()
    rec["back"] = runner.run_study(_cfg(tmp / "ray"))
    return rec


def test_ray_results_equal_local(study_runs):
    local, on_ray = study_runs["local"], study_runs["ray"]
    assert on_ray.stats.cached == [] and len(on_ray.stats.fitted) == 4 + 1 + 2
    assert strip_timings(on_ray.summary) == strip_timings(local.summary)
    assert on_ray.summary["models"]["RBFN"]["fit_seconds"] > 0


def test_ray_cache_cells_equal_local(study_runs):
    tmp = study_runs["tmp"]
    local = sorted((tmp / "local" / "planar2r" / "cache").rglob("*.pt"))
    on_ray = sorted((tmp / "ray" / "planar2r" / "cache").rglob("*.pt"))
    rel = [p.relative_to(tmp / "local") for p in local]
    assert len(local) == 7 and rel == [p.relative_to(tmp / "ray") for p in on_ray]
    for a_path, b_path in zip(local, on_ray):
        a, b = torch.load(a_path, weights_only=True), torch.load(b_path, weights_only=True)
        assert set(a) == set(b) and a["meta"] == b["meta"], a_path
        assert torch.equal(a["val_mse"], b["val_mse"]), a_path
        assert torch.isfinite(a["val_mse"]).all(), a_path
        for key in ("shown", "seeds", "error", "warnings"):
            assert a[key] == b[key], (a_path, key)
        assert len(a["states"]) == len(b["states"]) == 2
        for sa, sb in zip(a["states"], b["states"]):
            assert set(sa) == set(sb)
            for k in sa:
                if isinstance(sa[k], torch.Tensor):
                    assert sa[k].dtype == sb[k].dtype and torch.equal(sa[k], sb[k]), (a_path, k)
                else:
                    assert sa[k] == sb[k], (a_path, k)


def test_resume_across_backends(study_runs):
    local, mixed, back = study_runs["local"], study_runs["mixed"], study_runs["back"]
    interrupted = study_runs["interrupted"]
    # Local -> Ray: the three cells the interrupted local run cached are read, the other four fitted on Ray.
    assert mixed.stats.cached == interrupted
    assert len(mixed.stats.fitted) == 4 and set(mixed.stats.fitted).isdisjoint(interrupted)
    assert strip_timings(mixed.summary) == strip_timings(local.summary)
    # Ray -> local: every cell the Ray run cached is read back, nothing is refitted.
    assert back.stats.fitted == [] and len(back.stats.cached) == 7
    assert strip_timings(back.summary) == strip_timings(local.summary)


def test_cli_second_driver_with_address(study_runs):
    cli = study_runs["cli"]
    assert cli.returncode == 0, cli.stderr[-2000:]
    assert study_runs["address"].startswith("127.0.0.1:")
    results = json.loads((study_runs["tmp"] / "cli" / "planar2r" / "results.json").read_text())
    assert results["ranking"] == ["RBFN"]
    # The command line's quick grid and seed are the fixture's, so RBFN's figures are the local run's.
    ours = strip_timings(results)["models"]["RBFN"]
    theirs = strip_timings(study_runs["local"].summary)["models"]["RBFN"]
    assert ours == theirs
    assert len(list((study_runs["tmp"] / "cli" / "planar2r" / "cache" / "RBFN").glob("*.pt"))) == 4


def test_every_ray_socket_is_on_loopback(study_runs):
    sockets = study_runs["sockets"]
    names = study_runs["ray_names"]
    assert {"gcs_server", "raylet"} <= names, names
    listeners = {name for name, _, _ in sockets}
    assert {"gcs_server", "raylet"} <= listeners, sockets
    outside = [s for s in sockets if not _is_loopback(s[1])]
    assert outside == [], outside


def test_shutdown_leaves_no_ray_process(study_runs):
    assert study_runs["leftover"] == []
    assert study_runs["ray_initialized_after_close"] is False


# ---------------------------------------------------------------------------------------------- errors
def test_ray_not_installed(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # what find_spec and import see when it is missing
    with pytest.raises(ImportError, match=r"torchik\[ray\]"):
        backends.make_backend("ray")
    assert study.main(["--robot", "planar2r", "--quick", "--backend", "ray", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "torchik[ray]" in err and len(err.splitlines()) == 1
    assert not any(tmp_path.iterdir())


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--backend", "dask"], "--backend"),
        (["--address", "127.0.0.1:6379"], "--address"),
    ],
)
def test_backend_cli_errors(argv, needle, capsys, tmp_path):
    assert study.main([*argv, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and len(err.splitlines()) == 1
    assert not any(tmp_path.iterdir())


def test_backend_argument_errors():
    with pytest.raises(ValueError, match="unknown backend 'dask'"):
        backends.make_backend("dask")
    with pytest.raises(ValueError, match="ray backend only"):
        backends.make_backend("local", address="127.0.0.1:6379")
    with pytest.raises(ValueError, match="jobs must be >= 1, got 0"):
        backends.LocalBackend(0)
    with pytest.raises(TypeError, match="jobs must be an int"):
        backends.LocalBackend(2.0)
    with pytest.raises(ValueError, match="num_cpus must be >= 1, got 0"):
        backends.RayBackend(num_cpus=0)
    with pytest.raises(TypeError, match="address must be a str"):
        backends.RayBackend(6379)
    with pytest.raises(ValueError, match="num_cpus"):
        backends.RayBackend("127.0.0.1:6379", num_cpus=2)


def test_local_workers_give_the_in_process_bits(study_runs, tmp_path):
    # Two worker processes against the in-process fit: one torch thread count everywhere, the same bits.
    pooled = runner.run_study(replace(_cfg(tmp_path), models=("RBFN",), jobs=2))
    assert len(pooled.stats.fitted) == 4
    ours = strip_timings(pooled.summary)["models"]["RBFN"]
    assert ours == strip_timings(study_runs["local"].summary)["models"]["RBFN"]


@pytest.mark.parametrize(
    "address, loopback",
    [(None, True), ("127.0.0.1:6379", True), ("localhost:6379", True), ("ray://127.0.0.1:10001", True),
     ("10.1.2.3:6379", False), ("head.example:6379", False), ("auto", False)],
)
def test_which_addresses_get_the_loopback_switch(address, loopback):
    assert backends._is_loopback(address) is loopback


def test_switch_set_after_ray_import_warns(monkeypatch):
    key, value = backends.LOOPBACK_ENV
    monkeypatch.setitem(sys.modules, "ray", types.ModuleType("ray"))
    monkeypatch.delenv(key, raising=False)
    with pytest.warns(UserWarning, match="imported before"):
        backends._set_loopback_switch()
    assert os.environ[key] == value
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        backends._set_loopback_switch()  # already set: nothing to warn about
