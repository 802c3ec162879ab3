"""Benchmark: test accuracy of the GP and MLP baselines against the six local models, three robots.

On ``split(make_dataset(robot), seed=0)`` (training split for fitting, validation split for the baselines'
selection, test split for the figures) for planar2r, puma560 and hp6:

* the six local models with the study's selected hyper-parameters (``configs/<robot>/<model>.yaml``);
* a quick widening of the two kernel models: RBFN with Q = 100 and 8x the study's width rule
  ``γ = d_max / √(2Q)``, and LMN with global fitting, Q = 100 and 2x that width;
* ``GP()`` and ``MLP()`` with their defaults, given the validation split.

Test MS is the mean over joints of the per-joint test MSE (rad²). The reference figures are those of the
accuracy issue (#11), measured there on the same split; the targets are GP within 1.5x and MLP within 2x
of them. Fit times are wall-clock seconds on this machine, under whatever load it carries (other work
shares its two cores): compare ratios, not absolute times. Prints a table, writes JSON.

    python scripts/bench_accuracy.py [--robots planar2r,puma560,hp6] [--out results/bench_accuracy.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import torch
import yaml

from torchik.data import make_dataset, split
from torchik.metrics import joint_mse, selection_metric
from torchik.models import CP, GP, KSOM, LLM, LMN, LWR, MLP, RBFN
from torchik.models.rbfn import default_width
from torchik.robots import load_robot

ROBOTS = ("planar2r", "puma560", "hp6")
LOCAL = {"rbfn": RBFN, "lmn": LMN, "llm": LLM, "ksom": KSOM, "lwr": LWR, "cp": CP}
# Issue #11's table (test MS, rad²) and its targets (ratio ours / reference at most this).
REFERENCE = {
    "GP": ({"planar2r": 5.7e-5, "puma560": 3.2e-5, "hp6": 1.5e-5}, 1.5),
    "MLP": ({"planar2r": 3.6e-5, "puma560": 1.2e-6, "hp6": 1.8e-6}, 2.0),
    "RBFN Q=100, 8x width": ({"planar2r": 1.8e-4, "puma560": 4.0e-5, "hp6": 2.4e-5}, None),
    "LMN global Q=100, 2x width": ({"planar2r": 2.9e-4, "puma560": 6.9e-5, "hp6": 4.5e-5}, None),
}
CONFIGS = Path(__file__).resolve().parent.parent / "configs"


def protocol_model(robot: str, key: str) -> torch.nn.Module:
    """The local model with the study's selected hyper-parameters, from its shipped config."""
    config = yaml.safe_load((CONFIGS / robot / f"{key}.yaml").read_text())
    return LOCAL[key](**config["model"]["model"]["init_args"])


def study_width(train_x: torch.Tensor, q: int) -> float:
    """The study's width rule for Q K-means centres on the training inputs (``RBFN``'s default)."""
    probe = RBFN(q, seed=0).fit(train_x, train_x[:, :1])
    return float(default_width(probe.centers_, probe.kmeans.distortion_))


def measure(model, train, val, test, *, with_val: bool) -> dict:
    start = time.perf_counter()
    if with_val:
        model.fit(train.x, train.theta, val=(val.x, val.theta))
    else:
        model.fit(train.x, train.theta)
    seconds = time.perf_counter() - start
    with torch.no_grad():
        per_joint = joint_mse(model(test.x), test.theta)
    return {"test_ms": float(selection_metric(per_joint)), "test_joint_mse": per_joint.tolist(),
            "fit_seconds": seconds}


def run_robot(robot: str) -> list[dict]:
    train, val, test = split(make_dataset(load_robot(robot)), seed=0)
    rows = []
    for key, cls in LOCAL.items():
        model = protocol_model(robot, key)
        rows.append({"model": cls.__name__, "variant": "protocol", **measure(model, train, val, test, with_val=False)})
    width = study_width(train.x, 100)
    widened = (
        ("RBFN Q=100, 8x width", RBFN(100, width=8 * width, seed=0)),
        ("LMN global Q=100, 2x width", LMN(100, width=2 * width, fitting="global", seed=0)),
    )
    for name, model in widened:
        rows.append({"model": name, "variant": "widened", **measure(model, train, val, test, with_val=False)})
    for cls in (GP, MLP):
        rows.append({"model": cls.__name__, "variant": "baseline", **measure(cls(), train, val, test, with_val=True)})
    for row in rows:
        row["robot"] = robot
        ref, target = REFERENCE.get(row["model"], ({}, None))
        row["reference_ms"] = ref.get(robot)
        row["ratio"] = row["test_ms"] / row["reference_ms"] if row["reference_ms"] else None
        row["target_ratio"] = target
        _print_row(row)
    return rows


def _print_row(r: dict) -> None:
    ref = f"{r['reference_ms']:.2e}" if r["reference_ms"] else "-"
    ratio = f"{r['ratio']:.2f}" if r["ratio"] is not None else "-"
    target = f"<={r['target_ratio']}" if r["target_ratio"] else "-"
    print(f"{r['robot']:9} {r['model']:28} {r['variant']:9} {r['test_ms']:9.2e} {ref:>9} {ratio:>6} {target:>6} "
          f"{r['fit_seconds']:7.2f}", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--robots", default=",".join(ROBOTS))
    parser.add_argument("--out", default="results/bench_accuracy.json")
    args = parser.parse_args()
    rows = []
    print(f"{'robot':9} {'model':28} {'variant':9} {'test MS':>9} {'issue':>9} {'ratio':>6} {'target':>6} {'fit s':>7}")
    for robot in args.robots.split(","):
        rows.extend(run_robot(robot))
    for robot in dict.fromkeys(r["robot"] for r in rows):
        local = [r for r in rows if r["robot"] == robot and r["variant"] != "baseline"]
        best = min(local, key=lambda r: r["test_ms"])
        mlp = next(r for r in rows if r["robot"] == robot and r["model"] == "MLP")
        print(f"{robot}: best local model {best['model']} ({best['variant']}) is {best['test_ms'] / mlp['test_ms']:.1f}x the MLP")
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    payload = {"torch": torch.__version__, "threads": torch.get_num_threads(),
               "load_average": os.getloadavg(), "rows": rows}
    Path(args.out).write_text(json.dumps(payload, indent=2))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
