"""k nearest neighbours of 50,000 configurations with the LSH index, checked against brute force.

Builds an :class:`~torchplan.knn.LSHIndex` over random 7-DOF configurations (a Panda's joint
box, weighted per joint), asks for the 15 nearest neighbours of every milestone and of a few
fresh queries, and reports recall@15 and the time of each step next to exact brute force.

    python examples/01_knn.py            # 50,000 points
    python examples/01_knn.py --fast     # 5,000 points (what the test runs)
"""

from __future__ import annotations

import argparse
import time

import torch

from torchplan.knn import LSHConfig, LSHIndex, knn_brute, knn_quality


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fast", action="store_true", help="5,000 points instead of 50,000")
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args(argv)
    n = 5_000 if args.fast else 50_000
    gen = torch.Generator().manual_seed(0)
    lower = torch.tensor([-2.9, -1.8, -2.9, -3.1, -2.9, -0.1, -2.9])
    upper = torch.tensor([2.9, 1.8, 2.9, -0.1, 2.9, 3.8, 2.9])
    q = (lower + (upper - lower) * torch.rand(n, 7, generator=gen)).to(args.device)
    weights = torch.tensor([1.0, 1.0, 0.8, 0.8, 0.5, 0.5, 0.3], device=args.device)

    t0 = time.perf_counter()
    index = LSHIndex(q, LSHConfig(seed=0), weights=weights)
    t1 = time.perf_counter()
    res = index.all_knn(15)  # KNNResult(dists (n, 15), idx (n, 15)), the point itself excluded
    t2 = time.perf_counter()
    exact = knn_brute(q, 15, weights=weights)
    t3 = time.perf_counter()
    quality = knn_quality(res, exact)

    queries = (lower + (upper - lower) * torch.rand(100, 7, generator=gen)).to(args.device)
    near = index.query(queries, 15)  # through the cuckoo lookups: not indexed points
    ext = knn_quality(near, knn_brute(q, 15, queries, weights=weights))

    print(f"{index}")
    print(f"build {t1 - t0:.3f} s, all-kNN {t2 - t1:.3f} s, brute force {t3 - t2:.3f} s")
    print(f"recall@15 {quality.recall:.4f} (all-kNN), {ext.recall:.4f} (100 new queries)")
    print(f"r_max / r0_max {quality.rmax_ratio:.4f}, r_min / r0_max {quality.rmin_ratio:.4f}")
    return {"recall": quality.recall, "query_recall": ext.recall}


if __name__ == "__main__":
    main()
