"""``CalibrationReport``: what a calibration identified and how well it fits, before and after."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch

from torchik._io import atomic_write

__all__ = ["CalibrationReport"]

_ARRAYS = ("values", "identifiability")


@dataclass
class CalibrationReport:
    """The numbers of one :func:`~torchik.calibration.calibrate` (or :func:`~torchik.calibration.update`).

    Attributes:
        robot: The robot's name.
        n_train, n_holdout: Samples fitted on and held out.
        full_pose: Whether orientations were measured (False: positions only).
        names, units, values: The identified corrections (metres, radians) in each joint's frame.
        identifiability: Per parameter, the length of its projection on the identifiable subspace (1: the data
            determines it alone; 0: it cannot be told apart from others and is left at minimum norm).
        n_identifiable: Dimension of the identifiable subspace.
        condition: Condition number of the data's Jacobian on that subspace.
        iterations, cost: Levenberg-Marquardt iterations and the cost after each.
        residual: The learned residual: ``model``, ``options``, ``reason``, validation scores.
        errors: ``"<train|holdout>/<nominal|geometric|calibrated>"`` -> (position errors [m], rotation errors
            [rad], NaN for positions-only data), one per sample.
        positions: Measured positions ``{"train": [N, 3], "holdout": [M, 3]}`` (for the figure).
        seconds: Wall time of the fit.
        warning: Why the result is implausible (the poses cannot come from the arm, or an update worsened the
            stored samples' fit), when it was kept with ``force=True``; else None.
    """

    robot: str
    n_train: int
    n_holdout: int
    full_pose: bool
    names: list
    units: list
    values: np.ndarray
    identifiability: np.ndarray
    n_identifiable: int
    condition: float
    iterations: int
    cost: list
    residual: dict
    errors: dict
    positions: dict
    seconds: float
    held_out_label: str = "held-out samples"
    warning: str | None = None
    extra: dict = field(default_factory=dict)

    # ------------------------------------------------------------------ numbers
    def stats(self, key: str) -> dict[str, float]:
        """Median, 95th percentile and maximum of the position error (m) and median rotation error (rad)."""
        pos, rot = self.errors[key]
        if len(pos) == 0:
            return {"n": 0}
        return {
            "n": int(len(pos)), "median": float(np.median(pos)), "p95": float(np.percentile(pos, 95)),
            "max": float(np.max(pos)), "rot_median": float(np.median(rot)) if self.full_pose else math.nan,
        }

    def summary(self) -> str:
        """A one-screen text summary: errors before and after, residual, the largest corrections."""
        lines = [
            f"calibration of {self.robot!r}: {self.n_train} samples fitted, {self.n_holdout} {self.held_out_label}; "
            f"{'poses' if self.full_pose else 'positions only'}",
            f"  {self.n_identifiable} of {len(self.names)} parameters identifiable (condition {self.condition:.3g}), "
            f"{self.iterations} LM iterations, {self.seconds:.1f} s",
            f"  residual: {self.residual.get('model') or 'none'} ({self.residual.get('reason', '')})",
            "  position error [mm]        median      p95      max   | rotation median [deg]",
        ]
        if self.warning is not None:
            lines.insert(1, f"  WARNING, kept with force=True: {self.warning}")
        for split in ("train", "holdout"):
            for name in ("nominal", "geometric", "calibrated"):
                s = self.stats(f"{split}/{name}")
                if s.get("n", 0) == 0:
                    continue
                rot = "" if math.isnan(s["rot_median"]) else f"{math.degrees(s['rot_median']):.4f}"
                lines.append(
                    f"  {split + ' ' + name:<24} {1e3 * s['median']:8.4f} {1e3 * s['p95']:8.4f} {1e3 * s['max']:8.4f}"
                    f"   | {rot}"
                )
        order = np.argsort(-np.abs(self.values * np.where(np.array(self.units) == "m", 1e3, 180 / math.pi)))[:6]
        lines.append("  largest corrections:")
        for i in order:
            unit, scale = ("mm", 1e3) if self.units[i] == "m" else ("deg", 180 / math.pi)
            lines.append(
                f"    {self.names[i]:<32} {scale * self.values[i]:+9.4f} {unit}  (identifiability "
                f"{self.identifiability[i]:.2f})"
            )
        return "\n".join(lines)

    def figure(self, path: str | Path | None = None):
        """Position error over the workspace (measured positions, coloured by error) before and after, and the
        error distributions; saved to ``path`` when given. Returns the matplotlib figure."""
        import matplotlib

        if path is not None:
            matplotlib.use("Agg", force=False)
        import matplotlib.pyplot as plt

        split = "holdout" if self.n_holdout else "train"
        xyz = self.positions[split]
        fig, axes = plt.subplots(1, 3, figsize=(14, 4.2))
        before, after = self.errors[f"{split}/nominal"][0] * 1e3, self.errors[f"{split}/calibrated"][0] * 1e3
        for ax, err, title in ((axes[0], before, "nominal URDF"), (axes[1], after, "calibrated")):
            sc = ax.scatter(xyz[:, 0], xyz[:, 1], c=err, s=6, cmap="viridis")
            ax.set_title(f"{title}: position error [mm] ({split})")
            ax.set_xlabel("x [m]")
            ax.set_ylabel("y [m]")
            ax.set_aspect("equal", adjustable="datalim")
            fig.colorbar(sc, ax=ax)
        for name in ("nominal", "geometric", "calibrated"):
            err = self.errors[f"{split}/{name}"][0] * 1e3
            axes[2].hist(np.log10(np.maximum(err, 1e-6)), bins=40, histtype="step", label=name)
        axes[2].set_xlabel("log10 position error [mm]")
        axes[2].set_title("error distribution")
        axes[2].legend()
        fig.tight_layout()
        if path is not None:
            fmt = Path(path).suffix.lstrip(".").lower() or None
            atomic_write(path, lambda f: fig.savefig(f, format=fmt, dpi=110), owner="CalibrationReport.figure")
        return fig

    # ------------------------------------------------------------------ files
    def to_dict(self) -> dict:
        """Plain types and tensors (``torch.load(weights_only=True)`` reads them)."""
        out = asdict(self)
        for key in _ARRAYS:
            out[key] = torch.as_tensor(np.asarray(getattr(self, key), dtype=np.float64))
        out["errors"] = {k: [torch.as_tensor(np.asarray(a, dtype=np.float64)) for a in v] for k, v in self.errors.items()}
        out["positions"] = {k: torch.as_tensor(np.asarray(v, dtype=np.float64)) for k, v in self.positions.items()}
        out["residual"] = _plain(self.residual)
        return out

    @classmethod
    def from_dict(cls, state: dict) -> "CalibrationReport":
        state = dict(state)
        for key in _ARRAYS:
            state[key] = state[key].numpy()
        state["errors"] = {k: tuple(a.numpy() for a in v) for k, v in state["errors"].items()}
        state["positions"] = {k: v.numpy() for k, v in state["positions"].items()}
        return cls(**state)


def _plain(value):
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, (np.floating, np.integer)):
        return value.item()
    return value
