"""Benchmark: torchik's K-means against scikit-learn's, side by side in the same run.

Issue #12's target: K-means with Q = 1000 on 200,000 samples at least as fast as scikit-learn's. Cases:

* ``ur5-200k-q1000`` (the target): UR5 end-effector positions (3-D, ``scripts/_bench_data.py``, the data of
  ``scripts/bench_scale.py``), N = 200,000, Q = 1000;
* ``ur5-1m-q1000``: the same data at N = 1,000,000;
* ``ur5-200k-q50``: few centres (one group of centres: the bounds prune least);
* ``uniform7-200k-q1000``: uniform samples in [0, 1]^7, where distance bounds prune least.

Implementations: ``torchik`` (the compiled bounded assignment, numba), ``torchik-blas`` (``TORCHIK_NUMBA=0``:
every score through NumPy's BLAS), scikit-learn's ``KMeans`` with ``algorithm="lloyd"`` (its default) and
``"elkan"`` (its own bounds-based variant). Each (case, implementation) runs in a fresh subprocess: the data,
one warm-up fit on part of it (numba loads its compiled kernels from the on-disk cache, or compiles them on the
very first run), then one timed fit; ``--repeats`` rounds run every implementation once each, interleaved,
and the best round of each counts. The data and torchik's initial centres are made
once per case and passed as .npy files; scikit-learn's subprocesses import neither torch nor torchik. All run exactly ``--iters`` iterations (``tol=0``)
on the machine's threads. scikit-learn is given torchik's initial centres (``init=`` that array,
``n_init=1``), so it does not pay for choosing them while torchik's time includes its first assignment. The
final centres are compared with scikit-learn Lloyd's.

Usage:
    PYTHONPATH=. python scripts/bench_kmeans.py [--out benchmarks/bench_kmeans.json]

Absolute times depend on the machine and its load; the ratios are what to compare.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CASES = {
    "ur5-200k-q1000": ("ur5", 200_000, 1000),
    "ur5-1m-q1000": ("ur5", 1_000_000, 1000),
    "ur5-200k-q50": ("ur5", 200_000, 50),
    "uniform7-200k-q1000": ("uniform7", 200_000, 1000),
}
IMPLEMENTATIONS = ("torchik", "torchik-blas", "sklearn-lloyd", "sklearn-elkan")


def data(kind: str, n: int):
    import torch

    if kind == "ur5":
        sys.path.insert(0, str(Path(__file__).parent))
        from _bench_data import ur5_data

        return ur5_data(n, seed=1)[0]
    g = torch.Generator().manual_seed(0)
    return torch.rand(n, 7, generator=g, dtype=torch.float64)


def run_cell(data_path: str, init_path: str, impl: str, iters: int) -> dict:
    # scikit-learn's cells import neither torch nor torchik: no other thread pool shares the process.
    import numpy as np

    xn, init = np.load(data_path), np.load(init_path)
    n, q = xn.shape[0], init.shape[0]
    if impl.startswith("torchik"):
        import torch

        from torchik.quantizers import KMeans

        x = torch.from_numpy(xn)

        def fit(xs):
            km = KMeans(q, max_iter=iters, tol=0.0, seed=0).fit(xs)
            return km.prototypes.numpy(), int(km.n_iter_)
    else:
        from sklearn.cluster import KMeans as SkKMeans

        x = xn

        def fit(xs):
            start = init if xs.shape[0] == n else xs[:q]
            sk = SkKMeans(q, init=start, n_init=1, max_iter=iters, tol=0.0, algorithm=impl.split("-")[1]).fit(xs)
            return sk.cluster_centers_, int(sk.n_iter_)

    fit(x[: max(q * 8, min(n, (1 << 22) // q + 1000))])  # warm-up: above the size where the compiled path starts
    t0 = time.perf_counter()
    centres, n_iter = fit(x)
    seconds = time.perf_counter() - t0
    if impl.startswith("torchik"):
        assert np.array_equal(KMeans(q, seed=0).start(x).prototypes.numpy(), init)
    out = {"seconds": seconds, "n_iter": n_iter}
    if impl == "torchik":
        from torchik.quantizers import _kmeans_kernels

        out["compiled"] = bool(_kmeans_kernels.ENABLED)
    np.save(os.environ["BENCH_KMEANS_CENTRES"], centres)
    return out


def compare(cases: list[str], iters: int = 10, repeats: int = 3) -> dict[str, dict]:
    """Run every implementation on every case (each in a fresh subprocess); print and return the table's rows."""
    import numpy as np

    from torchik.quantizers import KMeans

    rows: dict[str, dict] = {}
    tmp = Path(tempfile.mkdtemp())
    print(f"{'case':<22} " + " ".join(f"{impl:>14}" for impl in IMPLEMENTATIONS) + "   lloyd / torchik   centres differ")
    for case in cases:
        rows[case] = {}
        centres = {}
        kind, n, q = CASES[case]
        x = data(kind, n)
        np.save(tmp / "x.npy", x.numpy())
        np.save(tmp / "init.npy", KMeans(q, seed=0).start(x).prototypes.numpy())
        # Rounds: every implementation once per round, each in a fresh process, so that a slow spell of the
        # shared machine hits both sides; the best round of each counts.
        for _ in range(repeats):
            for impl in IMPLEMENTATIONS:
                path = tmp / f"centres_{impl}.npy"
                env = {**os.environ, "BENCH_KMEANS_CENTRES": str(path), "PYTHONWARNINGS": "ignore"}
                if impl == "torchik-blas":
                    env["TORCHIK_NUMBA"] = "0"
                cmd = [sys.executable, __file__, "--cell", str(tmp / "x.npy"), str(tmp / "init.npy"), impl,
                       "--iters", str(iters)]
                res = subprocess.run(cmd, capture_output=True, text=True, env=env)
                if res.returncode != 0:
                    rows[case].setdefault(impl, {"error": res.stderr.strip().splitlines()[-1:]})
                    continue
                cell = json.loads(res.stdout.strip().splitlines()[-1])
                seconds = cell.pop("seconds")
                done = rows[case].setdefault(impl, {**cell, "times_s": []})
                if "error" not in done:
                    done["times_s"].append(seconds)
                    done["best_s"] = min(done["times_s"])
                centres[impl] = np.load(path)
        r = rows[case]
        ok = all("best_s" in r[i] for i in ("torchik", "sklearn-lloyd"))
        r["speedup_vs_sklearn_lloyd"] = r["sklearn-lloyd"]["best_s"] / r["torchik"]["best_s"] if ok else None
        r["speedup_vs_sklearn_elkan"] = (r["sklearn-elkan"]["best_s"] / r["torchik"]["best_s"]
                                         if ok and "best_s" in r["sklearn-elkan"] else None)
        diff = float(np.abs(centres["torchik"] - centres["sklearn-lloyd"]).max()) if ok else None
        r["max_centre_difference_vs_sklearn_lloyd"] = diff
        cells = " ".join(f"{r[i]['best_s']:>13.3f}s" if "best_s" in r[i] else f"{'failed':>14}" for i in IMPLEMENTATIONS)
        ratio = f"x{r['speedup_vs_sklearn_lloyd']:.2f}" if ok else "-"
        print(f"{case:<22} {cells}   {ratio:>15}   {diff if diff is not None else '-'}", flush=True)
    shutil.rmtree(tmp)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    parser.add_argument("--iters", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default="results/bench_kmeans.json")
    parser.add_argument("--cell", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.cell:
        print(json.dumps(run_cell(*args.cell, args.iters)))
        return 0

    import sklearn
    import torch

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = compare(args.cases, args.iters, args.repeats)
    record = {"cases": {c: {"data": CASES[c][0], "n": CASES[c][1], "q": CASES[c][2]} for c in args.cases},
              "iterations": args.iters, "repeats": args.repeats, "threads": torch.get_num_threads(),
              "cpu_count": os.cpu_count(), "sklearn": sklearn.__version__, "torch": torch.__version__,
              "results": rows, "command": " ".join(sys.argv)}
    out.write_text(json.dumps(record, indent=1))
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
