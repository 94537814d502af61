"""``torchplan bench knn``: LSH kNN against brute force, cKDTree, pykdtree, faiss and hnswlib.

Every method sees the same points (seeded; ``--data``: uniform in the unit cube, 40 Gaussian
clusters of scales spread 15x, anisotropic with axes scaled 1:100, or a low-dimensional manifold)
and the same number of threads, in one process; recall@k is measured against ``knn_brute``.
Times are the median of ``--repeat`` runs (interleaved across methods; methods slower than 20 s
run once); each row also gives its ratio to the reference methods present (median, and the worst
of the rounds). ``cold_s`` is the first call in a fresh process and ``peak_mb`` that process's
peak memory (``--memory``). Sections:

- ``main``: build + all-kNN time and recall at (n, d) = (200k, 7) and (50k, 14) by default;
- ``scaling``: LSH time and peak memory from 100k to 1M points (d = 7);
- ``paper``: the paper's Fig. 4 — common-neighbour histograms for L = 5 ... 160 tables (d = 6,
  n = 50k), and the number of tables multi-probe needs for the same quality;
- ``cuckoo``: building and probing 10M keys, next to ``torch.searchsorted`` on sorted keys;
- ``--plot`` draws Fig. 4 and Fig. 5 (time against n for every method).

The machine (CPU model, vector extensions, load average) is recorded with every result.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import time
from pathlib import Path
from typing import Any

import torch

from torchplan._report import (
    format_table,
    machine_info,
    new_figure,
    peak_gpu_mb,
    progress,
    reset_peak_gpu,
    run_isolated,
    sync,
    write_json,
)

K = 15
DATA = ("uniform", "clustered", "anisotropic", "manifold")
REFS = ("ckdtree", "pykdtree", "faiss")  # the methods every row is compared with


def uniform_points(n: int, dim: int, seed: int = 0, device: str = "cpu") -> torch.Tensor:
    """n points uniform in [0, 1)^dim, the same for every method."""
    gen = torch.Generator().manual_seed(seed * 1_000_003 + n * 31 + dim)
    return torch.rand(n, dim, generator=gen).to(device)


def make_points(data: str, n: int, dim: int, seed: int = 0, device: str = "cpu") -> torch.Tensor:
    """n points in dim dimensions of the kind ``data`` (one of ``DATA``), seeded.

    - uniform: the unit cube;
    - clustered: 40 Gaussian clusters, centres uniform in the unit cube, standard deviations
      log-spaced from 0.004 to 0.06 (15x), points drawn among them at random;
    - anisotropic: the unit cube with axis j scaled by 100 ** (-j / (dim - 1)) (1:100);
    - manifold: a random smooth map of the unit cube of dimension 3 (4 from dim 10 up) into
      dim dimensions: the coordinates and sines of random combinations of them, rotated.
    """
    if data == "uniform":
        return uniform_points(n, dim, seed, device)
    gen = torch.Generator().manual_seed(seed * 1_000_003 + n * 31 + dim + 7 * DATA.index(data))
    if data == "clustered":
        centres = torch.rand(40, dim, generator=gen)
        scales = 0.004 * 15.0 ** torch.linspace(0, 1, 40)
        which = torch.randint(0, 40, (n,), generator=gen)
        x = centres[which] + scales[which, None] * torch.randn(n, dim, generator=gen)
    elif data == "anisotropic":
        axes = 100.0 ** (-torch.arange(dim) / max(1, dim - 1))
        x = torch.rand(n, dim, generator=gen) * axes
    elif data == "manifold":
        m = min(dim, 3 if dim < 10 else 4)
        u = torch.rand(n, m, generator=gen)
        mix = torch.randn(m, max(0, dim - m), generator=gen) * 2.0
        feats = torch.cat([u, 0.3 * torch.sin(torch.pi * (u @ mix))], 1)
        rot = torch.linalg.qr(torch.randn(dim, dim, generator=gen))[0]
        x = feats @ rot.T
    else:
        raise ValueError(f"unknown data {data!r}; expected one of {DATA}")
    return x.to(torch.float32).to(device)


def have(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def cpu_flags() -> list[str]:
    """The vector extensions of this CPU that torch reports (AVX2, AVX-512, bfloat16, AMX)."""
    try:
        caps = torch.cpu.get_capabilities()
    except (AttributeError, RuntimeError):
        return []
    return sorted(k for k, v in caps.items() if v and k.startswith(("avx", "amx", "fma", "f16")))


def machine() -> dict[str, Any]:
    info = machine_info()
    info["cpu_flags"] = cpu_flags()
    info["aten_cpu_capability_env"] = os.environ.get("ATEN_CPU_CAPABILITY")
    return info


# ---------------------------------------------------------------------------- methods


_TUNED: dict[tuple[int, int], Any] = {}  # (n, d) -> LSHConfig.auto result, tuned once
_TUNING_S: dict[tuple[int, int], float] = {}


def _lsh_config(name: str, points: torch.Tensor):
    from torchplan.knn import LSHConfig
    from torchplan.knn._defaults import default_num_hashes

    n, dim = points.shape
    if name == "lsh":
        return LSHConfig(k_hint=K)
    if name == "lsh-f32":  # float32 ranking only: the path of CPUs without bfloat16 units
        return LSHConfig(k_hint=K, bf16_scan=False)
    if name == "lsh-1w":  # one bucket width everywhere (no density classes)
        return LSHConfig(k_hint=K, density_classes=False)
    if name == "lsh-paper":
        return LSHConfig.paper(20, default_num_hashes(dim), k_hint=K)
    if name == "lsh-auto":
        if (n, dim) not in _TUNED:
            t0 = time.perf_counter()
            _TUNED[(n, dim)] = LSHConfig.auto(points, K, 0.95, time_budget=60.0)
            _TUNING_S[(n, dim)] = time.perf_counter() - t0
        return _TUNED[(n, dim)]
    raise ValueError(name)


def _timed(build, query) -> dict[str, Any]:
    t0 = time.perf_counter()
    index = build()
    t1 = time.perf_counter()
    idx = query(index)
    t2 = time.perf_counter()
    return {"build_s": t1 - t0, "query_s": t2 - t1, "idx": idx}


def run_method(name: str, points: torch.Tensor, threads: int) -> dict[str, Any]:
    """Build (where there is an index) and all-kNN query; returns times, (N, K) ids and the
    peak GPU memory (None on a CPU)."""
    reset_peak_gpu(points.device)
    out = _run_method(name, points, threads)
    out["peak_gpu_mb"] = peak_gpu_mb(points.device)
    return out


def _run_method(name: str, points: torch.Tensor, threads: int) -> dict[str, Any]:
    device = str(points.device)
    n, dim = points.shape
    if name.startswith("lsh"):
        from torchplan.knn import LSHIndex

        cfg = _lsh_config(name, points)
        sync(device)

        def query(index):
            res = index.all_knn(K)
            sync(device)
            return res.idx.cpu()

        out = _timed(lambda: (LSHIndex(points, cfg), sync(device))[0], query)
        if name == "lsh-auto":
            out["config"] = repr(cfg)
            out["tuning_s"] = _TUNING_S.get((n, dim))
        return out
    if name == "brute":
        from torchplan.knn import knn_brute

        sync(device)
        return _timed(lambda: None, lambda _: knn_brute(points, K).idx.cpu())
    x = points.cpu().numpy()
    if name == "ckdtree":
        from scipy.spatial import cKDTree

        return _timed(
            lambda: cKDTree(x), lambda t: _drop_self(t.query(x, K + 1, workers=threads)[1])
        )
    if name == "pykdtree":
        os.environ["OMP_NUM_THREADS"] = str(threads)
        from pykdtree.kdtree import KDTree

        return _timed(lambda: KDTree(x), lambda t: _drop_self(t.query(x, k=K + 1)[1]))
    if name == "faiss":
        import faiss

        faiss.omp_set_num_threads(threads)

        def flat():
            index = faiss.IndexFlatL2(dim)
            index.add(x)
            return index

        return _timed(flat, lambda index: _drop_self(index.search(x, K + 1)[1]))
    if name == "hnswlib":
        import hnswlib

        def graph():
            g = hnswlib.Index(space="l2", dim=dim)
            g.init_index(max_elements=n, ef_construction=200, M=16, random_seed=0)
            g.set_num_threads(threads)
            g.add_items(x)
            g.set_ef(64)
            return g

        return _timed(graph, lambda g: _drop_self(g.knn_query(x, k=K + 1)[0]))
    raise ValueError(f"unknown method {name!r}")


def _drop_self(idx) -> torch.Tensor:
    """(N, K + 1) neighbour lists that may hold the point itself -> (N, K) without it."""
    idx = torch.as_tensor(idx).long()
    own = torch.arange(idx.shape[0])[:, None]
    is_self = idx == own
    is_self[:, -1] |= ~is_self.any(1)  # rows missing themselves drop their last entry
    return idx[~is_self].view(idx.shape[0], K)


def isolated_method(
    name: str, n: int, dim: int, threads: int, device: str = "cpu", data: str = "uniform"
) -> dict:
    """One method in its own process: its first (cold) call's times, for its peak memory."""
    torch.set_num_threads(threads)
    points = make_points(data, n, dim, device=device)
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

_MODULE = {"faiss": "faiss", "hnswlib": "hnswlib", "ckdtree": "scipy", "pykdtree": "pykdtree"}
_REPEAT_UNDER_S = 20.0  # methods faster than this (first run) are timed ``repeat`` times


def section_main(cases, methods, threads, device, memory, log, repeat=1, cold=False) -> list[dict]:
    """Every method on every case ``(data, n, d)``: median times, recall, ratios to the
    references, and (``memory`` or ``cold``) a fresh process's first call and peak memory."""
    rows = []
    for data, n, dim in cases:
        points = make_points(data, n, dim, device=device)
        present = [m for m in methods if m not in _MODULE or have(_MODULE[m])]
        runs = _interleaved_runs(points, present, threads, repeat, log, f"{data} n={n} d={dim}")
        case_rows = [_summary(data, n, dim, name, runs[name]) for name in present]
        _add_recall(case_rows, points, runs)
        if memory or cold:
            for row in case_rows:  # (the tuned LSH runs the same engine: no second tuning)
                if row["method"] != "lsh-auto":
                    iso = run_isolated(
                        "torchplan.bench.knn:isolated_method",
                        {"name": row["method"], "n": n, "dim": dim, "threads": threads,
                         "device": device, "data": data},
                    )  # fmt: skip
                    row["cold_s"] = iso["build_s"] + iso["query_s"]
                    row["peak_mb"] = iso["peak_rss_mb"]
        _add_ratios(case_rows, runs)
        rows += case_rows
    return rows


def _interleaved_runs(points, methods, threads, repeat, log, desc) -> dict[str, list[dict]]:
    """Per method, its runs: rounds interleave the methods, so drifting machine load hits them
    alike; methods slower than ``_REPEAT_UNDER_S`` run once."""
    runs: dict[str, list[dict]] = {}
    for round_ in range(repeat):
        todo = [m for m in methods if round_ == 0 or _total(runs[m][0]) < _REPEAT_UNDER_S]
        label = desc + (f" round {round_ + 1}/{repeat}" if repeat > 1 else "")
        for name in progress(todo, desc=label):
            out = run_method(name, points, threads)
            runs.setdefault(name, []).append(out)
            log(f"  {desc} {name}: {_total(out):.3f} s")
    return runs


def _summary(data: str, n: int, dim: int, name: str, runs: list[dict]) -> dict:
    out = _median_run(runs)
    row = {
        "data": data, "n": n, "d": dim, "method": name, "build_s": out["build_s"],
        "query_s": out["query_s"], "total_s": _total(out), "runs": len(runs),
        "all_total_s": [_total(r) for r in runs],
    }  # fmt: skip
    row.update({key: out[key] for key in ("config", "tuning_s") if key in out})
    peaks = [r["peak_gpu_mb"] for r in runs if r.get("peak_gpu_mb") is not None]
    row["peak_gpu_mb"] = max(peaks) if peaks else None
    return row


def _add_recall(rows: list[dict], points: torch.Tensor, runs: dict[str, list[dict]]) -> None:
    from torchplan.knn import knn_brute

    points = points.double()  # float32 rounding would blur the near ties of dense data
    exact = knn_brute(points, K)
    for row in rows:
        row["recall"] = _recall(_median_run(runs[row["method"]])["idx"], points, exact)


def _add_ratios(rows: list[dict], runs: dict[str, list[dict]]) -> None:
    """``x_REF``: the median time over REF's (and brute force's); ``x_REF_worst``: the largest
    ratio of one round's time to REF's in the same round."""
    for ref in ("brute", *REFS):
        if ref not in runs:
            continue
        ref_total = [_total(r) for r in runs[ref]]
        base = _total(_median_run(runs[ref]))
        for row in rows:
            own = [_total(r) for r in runs[row["method"]]]
            row[f"x_{ref}"] = row["total_s"] / base
            if ref != "brute":
                pairs = list(zip(own, ref_total))
                row[f"x_{ref}_worst"] = max(a / b for a, b in pairs)


def _total(run: dict) -> float:
    return run["build_s"] + run["query_s"]


def _median_run(runs: list[dict]) -> dict:
    """The run with the median total time (the lower middle one for an even count)."""
    return sorted(runs, key=_total)[(len(runs) - 1) // 2]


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

METHODS = ["lsh", "lsh-auto", "lsh-paper", "brute", "ckdtree", "pykdtree", "faiss", "hnswlib"]
_EXTRA_METHODS = ["lsh-f32", "lsh-1w"]


def _parse_sizes(text: str, parser: argparse.ArgumentParser) -> list[tuple[int, int]]:
    """'200000x7,50000x14' -> [(200000, 7), (50000, 14)]."""
    sizes = []
    for part in text.split(","):
        n, sep, d = part.strip().lower().partition("x")
        if not (sep and n.isdecimal() and d.isdecimal() and int(n) > 1 and int(d) > 0):
            parser.error(f"--sizes: expected NxD pairs like 50000x14, got {part.strip()!r}")
        sizes.append((int(n), int(d)))
    return sizes


def _parse_list(text: str, allowed, option: str, parser: argparse.ArgumentParser) -> list[str]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    bad = [t for t in items if t not in allowed]
    if bad or not items:
        parser.error(f"{option}: expected a comma-separated subset of {', '.join(allowed)}, "
                     f"got {text!r}")  # fmt: skip
    return items


def _parser(prog: str) -> argparse.ArgumentParser:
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
    parser.add_argument(
        "--data", default="uniform", help=f"main section's data, comma-separated: {', '.join(DATA)}"
    )
    parser.add_argument(
        "--methods",
        default=None,
        help="main section's methods, comma-separated, of: "
        + ", ".join(METHODS + _EXTRA_METHODS)
        + " (default: all but lsh-f32; --quick: also not lsh-auto)",
    )
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument(
        "--memory",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="first call and peak memory per method in a fresh process (default: not --quick)",
    )
    parser.add_argument("--plot", action="store_true", help="write Fig. 4 and Fig. 5 PNGs")
    parser.add_argument("--out", default="bench_out", help="folder for JSON and plots")
    parser.add_argument("--quiet", action="store_true")
    return parser


def _run_sections(args, parser, sections, memory, repeat, log) -> dict[str, Any]:
    q = args.quick
    results: dict[str, Any] = {"machine": machine(), "k": K, "load_before": os.getloadavg()}
    if "main" in sections:
        sizes = [(20_000, 7), (5_000, 14)] if q else [(200_000, 7), (50_000, 14)]
        if args.sizes:
            sizes = _parse_sizes(args.sizes, parser)
        data = _parse_list(args.data, DATA, "--data", parser)
        methods = [m for m in METHODS if m != "lsh-auto"] if q else METHODS
        if args.methods:
            methods = _parse_list(args.methods, METHODS + _EXTRA_METHODS, "--methods", parser)
        cases = [(kind, n, d) for kind in data for n, d in sizes]
        results["main"] = section_main(
            cases, methods, args.threads, args.device, memory, log, repeat, cold=memory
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
    results["load_after"] = os.getloadavg()
    return results


def _main_columns(rows: list[dict], memory: bool) -> list[str]:
    cols = ["data", "n", "d", "method", "runs", "build_s", "query_s", "total_s"]
    cols += ["cold_s"] if memory else []
    cols += ["recall", "x_brute"]
    for ref in REFS:
        if any(f"x_{ref}" in r for r in rows):
            cols += [f"x_{ref}", f"x_{ref}_worst"]
    return cols + (["peak_mb"] if memory else [])


def _print_results(results: dict[str, Any], memory: bool) -> None:
    m = results["machine"]
    print(f"\n{m['cpu_model']} ({m['cpu_capability']}; {' '.join(m['cpu_flags'])}), "
          f"{m['torch_threads']} threads; load average before "
          f"{results['load_before'][0]:.2f}, after {results['load_after'][0]:.2f}")  # fmt: skip
    if "main" in results:
        print(f"build + all-kNN, k = {K} (recall against knn_brute; x_REF: time over REF's)")
        print(format_table(results["main"], _main_columns(results["main"], memory)))
    if "scaling" in results:
        print(f"\nscaling (d = 7): time ratio {results['scaling_ratio']:.2f}")
        cols = ["n", "d", "method", "runs", "build_s", "query_s", "total_s"]
        print(format_table(results["scaling"], cols + (["peak_mb"] if memory else [])))
    if "paper" in results:
        p = results["paper"]
        print(f"\npaper Fig. 4 (n = {p['n']}, d = {p['d']}): points sharing >= 14 of 15")
        keys = ("tables", "recall", "frac_14_of_15", "rmax_ratio", "rmin_ratio")
        print(format_table([{k: r[k] for k in keys} for r in p["paper"]]))
        print("multi-probe:")
        keys = ("tables", "recall", "frac_14_of_15")
        print(format_table([{k: r[k] for k in keys} for r in p["multiprobe"]]))
        print(json.dumps(p["summary"]))
    if "cuckoo" in results:
        print("\ncuckoo table vs torch.searchsorted")
        cols = ["keys", "kind", "load", "rounds", "build_s", "lookup_s", "exact", "sort_s",
                "searchsorted_s"]  # fmt: skip
        print(format_table(results["cuckoo"], cols))
    if "fig5" in results:
        print("\nFig. 5: time vs n")
        print(format_table(results["fig5"]))


def main(argv: list[str] | None = None, prog: str = "torchplan bench knn") -> int:
    parser = _parser(prog)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))  # pykdtree's OpenMP
    memory = (not args.quick) if args.memory is None else args.memory
    repeat = (1 if args.quick else 3) if args.repeat is None else args.repeat
    if repeat < 1:
        parser.error(f"--repeat: expected >= 1, got {repeat}")
    sections = {s.strip() for s in args.sections.split(",") if s.strip()}
    if args.plot:
        sections |= {"paper", "fig5"}
    main_only = {"--sizes": args.sizes, "--methods": args.methods}
    main_only["--data"] = None if args.data == "uniform" else args.data
    for option, value in main_only.items():
        if value and "main" not in sections:
            parser.error(f"{option}: picks the main section's cases; add main to --sections")
    log = (lambda *_: None) if args.quiet else print
    results = _run_sections(args, parser, sections, memory, repeat, log)
    _print_results(results, memory)
    out_dir = Path(args.out)
    path = write_json(out_dir / ("knn_quick.json" if args.quick else "knn.json"), results)
    print(f"\nwrote {path}")
    if args.plot:
        for p in plot(results, out_dir):
            print(f"wrote {p}")
    return 0
