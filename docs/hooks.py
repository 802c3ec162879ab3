"""MkDocs hooks of torchik's documentation.

An API page of a module that this checkout does not have (``torchik.calibration`` before it lands) is dropped
from the files and from the navigation, so the strict build neither fails on it nor references a module that
does not exist. After the build, the docstrings' Sphinx roles become links into the API reference (plain code in
the search index).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

OPTIONAL_API_PAGES = {"api/calibration.md": "torchik.calibration"}


def _missing(config) -> set[str]:
    root = Path(config["config_file_path"]).parent
    missing = set()
    for page, module in OPTIONAL_API_PAGES.items():
        parts = module.split(".")
        pkg, mod = root.joinpath(*parts), root.joinpath(*parts[:-1], parts[-1] + ".py")
        if not (pkg / "__init__.py").exists() and not mod.exists():
            missing.add(page)
    return missing


def _prune(nav, missing):
    out = []
    for item in nav:
        if isinstance(item, dict):
            (title, value), = item.items()
            if isinstance(value, list):
                out.append({title: _prune(value, missing)})
            elif value not in missing:
                out.append(item)
        elif item not in missing:
            out.append(item)
    return out


def on_config(config):
    missing = _missing(config)
    if missing and config["nav"]:
        config["nav"] = _prune(config["nav"], missing)
    return config


def on_files(files, config):
    for page in _missing(config):
        f = files.get_file_from_path(page)
        if f is not None:
            files.remove(f)
    return files


# The docstrings cross-reference in Sphinx roles (":class:`LearnedIK`"), which Markdown renders as the role's
# name before a code span. After the build, each role becomes a link to the object's entry in the API
# reference where one exists (by full path, or by the unique entry whose path ends with the name), and plain
# code otherwise.
_ROLE = re.compile(r":(?:class|func|meth|mod|data|attr|obj|exc):<code>(~?)([\w.]+)(\(\))?</code>")
_ID = re.compile(r'id="(torchik(?:\.\w+)+)"')


def _resolve(name: str, ids: dict[str, Path]) -> str | None:
    if name in ids:
        return name
    ends = sorted(i for i in ids if i.endswith("." + name))
    return ends[0] if len(ends) == 1 else None


def on_post_build(config):
    site = Path(config["site_dir"])
    pages = sorted(site.rglob("*.html"))
    ids: dict[str, Path] = {}
    for page in pages:
        for m in _ID.finditer(page.read_text(encoding="utf-8")):
            ids.setdefault(m.group(1), page)
    for page in pages:
        html = page.read_text(encoding="utf-8")

        def link(m: re.Match, page: Path = page) -> str:
            tilde, name, call = m.groups()
            shown = (name.rsplit(".", 1)[-1] if tilde else name) + (call or "")
            target = _resolve(name, ids)
            if target is None:
                return f"<code>{shown}</code>"
            href = Path(os.path.relpath(ids[target], page.parent)).as_posix()
            return f'<a href="{href}#{target}"><code>{shown}</code></a>'

        new = _ROLE.sub(link, html)
        if new != html:
            page.write_text(new, encoding="utf-8")
    # The search index holds the pages' text too (its previews show it): the roles become plain code there.
    index = site / "search" / "search_index.json"
    if index.is_file():
        text = index.read_text(encoding="utf-8")

        def code(m: re.Match) -> str:
            tilde, name, call = m.groups()
            return f"<code>{(name.rsplit('.', 1)[-1] if tilde else name) + (call or '')}</code>"

        new = _ROLE.sub(code, text)
        if new != text:
            index.write_text(new, encoding="utf-8")
