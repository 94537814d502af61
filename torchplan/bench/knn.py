"""``torchplan bench knn``: LSH kNN against brute force, cKDTree, faiss and hnswlib.

Every method sees the same points (uniform in the unit cube, seeded) and the same number of
threads, in one process; recall@k is measured against ``knn_brute``. Times are the median of
``--repeat`` runs (interleaved across methods; methods slower than 20 s run once). Peak memory
comes from a fresh process per method (``--memory``). Sections:

- ``main``: build + all-kNN time and recall at (n, d) = (200k, 7) and (50k, 14);
- ``scaling``: LSH time and peak memory from 100k to 1M points (d = 7);
- ``paper``: the paper's Fig. 4 — common-neighbour histograms for L = 5 ... 160 tables (d = 6,
  n = 50k), and the number of tables multi-probe needs for the same quality;
- ``cuckoo``: building and probing 10M keys, next to ``torch.searchsorted`` on sorted keys;
- ``--plot`` draws Fig. 4 and Fig. 5 (time against n for every method).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time
from pathlib import Path
from typing import Any

import torch

from torchplan._report import (
    format_table,
    machine_info,
    new_figure,
    progress,
    run_isolated,
    sync,
    write_json,
)

K = 15


def uniform_points(n: int, dim: int, seed: int = 0, device: str = "cpu") -> torch.Tensor:
    """n points uniform in [0, 1)^dim, the same for every method."""
    gen = torch.Generator().manual_seed(seed * 1_000_003 + n * 31 + dim)
    return torch.rand(n, dim, generator=gen).to(device)


def have(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


# ---------------------------------------------------------------------------- methods


_TUNED: dict[tuple[int, int], Any] = {}  # (n, d) -> LSHConfig.auto result, tuned once


def _lsh_config(name: str, points: torch.Tensor):
    from torchplan.knn import LSHConfig
    from torchplan.knn._defaults import default_num_hashes

    n, dim = points.shape
    if name == "lsh":
        return LSHConfig(k_hint=K)
    if name == "lsh-paper":
        return LSHConfig.paper(20, default_num_hashes(dim), k_hint=K)
    if name == "lsh-auto":
        if (n, dim) not in _TUNED:
            t0 = time.perf_counter()
            _TUNED[(n, dim)] = LSHConfig.auto(points, K, 0.95, time_budget=60.0)
            _TUNING_S[(n, dim)] = time.perf_counter() - t0
        return _TUNED[(n, dim)]
    raise ValueError(name)


_TUNING_S: dict[tuple[int, int], float] = {}


def run_method(name: str, points: torch.Tensor, threads: int) -> dict[str, Any]:
    """Build (where there is an index) and all-kNN query; returns times and (N, K) ids."""
    device = str(points.device)
    n, dim = points.shape
    if name.startswith("lsh"):
        from torchplan.knn import LSHIndex

        cfg = _lsh_config(name, points)
        sync(device)
        t0 = time.perf_counter()
        index = LSHIndex(points, cfg)
        sync(device)
        t1 = time.perf_counter()
        res = index.all_knn(K)
        sync(device)
        t2 = time.perf_counter()
        out = {"build_s": t1 - t0, "query_s": t2 - t1, "idx": res.idx.cpu()}
        if name == "lsh-auto":
            out["config"] = repr(cfg)
            out["tuning_s"] = _TUNING_S.get((n, dim))
        return out
    if name == "brute":
        from torchplan.knn import knn_brute

        sync(device)
        t0 = time.perf_counter()
        res = knn_brute(points, K)
        sync(device)
        return {"build_s": 0.0, "query_s": time.perf_counter() - t0, "idx": res.idx.cpu()}
    x = points.cpu().numpy()
    if name == "ckdtree":
        from scipy.spatial import cKDTree

        t0 = time.perf_counter()
        tree = cKDTree(x)
        t1 = time.perf_counter()
        _, idx = tree.query(x, K + 1, workers=threads)
        t2 = time.perf_counter()
        return {"build_s": t1 - t0, "query_s": t2 - t1, "idx": _drop_self(idx)}
    if name == "faiss":
        import faiss

        faiss.omp_set_num_threads(threads)
        t0 = time.perf_counter()
        flat = faiss.IndexFlatL2(dim)
        flat.add(x)
        t1 = time.perf_counter()
        _, idx = flat.search(x, K + 1)
        t2 = time.perf_counter()
        return {"build_s": t1 - t0, "query_s": t2 - t1, "idx": _drop_self(idx)}
    if name == "hnswlib":
        import hnswlib

        t0 = time.perf_counter()
        graph = hnswlib.Index(space="l2", dim=dim)
        graph.init_index(max_elements=n, ef_construction=200, M=16, random_seed=0)
        graph.set_num_threads(threads)
        graph.add_items(x)
        graph.set_ef(64)
        t1 = time.perf_counter()
        idx, _ = graph.knn_query(x, k=K + 1)
        t2 = time.perf_counter()
        return {"build_s": t1 - t0, "query_s": t2 - t1, "idx": _drop_self(idx)}
    raise ValueError(f"unknown method {name!r}")


def _drop_self(idx) -> torch.Tensor:
    """(N, K + 1) neighbour lists that may hold the point itself -> (N, K) without it."""
    idx = torch.as_tensor(idx).long()
    own = torch.arange(idx.shape[0])[:, None]
    is_self = idx == own
    is_self[:, -1] |= ~is_self.any(1)  # rows missing themselves drop their last entry
    return idx[~is_self].view(idx.shape[0], K)


def isolated_method(name: str, n: int, dim: int, threads: int, device: str = "cpu") -> dict:
    """One method in its own process (for its peak memory); times only."""
    torch.set_num_threads(threads)
    points = uniform_points(n, dim, device=device)
    out = run_method(name, points, threads)
    return {"build_s": out["build_s"], "query_s": out["query_s"]}


def _recall(idx: torch.Tensor, points: torch.Tensor, exact) -> float:
    from torchplan.knn import KNNResult, knn_quality

    idx = idx.to(points.device)
    d = (points[idx.clamp(min=0)] - points[:, None]).square().sum(-1).sqrt()
    d = torch.where(idx >= 0, d, torch.inf)
    d, order = torch.sort(d, 1)
    return knn_quality(KNNResult(d, idx.gather(1, order)), exact).recall


# ---------------------------------------------------------------------------- sections


def section_main(sizes, methods, threads, device, memory, log, repeat=1) -> list[dict]:
    from torchplan.knn import knn_brute

    rows = []
    for n, dim in sizes:
        points = uniform_points(n, dim, device=device)
        exact = None
        present = [
            m
            for m in methods
            if not (m in ("faiss", "hnswlib", "ckdtree") and not have(_MODULE[m]))
        ]
        runs: dict[str, list[dict]] = {}
        # Rounds interleave the methods, so drifting machine load hits them alike; methods
        # slower than _REPEAT_UNDER_S run once.
        for round_ in range(repeat):
            todo = [m for m in present if round_ == 0 or _total(runs[m][0]) < _REPEAT_UNDER_S]
            desc = f"main n={n} d={dim}" + (f" round {round_ + 1}/{repeat}" if repeat > 1 else "")
            for name in progress(todo, desc=desc):
                out = run_method(name, points, threads)
                if name == "brute" and exact is None:
                    exact = out
                runs.setdefault(name, []).append(out)
                log(f"  n={n} d={dim} {name}: {_total(out):.3f} s")
        for name in present:
            out = _median_run(runs[name])
            rows.append(
                {
                    "n": n,
                    "d": dim,
                    "method": name,
                    "build_s": out["build_s"],
                    "query_s": out["query_s"],
                    "total_s": _total(out),
                    "runs": len(runs[name]),
                    "all_total_s": [_total(r) for r in runs[name]],
                    "_idx": out["idx"],
                    **{key: out[key] for key in ("config", "tuning_s") if key in out},
                }
            )
        ref = knn_brute(points, K) if exact is None else None
        for row in rows:
            if row["n"] == n and row["d"] == dim and "_idx" in row:
                row["recall"] = _recall(row.pop("_idx"), points, ref or _as_result(exact, points))
        if memory:
            for row in rows:  # (the tuned LSH runs the same engine: no second tuning)
                if row["n"] == n and row["d"] == dim and row["method"] != "lsh-auto":
                    iso = run_isolated(
                        "torchplan.bench.knn:isolated_method",
                        {
                            "name": row["method"],
                            "n": n,
                            "dim": dim,
                            "threads": threads,
                            "device": device,
                        },
                    )
                    row["peak_mb"] = iso["peak_rss_mb"]
    for row in rows:
        brute = next(
            (
                r
                for r in rows
                if r["method"] == "brute" and r["n"] == row["n"] and r["d"] == row["d"]
            ),
            None,
        )
        if brute:
            row["x_brute"] = row["total_s"] / brute["total_s"]
    return rows


_MODULE = {"faiss": "faiss", "hnswlib": "hnswlib", "ckdtree": "scipy"}
_REPEAT_UNDER_S = 20.0  # methods faster than this (first run) are timed ``repeat`` times


def _total(run: dict) -> float:
    return run["build_s"] + run["query_s"]


def _median_run(runs: list[dict]) -> dict:
    """The run with the median total time (the lower middle one for an even count)."""
    return sorted(runs, key=_total)[(len(runs) - 1) // 2]


def _as_result(out, points):
    from torchplan.knn import KNNResult

    idx = out["idx"].to(points.device)
    d = (points[idx] - points[:, None]).square().sum(-1).sqrt()
    return KNNResult(d, idx)


def section_scaling(sizes, dim, threads, device, memory, log, repeat=1) -> list[dict]:
    rows = []
    runs: dict[int, list[dict]] = {n: [] for n in sizes}
    # rounds interleave the sizes, so drifting machine load hits every size alike
    for round_ in range(repeat):
        for n in progress(sizes, desc=f"scaling round {round_ + 1}/{repeat}"):
            points = uniform_points(n, dim, device=device)
            out = run_method("lsh", points, threads)
            runs[n].append({key: out[key] for key in ("build_s", "query_s")})
            del points, out
    for n in sizes:
        out = _median_run(runs[n])
        row = {
            "n": n,
            "d": dim,
            "method": "lsh",
            "build_s": out["build_s"],
            "query_s": out["query_s"],
            "total_s": _total(out),
            "runs": repeat,
            "all_total_s": [_total(r) for r in runs[n]],
        }
        if memory:
            iso = run_isolated(
                "torchplan.bench.knn:isolated_method",
                {"name": "lsh", "n": n, "dim": dim, "threads": threads, "device": device},
            )
            row["peak_mb"] = iso["peak_rss_mb"]
        log(f"  scaling n={n}: {row['total_s']:.3f} s")
        rows.append(row)
    return rows


def section_paper(n, dim, tables_paper, device, log) -> dict:
    """Fig. 4: common-neighbour histogram vs L for the paper's scheme; tables multi-probe needs."""
    from torchplan.knn import LSHConfig, LSHIndex, knn_brute, knn_quality

    points = uniform_points(n, dim, seed=1, device=device)
    exact = knn_brute(points, K)
    out: dict[str, Any] = {"n": n, "d": dim, "paper": [], "multiprobe": []}

    def sweep(cfg, counts, key):
        index = LSHIndex(points, cfg)
        for tables, res in enumerate(index.all_knn_by_tables(K), start=1):
            if tables in counts:
                q = knn_quality(res, exact)
                frac = float(q.histogram[K - 1 :].sum()) / n
                out[key].append(
                    {
                        "tables": tables,
                        "recall": q.recall,
                        "frac_14_of_15": frac,
                        "rmax_ratio": q.rmax_ratio,
                        "rmin_ratio": q.rmin_ratio,
                        "histogram": q.histogram.tolist(),
                    }
                )
                log(f"  {key} L={tables}: recall {q.recall:.4f}, >=14/15: {frac:.4f}")

    m = max(2, min(10, dim + 1))
    sweep(LSHConfig.paper(max(tables_paper), m, k_hint=K), set(tables_paper), "paper")
    # probes against tables alone: without the reverse lists (which paper mode leaves out)
    sweep(
        LSHConfig(num_tables=12, k_hint=K, reverse_neighbours=False), set(range(1, 13)),
        "multiprobe",
    )  # fmt: skip
    best_paper = max(out["paper"], key=lambda r: r["frac_14_of_15"])
    target = min(0.99, best_paper["frac_14_of_15"])
    paper_l = next(r["tables"] for r in out["paper"] if r["frac_14_of_15"] >= target)
    mp = next((r["tables"] for r in out["multiprobe"] if r["frac_14_of_15"] >= target), None)
    out["summary"] = {
        "target_frac": target,
        "paper_tables": paper_l,
        "multiprobe_tables": mp,
        "table_ratio": paper_l / mp if mp else None,
    }
    return out


def section_cuckoo(n, device, log) -> list[dict]:
    from torchplan.knn import CuckooTable

    rows = []
    gen = torch.Generator().manual_seed(5)
    for kind in ("random", "consecutive"):
        if kind == "random":
            keys = torch.randint(-(2**62), 2**62, (int(n * 1.01),), generator=gen)
            keys = torch.unique(keys)[:n]
        else:
            keys = torch.arange(n)
        keys = keys[torch.randperm(keys.numel(), generator=gen)].to(device)
        sync(device)
        t0 = time.perf_counter()
        table = CuckooTable.build(keys, load_factor=0.7, check_unique=False)
        sync(device)
        t1 = time.perf_counter()
        vals, found = table.lookup(keys)
        sync(device)
        t2 = time.perf_counter()
        exact = bool(found.all()) and bool(
            (vals == torch.arange(keys.numel(), device=device)).all()
        )
        srt, order = torch.sort(keys)
        sync(device)
        t3 = time.perf_counter()
        pos = torch.searchsorted(srt, keys)
        sync(device)
        t4 = time.perf_counter()
        exact_ss = bool((order[pos] == torch.arange(keys.numel(), device=device)).all())
        rows.append(
            {
                "keys": keys.numel(),
                "kind": kind,
                "load": table.load_factor,
                "rounds": table.rounds,
                "rebuilds": table.rebuilds,
                "build_s": t1 - t0,
                "lookup_s": t2 - t1,
                "build_Mkeys_s": keys.numel() / (t1 - t0) / 1e6,
                "lookup_Mkeys_s": keys.numel() / (t2 - t1) / 1e6,
                "exact": exact,
                "sort_s": t3 - t2,
                "searchsorted_s": t4 - t3,
                "searchsorted_Mkeys_s": keys.numel() / (t4 - t3) / 1e6,
                "searchsorted_exact": exact_ss,
            }
        )
        log(f"  cuckoo {kind}: build {t1 - t0:.2f} s, lookup {t2 - t1:.2f} s, exact={exact}")
    return rows


def section_fig5(sizes, dim, methods, threads, device, log) -> list[dict]:
    rows = []
    for n in progress(sizes, desc="fig5"):
        points = uniform_points(n, dim, seed=2, device=device)
        for name in methods:
            if name in _MODULE and not have(_MODULE[name]):
                continue
            out = run_method(name, points, threads)
            rows.append({"n": n, "method": name, "total_s": _total(out)})
            log(f"  fig5 n={n} {name}: {rows[-1]['total_s']:.3f} s")
    return rows


# ---------------------------------------------------------------------------- plots


def _fractions(histogram) -> list[float]:
    """Counts as fractions, zeros as NaN: a log axis shows them as gaps, not plunges."""
    h = torch.tensor(histogram, dtype=torch.float64)
    f = h / h.sum()
    return torch.where(f > 0, f, torch.nan).tolist()


def plot(results: dict, out_dir: Path) -> list[Path]:
    paths = []
    paper = results.get("paper")
    if paper:
        fig = new_figure(figsize=(6, 4))
        ax = fig.subplots()
        for row in paper["paper"]:
            ax.plot(
                range(len(row["histogram"])),
                _fractions(row["histogram"]),
                marker="o",
                ms=3,
                label=f"L = {row['tables']}",
            )
        mp = paper["summary"]["multiprobe_tables"]
        if mp:
            row = next(r for r in paper["multiprobe"] if r["tables"] == mp)
            ax.plot(
                range(len(row["histogram"])),
                _fractions(row["histogram"]),
                "k--",
                marker="s",
                ms=3,
                label=f"multi-probe, L = {mp}",
            )
        ax.set_yscale("log")
        ax.set_xlabel(f"neighbours shared with the exact {K}-NN")
        ax.set_ylabel("fraction of points")
        ax.set_title(f"Fig. 4: LSH quality vs tables (n = {paper['n']}, d = {paper['d']})")
        ax.legend(fontsize=7)
        fig.tight_layout()
        paths.append(out_dir / "knn_fig4.png")
        fig.savefig(paths[-1], dpi=120)
    fig5 = results.get("fig5")
    if fig5:
        fig = new_figure(figsize=(6, 4))
        ax = fig.subplots()
        for name in dict.fromkeys(r["method"] for r in fig5):
            rs = [r for r in fig5 if r["method"] == name]
            ax.plot([r["n"] for r in rs], [r["total_s"] for r in rs], marker="o", label=name)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("points n (d = 7)")
        ax.set_ylabel(f"build + all-{K}-NN time [s]")
        ax.set_title("Fig. 5: time vs n")
        ax.legend(fontsize=8)
        fig.tight_layout()
        paths.append(out_dir / "knn_fig5.png")
        fig.savefig(paths[-1], dpi=120)
    return paths


# ---------------------------------------------------------------------------- entry point

METHODS = ["lsh", "lsh-auto", "lsh-paper", "brute", "ckdtree", "faiss", "hnswlib"]


def _parse_sizes(text: str, parser: argparse.ArgumentParser) -> list[tuple[int, int]]:
    """'200000x7,50000x14' -> [(200000, 7), (50000, 14)]."""
    sizes = []
    for part in text.split(","):
        n, sep, d = part.strip().lower().partition("x")
        if not (sep and n.isdecimal() and d.isdecimal() and int(n) > 1 and int(d) > 0):
            parser.error(f"--sizes: expected NxD pairs like 50000x14, got {part.strip()!r}")
        sizes.append((int(n), int(d)))
    return sizes


def main(argv: list[str] | None = None, prog: str = "torchplan bench knn") -> int:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes, under a minute")
    parser.add_argument(
        "--sections",
        default="main,scaling,paper,cuckoo",
        help="comma-separated: main, scaling, paper, cuckoo, fig5",
    )
    parser.add_argument(
        "--repeat",
        type=int,
        default=None,
        help="timed runs per method in main and scaling, median reported (default 3; --quick: 1)",
    )
    parser.add_argument(
        "--sizes",
        default=None,
        help="main section's cases as NxD, comma-separated (default 200000x7,50000x14; "
        "--quick: 20000x7,5000x14)",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--memory",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="peak memory per method in a fresh process (default: not --quick)",
    )
    parser.add_argument("--plot", action="store_true", help="write Fig. 4 and Fig. 5 PNGs")
    parser.add_argument("--out", default="bench_out", help="folder for JSON and plots")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)

    torch.set_num_threads(args.threads)
    memory = (not args.quick) if args.memory is None else args.memory
    repeat = (1 if args.quick else 3) if args.repeat is None else args.repeat
    if repeat < 1:
        parser.error(f"--repeat: expected >= 1, got {repeat}")
    sections = {s.strip() for s in args.sections.split(",") if s.strip()}
    if args.plot:
        sections |= {"paper", "fig5"}
    if args.sizes and "main" not in sections:
        parser.error("--sizes: picks the main section's cases; add main to --sections")
    log = (lambda *_: None) if args.quiet else print
    results: dict[str, Any] = {"machine": machine_info(args.device), "k": K}
    q = args.quick
    if "main" in sections:
        sizes = [(20_000, 7), (5_000, 14)] if q else [(200_000, 7), (50_000, 14)]
        if args.sizes:
            sizes = _parse_sizes(args.sizes, parser)
        methods = [m for m in METHODS if m != "lsh-auto"] if q else METHODS
        results["main"] = section_main(
            sizes, methods, args.threads, args.device, memory, log, repeat
        )
    if "scaling" in sections:
        sizes = [10_000, 40_000] if q else [100_000, 1_000_000]
        results["scaling"] = section_scaling(
            sizes, 7, args.threads, args.device, memory, log, repeat
        )
        s = results["scaling"]
        results["scaling_ratio"] = s[-1]["total_s"] / s[0]["total_s"]
    if "paper" in sections:
        tables = [5, 10, 20, 40] if q else [5, 10, 20, 40, 80, 160]
        results["paper"] = section_paper(5_000 if q else 50_000, 6, tables, args.device, log)
    if "cuckoo" in sections:
        results["cuckoo"] = section_cuckoo(500_000 if q else 10_000_000, args.device, log)
    if "fig5" in sections:
        sizes = [5_000, 10_000, 20_000] if q else [10_000, 20_000, 50_000, 100_000, 200_000]
        methods = [m for m in METHODS if m != "lsh-paper"]
        results["fig5"] = section_fig5(sizes, 7, methods, args.threads, args.device, log)

    out_dir = Path(args.out)
    print()
    if "main" in results:
        print("build + all-kNN, k = 15, uniform points (recall against knn_brute)")
        cols = ["n", "d", "method", "runs", "build_s", "query_s", "total_s", "x_brute", "recall"]
        print(format_table(results["main"], cols + (["peak_mb"] if memory else [])))
    if "scaling" in results:
        print(f"\nscaling (d = 7): time ratio {results['scaling_ratio']:.2f}")
        cols = ["n", "d", "method", "runs", "build_s", "query_s", "total_s"]
        print(format_table(results["scaling"], cols + (["peak_mb"] if memory else [])))
    if "paper" in results:
        p = results["paper"]
        print(f"\npaper Fig. 4 (n = {p['n']}, d = {p['d']}): points sharing >= 14 of 15")
        print(
            format_table(
                [
                    {
                        k: r[k]
                        for k in ("tables", "recall", "frac_14_of_15", "rmax_ratio", "rmin_ratio")
                    }
                    for r in p["paper"]
                ]
            )
        )
        print("multi-probe:")
        print(
            format_table(
                [{k: r[k] for k in ("tables", "recall", "frac_14_of_15")} for r in p["multiprobe"]]
            )
        )
        print(json.dumps(p["summary"]))
    if "cuckoo" in results:
        print("\ncuckoo table vs torch.searchsorted")
        cols = [
            "keys",
            "kind",
            "load",
            "rounds",
            "build_s",
            "lookup_s",
            "exact",
            "sort_s",
            "searchsorted_s",
        ]
        print(format_table(results["cuckoo"], cols))
    if "fig5" in results:
        print("\nFig. 5: time vs n")
        print(format_table(results["fig5"]))
    path = write_json(out_dir / ("knn_quick.json" if q else "knn.json"), results)
    print(f"\nwrote {path}")
    if args.plot:
        for p in plot(results, out_dir):
            print(f"wrote {p}")
    return 0
