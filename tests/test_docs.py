"""The documentation site builds with ``mkdocs build --strict`` (any warning fails) and documents every public name,
and every ``python`` block of the guides runs as written.

The build runs the venv's MkDocs (the ``docs`` extra) in a subprocess on a temporary output folder, so the
work tree is left alone; mkdocstrings reads torchik's docstrings from this checkout.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


#: Modules whose ``__all__`` the API reference documents, and the page that does.
API_PAGES = {
    "torchik.models": "api/models.html",
    "torchik.models.metric": "api/models.html",
    "torchik.quantizers": "api/quantizers.html",
    "torchik.robots": "api/robots.html",
    "torchik.data": "api/data.html",
    "torchik.metrics": "api/metrics.html",
    "torchik.ik": "api/ik.html",
    "torchik.collision": "api/collision.html",
    "torchik.viz": "api/viz.html",
    "torchik.study": "api/study.html",
    "torchik.study.config": "api/study.html",
    "torchik.study.runner": "api/study.html",
    "torchik.study.backends": "api/study.html",
    "torchik.study.registry": "api/study.html",
    "torchik.study.cells": "api/study.html",
    "torchik.study.selection": "api/study.html",
    "torchik.study.records": "api/study.html",
}

#: Diary language that the issue bans from user-facing text.
DIARY = ("an hour earlier", "lead's measurement", "last session", "earlier round", "this session",
         "previous run", "earlier in the session")


def build(out: Path) -> Path:
    for module in ("mkdocs", "material", "mkdocstrings_handlers.python"):
        pytest.importorskip(module, reason="needs the docs extra: pip install -e '.[docs]'")
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NO_MKDOCS_2_WARNING": "1", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--config-file",
                           str(ROOT / "mkdocs.yml"), "--site-dir", str(out)],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"mkdocs build --strict failed:\n{log}"
    assert not re.search(r"^WARNING", log, re.M), log
    return out


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    return build(tmp_path_factory.mktemp("site"))


def test_build_is_deterministic(site, tmp_path):
    again = build(tmp_path / "again")
    files = sorted(p.relative_to(site) for p in site.rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(again) for p in again.rglob("*") if p.is_file())
    assert all((site / f).read_bytes() == (again / f).read_bytes() for f in files)


def test_strict_build_writes_every_page(site):
    for page in ("index.html", "install.html", "guides/study.html", "guides/models.html", "guides/pose-ik.html",
                 "guides/ik-in-motion.html", "guides/ray.html", "guides/benchmarks.html",
                 "guides/troubleshooting.html", *set(API_PAGES.values())):
        assert (site / page).is_file(), page


def test_api_reference_has_every_public_name(site):
    missing = []
    for module, page in API_PAGES.items():
        html = (site / page).read_text(encoding="utf-8")
        mod = importlib.import_module(module)
        for name in mod.__all__:
            ids = [f'id="{module}.{name}"']
            if hasattr(mod, "__path__") and importlib.util.find_spec(f"{module}.{name}") is not None:
                # A function that shadows its own submodule (torchik.ik.refine) is documented by its full path.
                ids = [f'id="{module}.{name}.{name}"']
            if not any(i in html for i in ids):
                missing.append(f"{module}.{name} ({page})")
    assert not missing, "not in the API reference: " + ", ".join(missing)


def test_calibration_page_only_when_the_module_exists(site):
    exists = (ROOT / "torchik" / "calibration.py").exists() or (ROOT / "torchik" / "calibration").is_dir()
    assert (site / "api" / "calibration.html").is_file() == exists


def test_benchmark_tables_are_included(site):
    html = (site / "guides" / "benchmarks.html").read_text(encoding="utf-8")
    text = (ROOT / "benchmarks" / "README.md").read_text(encoding="utf-8")
    assert "bench_pose_ik.py" in html and "bench_kmeans.py" in html
    assert text.count("\n|---") == html.count("<table>")


def test_no_diary_language():
    files = [ROOT / "README.md", ROOT / "benchmarks" / "README.md", *sorted((ROOT / "docs").rglob("*.md")),
             *sorted((ROOT / "examples").glob("*.py"))]
    hits = [f"{f.relative_to(ROOT)}: {p!r}" for f in files for p in DIARY if p in f.read_text(encoding="utf-8").lower()]
    assert not hits, hits


def test_readme_is_a_front_page():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.splitlines()) <= 300
    assert "./scripts/setup.sh && .venv/bin/torchik study --robot planar2r" in text
    assert "./scripts/setup.sh && .venv/bin/python -m pytest -q" in text


def test_sphinx_roles_become_links(site):
    html = (site / "api" / "ik.html").read_text(encoding="utf-8")
    assert not re.search(r":(class|func|meth|mod|data|attr):<code>", html)
    leftovers = [p.name for p in site.rglob("*.html") if re.search(r":(class|func|meth|mod):<code>", p.read_text("utf-8"))]
    assert not leftovers, leftovers
    assert re.search(r'<a href="[^"]*#torchik\.[\w.]+"><code>', html)
    index = (site / "search" / "search_index.json").read_text(encoding="utf-8")
    assert not re.search(r":(class|func|meth|mod|data|attr|obj|exc):<code>", index)   # the search previews too


# ------------------------------------------------------------------------------------------ the guides' code blocks
GUIDES = ROOT / "docs" / "guides"
#: Pages whose blocks another test runs (tests/test_examples.py runs models.md as one session).
RUN_ELSEWHERE = {"models.md"}
#: Pages whose blocks read test data: they run in that folder (collision.md reads example-robot-data's Panda).
WORKDIR = {"collision.md": Path(__file__).parent / "data" / "collision"}
#: Each page's blocks run at small sizes, like the README's (tests/test_examples.py): a 256-prototype seed model
#: (the default 2048 makes ``fit`` build a larger sibling table) and studies without
#: figures and TensorBoard (the study's tests check those). Every other line runs as written.
SMALL = {
    "pose-ik.md": {"PoseIK(robot, seed=0)": "PoseIK(robot, prototypes=256, seed=0)"},
    "ik-in-motion.md": {"PoseIK(robot, seed=0)": "PoseIK(robot, prototypes=256, seed=0)"},
    "calibration.md": {"PoseIK(cal)": "PoseIK(cal, prototypes=256)"},
    "study.md": {"quick=True,": "quick=True, figures=False, tensorboard=False,"},
    "collision.md": {"PoseIK(robot, collision=model, seed=0)": "PoseIK(robot, collision=model, seed=0, prototypes=512, "
                     "sibling_sources=0, all_seeds=64)"},
    "ray.md": {"quick=True)": "quick=True, figures=False, tensorboard=False)"},
}


def python_blocks(page: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", page.read_text(encoding="utf-8"), re.S)


def guide_pages() -> list[str]:
    return sorted(p.name for p in GUIDES.glob("*.md") if python_blocks(p) and p.name not in RUN_ELSEWHERE)


def test_small_sizes_apply_once():
    for page, swaps in SMALL.items():
        code = "\n".join(python_blocks(GUIDES / page))
        for text in swaps:
            assert code.count(text) == 1, (page, text)


def test_every_guide_with_code_is_run():
    assert {"pose-ik.md", "ik-in-motion.md", "robots.md", "calibration.md", "study.md", "ray.md",
            "collision.md"} <= set(guide_pages())


@pytest.mark.parametrize("page", [pytest.param(p, marks=pytest.mark.xdist_group("ray")) if p == "ray.md" else p
                                  for p in guide_pages()])   # with the other Ray tests: one Ray instance at a time
def test_guide_blocks_run_as_written(page, tmp_path):
    """A page's blocks, in order, in one interpreter (one namespace: a block may use what an earlier one made), from
    an empty working directory (the examples name the shipped arms, never a path into the repository)."""
    if page == "ray.md":
        if importlib.util.find_spec("ray") is None:  # never import ray here: it reads the loopback switch once
            pytest.skip("needs the ray extra")
    code = "\n".join(python_blocks(GUIDES / page))
    for text, small in SMALL.get(page, {}).items():
        code = code.replace(text, small)
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=WORKDIR.get(page, tmp_path), env=env,
                          capture_output=True, text=True, timeout=600)
    log = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"docs/guides/{page}'s python blocks failed:\n{log}"
    assert "Warning" not in log, f"docs/guides/{page}'s python blocks warn:\n{log}"
