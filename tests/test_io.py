"""torchik._io, the one writer: atomic replacement, and the permission bits a plain ``open()`` would give."""

from __future__ import annotations

import os
import stat

import pytest

from torchik import _io


def _mode(path):
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_a_new_file_gets_the_mode_of_open_under_the_umask(tmp_path, umask):
    old = os.umask(umask)
    try:
        _io.write_text(tmp_path / "a.txt", "x")
        with open(tmp_path / "b.txt", "w") as f:   # the reference: what open() gives under this umask
            f.write("x")
    finally:
        os.umask(old)
    assert _mode(tmp_path / "a.txt") == _mode(tmp_path / "b.txt") == 0o666 & ~umask


def test_a_replaced_file_keeps_its_mode_and_no_temporary_is_left(tmp_path):
    path = tmp_path / "a.json"
    path.write_text("{}")
    os.chmod(path, 0o640)
    _io.write_json(path, {"k": 1})
    assert _mode(path) == 0o640 and path.read_text() == '{\n  "k": 1\n}\n'
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.json"]


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "a.bin"
    path.write_bytes(b"old")

    def fail(f):
        f.write(b"half")
        raise RuntimeError("stop")

    with pytest.raises(RuntimeError, match="stop"):
        _io.atomic_write(path, fail)
    assert path.read_bytes() == b"old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.bin"]
