"""Where a study writes, and which settings a folder belongs to.

* :func:`robot_folder`: the folder name of a robot under ``--out``. A built-in robot keeps its name
  (``planar2r``); a URDF robot gets a sanitized slug of its ``<robot name>`` plus a short digest of the file's
  content (``ur5-1a2b3c4d``), so that a URDF never writes into a built-in's folder, nor into the folder of
  another URDF of the same name, and no ``name`` (``../../x``, ``/abs``) ever becomes a path.
* :func:`study_root`: that folder, resolved and checked to lie directly under ``--out``.
* :func:`settings_of` and :func:`claim`: every folder records the settings that produced it
  (``settings.json``, written before the first fit, so a killed run resumes); a run with other settings is
  refused with a :class:`SettingsConflict` unless it asks to overwrite, which removes the other settings'
  reports and figures (the fit cache stays: every cached cell is validated against its own key).
"""

from __future__ import annotations

import hashlib
import json
import re
import shutil
import tempfile
from pathlib import Path

from torchik._io import write_json
from torchik.study.cache import CACHE_VERSION
from torchik.study.config import StudyConfig

__all__ = ["SettingsConflict", "slug", "robot_folder", "study_root", "settings_of", "claim", "writable_dir",
           "SETTINGS_FILE"]

#: The file in a robot's folder that records the settings of its results.
SETTINGS_FILE = "settings.json"

#: The outputs of one settings; removed by ``claim(..., overwrite=True)`` when the settings change.
_OUTPUTS = ("results.json", "report.md", "figures", "tensorboard")

_UNSAFE = re.compile(r"[^A-Za-z0-9_.-]+")


class SettingsConflict(ValueError):
    """A study folder holds the results of other settings."""


def slug(name: str, *, max_len: int = 48) -> str:
    """A file-name-safe form of ``name``: letters, digits, ``_``, ``.`` and ``-`` only, no leading or trailing
    dot, dash or underscore, at most ``max_len`` characters; ``"robot"`` when nothing is left.

    Example:
        >>> slug("../../../tmp/x"), slug("/abs/dir"), slug("UR5 (gripper)")
        ('tmp_x', 'abs_dir', 'UR5_gripper')
    """
    text = _UNSAFE.sub("_", str(name))
    text = re.sub(r"\.{2,}", "_", text)
    text = re.sub(r"_{2,}", "_", text).strip("._-")[:max_len].strip("._-")
    return text or "robot"


def robot_folder(robot, *, builtin: bool, end_link: str | None = None) -> str:
    """The folder name of ``robot`` under ``--out``: its name for a built-in, ``<slug>-<digest>`` for a URDF
    (the first 8 hex digits of the SHA-256 of the URDF file and the chosen end link)."""
    if builtin:
        return robot.name
    digest = hashlib.sha256(Path(robot.urdf_path).read_bytes())
    digest.update(b"\0" + str(end_link).encode())
    return f"{slug(robot.name)}-{digest.hexdigest()[:8]}"


def study_root(out: Path, folder: str) -> Path:
    """``out/folder``, resolved, after checking that it lies directly under ``out``.

    Raises:
        ValueError: If ``folder`` would leave ``out`` (it never does for :func:`robot_folder` names).
    """
    base = Path(out).resolve()
    root = (base / folder).resolve()
    if root.parent != base or folder in ("", ".", ".."):
        raise ValueError(f"study: output folder {folder!r} would leave --out {str(base)!r}")
    return root


def settings_of(cfg: StudyConfig, folder: str) -> dict:
    """The settings that determine a study's numbers (not its progress bar, workers or output toggles)."""
    return {
        "folder": folder,
        "cache_version": CACHE_VERSION,
        "models": list(cfg.models),
        "runs": cfg.runs,
        "quick": cfg.quick,
        "seed": cfg.seed,
        "input_noise": list(cfg.input_noise),
        "samples": cfg.samples,
        "joint_ranges": None if cfg.joint_ranges is None else [list(r) for r in cfg.joint_ranges],
        "end_link": cfg.end_link,
        "grid_override": {k: [repr(p) for p in v] for k, v in sorted(cfg.grid_override.items())},
    }


def _describe(settings: dict) -> str:
    keys = ("models", "runs", "quick", "seed", "input_noise", "samples", "joint_ranges", "end_link")
    return ", ".join(f"{k}={settings.get(k)!r}" for k in keys)


def claim(root: Path, settings: dict, *, overwrite: bool = False) -> None:
    """Make ``root`` the folder of ``settings``: create it and write ``settings.json``.

    A folder of the same settings is kept as it is (a resumed run reuses its cache). A folder of other
    settings, or a non-empty folder without ``settings.json``, raises :class:`SettingsConflict`, unless
    ``overwrite``: then the other settings' ``results.json``, ``report.md``, figures and TensorBoard files are
    removed first.

    Raises:
        SettingsConflict: As above.
        OSError: If the folder cannot be created or written.
    """
    path = root / SETTINGS_FILE
    if root.is_dir():
        try:
            previous = json.loads(path.read_text())
        except (OSError, ValueError):
            previous = None
        if previous == settings:
            return
        if previous is not None or any(root.iterdir()):
            if not overwrite:
                what = (f"results of other settings ({_describe(previous)})" if isinstance(previous, dict)
                        else "files that are not a study's (no settings.json)")
                raise SettingsConflict(
                    f"{root} holds {what}; these settings are ({_describe(settings)}). Use another --out, or "
                    "--overwrite to replace those results")
            for name in _OUTPUTS:
                target = root / name
                if target.is_dir() and not target.is_symlink():
                    shutil.rmtree(target)
                elif target.exists() or target.is_symlink():
                    target.unlink()
    root.mkdir(parents=True, exist_ok=True)
    write_json(path, settings)


def writable_dir(path, option: str = "--out") -> Path:
    """Create the directory ``path`` if needed and check that files can be written in it.

    Args:
        path: The directory.
        option: The command-line option that named it, for the message.

    Returns:
        ``Path(path)``.

    Raises:
        ValueError: If ``path`` is an existing file, cannot be created, or is not writable.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{option}: {str(p)!r} exists and is not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
        # A real write, not os.access: it also holds for root, read-only mounts and full disks.
        with tempfile.TemporaryFile(dir=p):
            pass
    except OSError as exc:
        raise ValueError(f"{option}: cannot write to {str(p)!r}: {exc.strerror or exc}") from None
    return p
