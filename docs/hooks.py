"""MkDocs hooks of torchik's documentation.

An API page of a module that this checkout does not have (``torchik.calibration`` before it lands) is dropped
from the files and from the navigation, so the strict build neither fails on it nor references a module that
does not exist.
"""

from __future__ import annotations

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
