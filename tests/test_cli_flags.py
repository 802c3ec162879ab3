"""CLI errors name the command's flags (``--end-link``), never the library's argument names (``end_link``)."""

from __future__ import annotations

import pytest

from torchik.cli import main, study
from torchik.cli.common import flag_message

# Two arms on one base: the URDF has two leaf links, so the end link must be named.
TWO_LEAVES = """<robot name="fork">
  <link name="base"/><link name="left"/><link name="right"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="left"/><axis xyz="0 0 1"/>
    <origin xyz="0 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  <joint name="j2" type="revolute"><parent link="base"/><child link="right"/><axis xyz="0 0 1"/>
    <origin xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>
"""


@pytest.fixture
def fork(tmp_path):
    path = tmp_path / "fork.urdf"
    path.write_text(TWO_LEAVES)
    return str(path)


def _one_error(code: int, err: str) -> str:
    assert code == 2 and "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("torchik: error: "), err
    return lines[0]


def test_study_names_the_end_link_flag(fork, tmp_path, capsys):
    code = study.main(["--robot", fork, "--out", str(tmp_path / "out"), "--quick", "--no-progress"])
    line = _one_error(code, capsys.readouterr().err).replace(fork, "URDF")
    assert "pass --end-link" in line and "end_link" not in line


@pytest.mark.parametrize("extra, flags", [
    ([], ["--end-link"]),
    (["--base-link", "left", "--end-link", "right"], ["--base-link", "--end-link"]),
])
def test_ik_fit_names_the_link_flags(fork, tmp_path, capsys, extra, flags):
    code = main(["ik", "fit", "--robot", fork, *extra, "--out", str(tmp_path / "a.pt")])
    line = _one_error(code, capsys.readouterr().err).replace(fork, "URDF")
    assert all(f in line for f in flags) and "end_link" not in line and "base_link" not in line


def test_flag_message_leaves_quoted_names_and_longer_words():
    exc = ValueError("load_robot: end_link 'end_link' of x is base_link; pass end_link\n (my_end_link)")
    assert flag_message(exc, ["--end-link", "--base-link"]) == (
        "load_robot: --end-link 'end_link' of x is --base-link; pass --end-link (my_end_link)")
