"""Benchmark: fit time and prediction throughput of the six local models, with peers measured in one run.

At the study's sizes (planar 2R: N = 1210 training samples, m = 2, n = 2; PUMA 560: N = 640, m = 3, n = 6;
the real data sets from ``torchik.data`` when available, synthetic ones of the same shapes otherwise):

* K-means fit, torchik against scikit-learn (same data, same Q, ``init="random"``, ``n_init=1``, same
  ``max_iter`` and ``tol``; note that scikit-learn's ``tol`` bounds the centre shift, torchik's the relative
  change of the distortion, and both stop when no label changes);
* online SOM updates per second, torchik against MiniSom: same data (the SOM models' standardized
  ``[x, theta]``, d = m + n), same grid (10x10 and 11x11), same number of online updates (epochs x N per
  map), ``sigma0 = max(P1, P2) / 2``, ``eta0 = 0.5``, seed 0. torchik runs R = 1 map and R = 10 maps as one
  batched tensor (how the study trains its 10 repeated runs, ``fit_ensemble``), its updates per second
  counting all R maps. MiniSom's decay is its own ``asymptotic_decay`` (``eta0 / (1 + 2 t / T)``), not the
  study's exponential decay to ``eta_f``; an update costs the same either way. Both timings include building
  and initializing the map;
* fit time and queries per second of RBFN, LMN, LWR, LLM, KSOM and CP in float32 and float64.

Every job runs once per round and keeps its best time (warm-up round first), so a burst of load elsewhere on
a shared machine does not favour either side. Prints a table and the ratios against the targets; writes JSON.
Nothing is asserted.

    python scripts/bench_models.py [--out results/bench_models.json] [--repeats 5] [--quantizers-only]
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings

import torch

TARGETS = {
    "kmeans_vs_sklearn": 1.0,
    "som_vs_minisom": 5.0,
    "rbfn_q100_f32_qps": 2e6,
    "lmn_q100_f32_qps": 2e6,
    "lwr_640_qps": 1e5,
}
SOM_GRIDS = ((10, 10), (11, 11))
SOM_MAPS = (1, 10)  # R = 10: the study's repeated runs of a grid cell, trained as one batched map


def datasets() -> dict[str, tuple[torch.Tensor, torch.Tensor, str]]:
    """Training sets of the study's sizes: 60 % of the planar (2016) and PUMA (1066) grids."""
    out = {}
    for name, n_train, m, n in (("planar2r", 1210, 2, 2), ("puma560", 640, 3, 6)):
        try:
            from torchik.data import make_dataset

            data = make_dataset(name)
            perm = torch.randperm(data.x.shape[0], generator=torch.Generator().manual_seed(0))[:n_train]
            out[name] = (data.x[perm].contiguous(), data.theta[perm].contiguous(), "real")
        except Exception as err:  # noqa: BLE001 - any failure of the data module falls back to synthetic data
            warnings.warn(f"{name}: real data set unavailable ({err}); using synthetic data", stacklevel=2)
            g = torch.Generator().manual_seed(0)
            x = torch.rand(n_train, m, generator=g, dtype=torch.float64)
            out[name] = (x, torch.sin(x @ torch.randn(m, n, generator=g, dtype=torch.float64)), "synthetic")
    return out


def model_specs(robot: str):
    """(label, factory) of every model at the study's selected sizes for this robot."""
    from torchik.models.lmn import LMN
    from torchik.models.lwr import LWR
    from torchik.models.rbfn import RBFN

    specs = []
    if robot == "planar2r":
        specs += [("RBFN Q=25", lambda: RBFN(25, seed=0)), ("LMN Q=23", lambda: LMN(23, seed=0))]
    specs += [("RBFN Q=100", lambda: RBFN(100, seed=0)), ("LMN Q=100", lambda: LMN(100, seed=0)), ("LWR", lambda: LWR())]
    grids = {"planar2r": ((11, 11), (11, 11), (11, 11), 16), "puma560": ((8, 8), (16, 16), (11, 11), 4)}
    llm_grid, cp_grid, ksom_grid, k = grids[robot]
    for label, module, cls, args in (
        (f"LLM {llm_grid[0]}x{llm_grid[1]}", "torchik.models.llm", "LLM", (llm_grid,)),
        (f"KSOM {ksom_grid[0]}x{ksom_grid[1]} K={k}", "torchik.models.ksom", "KSOM", (ksom_grid, k)),
        (f"CP {cp_grid[0]}x{cp_grid[1]}", "torchik.models.cp", "CP", (cp_grid,)),
    ):
        try:
            model_cls = getattr(__import__(module, fromlist=[cls]), cls)
        except ImportError:
            specs.append((label, None))
            continue
        specs.append((label, lambda model_cls=model_cls, args=args: model_cls(*args, seed=0)))
    return specs


def best_times(jobs: dict, repeats: int) -> dict:
    best = dict.fromkeys(jobs, float("inf"))
    for round_ in range(repeats + 1):
        for key, job in jobs.items():
            t0 = time.perf_counter()
            job()
            if round_:  # round 0 is the warm-up
                best[key] = min(best[key], time.perf_counter() - t0)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join("results", "bench_models.json"))
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--queries", type=int, default=200_000)
    parser.add_argument("--som-epochs", type=int, default=2)
    parser.add_argument("--quantizers-only", action="store_true", help="skip the six models' fit and query timings")
    args = parser.parse_args()
    warnings.simplefilter("ignore", RuntimeWarning)  # tiny-cell notices are not what is measured here
    from sklearn.cluster import KMeans as SkKMeans

    from torchik.quantizers.kmeans import KMeans

    try:
        from torchik.quantizers import SOM, SOMSchedule
    except ImportError:
        SOM = None
    try:
        from minisom import MiniSom
    except ImportError:
        MiniSom = None

    data = datasets()
    report = {"torch": torch.__version__, "threads": torch.get_num_threads(), "rows": []}
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, best of {args.repeats} rounds")

    # ---- K-means against scikit-learn, and the online SOM against MiniSom
    jobs, meta = {}, {}
    for robot, (x, theta, kind) in data.items():
        xn = x.numpy()
        for q in (25, 100):
            jobs[("kmeans", robot, q, "torchik")] = lambda x=x, q=q: KMeans(q, max_iter=100, tol=1e-4, seed=0).fit(x)
            jobs[("kmeans", robot, q, "sklearn")] = lambda xn=xn, q=q: SkKMeans(
                q, init="random", n_init=1, max_iter=100, tol=1e-4, random_state=0
            ).fit(xn)
        # The SOM models' input: standardized [x, theta], d = m + n.
        z = torch.cat([x, theta], dim=-1)
        sd = z.std(0)
        z = ((z - z.mean(0)) / torch.where(sd > 0, sd, torch.ones_like(sd))).contiguous()  # a constant column stays 0
        zn = z.numpy()
        updates = args.som_epochs * z.shape[0]
        meta[robot] = (z.shape[0], z.shape[1], updates, str(z.dtype)[6:], kind)
        for grid in SOM_GRIDS:
            if SOM is not None:
                for r in SOM_MAPS:
                    zr = z if r == 1 else z.expand(r, -1, -1).contiguous()
                    jobs[("som", robot, grid, f"torchik R={r}")] = lambda zr=zr, grid=grid: SOM(
                        grid, schedule=SOMSchedule(epochs=args.som_epochs), seed=0
                    ).fit(zr)
            if MiniSom is not None:
                jobs[("som", robot, grid, "minisom")] = lambda zn=zn, grid=grid, updates=updates: MiniSom(
                    *grid, zn.shape[1], sigma=max(grid) / 2, learning_rate=0.5, random_seed=0
                ).train_random(zn, updates)
    best = best_times(jobs, args.repeats)
    print(f"\n{'quantizer':<34}{'torchik s':>12}{'peer s':>12}{'ratio':>9}")
    for robot in data:
        for q in (25, 100):
            t, p = best[("kmeans", robot, q, "torchik")], best[("kmeans", robot, q, "sklearn")]
            print(f"{'K-means ' + robot + ' Q=' + str(q):<34}{t:>12.5f}{p:>12.5f}{p / t:>8.2f}x")
            report["rows"].append({"what": "kmeans_fit", "robot": robot, "Q": q, "torchik_s": t, "sklearn_s": p,
                                   "speedup": p / t, "target": TARGETS["kmeans_vs_sklearn"]})
    print(f"\n{'online SOM, updates/s (all maps)':<34}{'grid':<6}{'d':>3}{'N':>6}{'updates':>8}"
          f"{'MiniSom':>11}{'torchik R=1':>13}{'ratio':>7}{'torchik R=10':>14}{'ratio':>7}")
    for robot in data:
        n, d, updates, dtype, kind = meta[robot]
        for grid in SOM_GRIDS:
            key_p = ("som", robot, grid, "minisom")
            keys_t = {r: ("som", robot, grid, f"torchik R={r}") for r in SOM_MAPS}
            label = f"{robot} {grid[0]}x{grid[1]}"
            glabel = f"{grid[0]}x{grid[1]}"
            if key_p not in best or any(k not in best for k in keys_t.values()):
                print(f"{label:<34}  not available (torchik SOM: {SOM is not None}, MiniSom: {MiniSom is not None})")
                report["rows"].append({"what": "som_online_updates_per_s", "robot": robot, "grid": list(grid),
                                       "status": "not available"})
                continue
            ups_p = updates / best[key_p]
            ups_t = {r: r * updates / best[k] for r, k in keys_t.items()}
            cells = "".join(f"{ups_t[r]:>{13 if r == 1 else 14},.0f}{ups_t[r] / ups_p:>6.1f}x" for r in SOM_MAPS)
            print(f"{robot:<34}{glabel:<6}{d:>3}{n:>6}{updates:>8}{ups_p:>11,.0f}{cells}")
            for r in SOM_MAPS:
                report["rows"].append({
                    "what": "som_online_updates_per_s", "robot": robot, "data": kind, "grid": list(grid), "d": d, "N": n,
                    "epochs": args.som_epochs, "updates_per_map": updates, "maps": r, "dtype": dtype,
                    "torchik": ups_t[r], "minisom": ups_p, "speedup": ups_t[r] / ups_p,
                    "target": TARGETS["som_vs_minisom"],
                })

    # ---- the six models: fit time and queries per second
    print(f"\n{'model':<28}{'robot':<10}{'dtype':<9}{'fit s':>10}{'queries/s':>12}")
    for robot, (x, theta, kind) in data.items():
        for label, factory in model_specs(robot) if not args.quantizers_only else ():
            if factory is None:
                print(f"{label:<28}{robot:<10}not available")
                report["rows"].append({"what": "model", "model": label, "robot": robot, "status": "not available"})
                continue
            for dtype in (torch.float32, torch.float64):
                xd, td = x.to(dtype), theta.to(dtype)
                n_q = args.queries // 2 if label == "LWR" else args.queries
                lo, hi = xd.amin(0), xd.amax(0)
                queries = lo + (hi - lo) * torch.rand(n_q, xd.shape[1], generator=torch.Generator().manual_seed(1), dtype=dtype)
                fitted = factory().fit(xd, td)

                def predict(fitted=fitted, queries=queries):
                    with torch.no_grad():
                        fitted(queries)

                t0 = time.perf_counter()
                factory().fit(xd, td)
                # Slow fits (the SOM models' sequential epochs) are timed once; their spread is small.
                fit_repeats = 1 if time.perf_counter() - t0 > 1.0 else max(1, min(args.repeats, 3))
                t = best_times({"fit": lambda: factory().fit(xd, td), "predict": predict}, fit_repeats)
                qps = n_q / t["predict"]
                print(f"{label:<28}{robot:<10}{str(dtype)[6:]:<9}{t['fit']:>10.4f}{qps:>12.3g}")
                report["rows"].append({"what": "model", "model": label, "robot": robot, "data": kind,
                                       "dtype": str(dtype)[6:], "N": x.shape[0], "fit_s": t["fit"], "queries_per_s": qps})

    # ---- targets
    print("\ntargets:")

    def qps(model, robot, dtype):
        rows = [r for r in report["rows"] if r.get("model") == model and r["robot"] == robot and r.get("dtype") == dtype]
        return rows[0]["queries_per_s"] if rows else float("nan")

    checks = [
        ("RBFN Q=100 float32 (PUMA)", qps("RBFN Q=100", "puma560", "float32"), TARGETS["rbfn_q100_f32_qps"]),
        ("LMN Q=100 float32 (PUMA)", qps("LMN Q=100", "puma560", "float32"), TARGETS["lmn_q100_f32_qps"]),
        ("LWR N=640 float32 (PUMA)", qps("LWR", "puma560", "float32"), TARGETS["lwr_640_qps"]),
        ("LWR N=640 float64 (PUMA)", qps("LWR", "puma560", "float64"), TARGETS["lwr_640_qps"]),
    ]
    for name, value, target in checks if not args.quantizers_only else ():
        print(f"  {name:<30} {value:>10.3g} q/s  target {target:.3g}  ({value / target:.2f}x)")
    for row in report["rows"]:
        if "speedup" in row:
            tag = f"Q={row['Q']}" if "Q" in row else f"{row['grid'][0]}x{row['grid'][1]} R={row['maps']}"
            print(f"  {row['what']:<24} {row['robot']:<9} {tag:<11} {row['speedup']:.2f}x  target {row['target']}x")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(report, fh, indent=2)
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
