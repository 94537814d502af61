"""Exact k nearest neighbours by brute force, with a proof of exactness for every row.

Candidates are ranked in the matrix-product form of one product per chunk of queries, then
measured exactly (differences). The rank uses a lower bound of each squared distance rather than
the product itself: the product's rounding error is at most ``γ (|x|^2 + 2 |q| |x|)`` with
``γ = (D + 4) eps`` (centred data: see ``_frame``), so ``[-2q, 1, -4γ|q|] . [x, (1 - 2γ)|x|^2,
|x|]`` is below ``|x - q|^2 - |q|^2`` for every point even as computed. A row is then exact
where the largest bound among its candidates is at least its k-th exact distance: every point
left out is at least that far. Rows without that proof (ties beyond the candidates, data with
a wide dynamic range) are measured against every point by differences.
"""

from __future__ import annotations

import torch

from torchplan.knn._select import smallest_k

__all__ = ["exact_sq_distances", "exact_topk"]

_MARGIN = 8  # candidates beyond k, measured exactly


def exact_sq_distances(q: torch.Tensor, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Squared distances (Q, C) from queries ``q`` (Q, D) to ``x[idx]``, by differences; inf
    where ``idx`` is -1."""
    cand = x[idx.clamp(min=0)]
    d2 = (cand - q[:, None, :]).square_().sum(-1)
    return d2.masked_fill_(idx < 0, float("inf"))


def exact_topk(
    x: torch.Tensor,
    q: torch.Tensor,
    k: int,
    self_ids: torch.Tensor | None = None,
    *,
    chunk_bytes: int = 1 << 28,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The k nearest points of ``x`` (N, D) to each query of ``q`` (Q, D), query ``i`` not
    counting point ``self_ids[i]``: (Q, k) squared distances ascending and their ids.

    ``k`` must not exceed the points available (N, or N - 1 with ``self_ids``). One host sync
    (the rows that need the full measure).
    """
    n, dim = x.shape
    nq = q.shape[0]
    dev = x.device
    extra = 0 if self_ids is None else 1
    take = min(k + _MARGIN + extra, n)
    eps = torch.finfo(x.dtype).eps
    gamma = (dim + 4) * eps
    pad = (-n) % 512  # columns of bound inf, so that smallest_k can group the columns
    x_sq = x.square().sum(1, keepdim=True)
    xa = torch.cat([x, x_sq * (1 - 2 * gamma), x_sq.sqrt()], 1)
    xa = torch.cat([xa, xa.new_zeros(pad, dim + 2)])
    xa[n:, dim] = float("inf")
    xa_t = xa.T.contiguous()  # (D + 2, N + pad)
    elt = x.element_size()
    rows = max(1, min(chunk_bytes // ((n + pad) * elt), chunk_bytes // (take * (dim + 2) * elt)))
    rows = min(rows, max(nq, 1))
    block = x.new_empty(rows, n + pad)
    out_d = x.new_empty(nq, k)
    out_i = torch.empty(nq, k, dtype=torch.int64, device=dev)
    proven = torch.ones(nq, dtype=torch.bool, device=dev)
    inf = float("inf")
    for s in range(0, nq, rows):
        qs = q[s : s + rows]
        r = qs.shape[0]
        q_sq = qs.square().sum(1, keepdim=True)
        qa = torch.cat([qs * -2.0, torch.ones_like(q_sq), q_sq.sqrt() * (-4 * gamma)], 1)
        lb = torch.mm(qa, xa_t, out=block[:r])
        own = None
        if self_ids is not None:
            own = self_ids[s : s + rows]
            lb[torch.arange(r, device=dev), own] = inf
        bound, cand = smallest_k(lb, take, sorted=False)
        bad = cand >= n if own is None else (cand >= n) | (cand == own[:, None])
        d2 = exact_sq_distances(qs, x, cand.masked_fill_(bad, -1))
        best, pos = torch.topk(d2, k, dim=1, largest=False, sorted=True)
        out_d[s : s + r] = best
        out_i[s : s + r] = torch.where(torch.isinf(best), -1, cand.gather(1, pos))
        if take < n:  # points were left out: their bound must reach the k-th distance
            kth = best[:, -1:]
            need = kth - q_sq + 4 * eps * (kth + q_sq)
            proven[s : s + r] = (bound.amax(1, keepdim=True) >= need)[:, 0]
    redo = torch.nonzero(~proven).squeeze(1)  # the host sync
    if redo.numel():
        d2, idx = _measure_all(x, q[redo], k, None if self_ids is None else self_ids[redo])
        out_d[redo], out_i[redo] = d2, idx
    return out_d, out_i


def _measure_all(
    x: torch.Tensor, q: torch.Tensor, k: int, self_ids: torch.Tensor | None, chunk: int = 1 << 26
) -> tuple[torch.Tensor, torch.Tensor]:
    """``exact_topk`` by differences to every point: (Q, k) squared distances and ids."""
    n, dim = x.shape
    rows = max(1, chunk // (n * dim * x.element_size()))
    out_d, out_i = [], []
    for s in range(0, q.shape[0], rows):
        d2 = (x[None, :, :] - q[s : s + rows, None, :]).square_().sum(-1)
        if self_ids is not None:
            d2[torch.arange(d2.shape[0], device=x.device), self_ids[s : s + rows]] = float("inf")
        best, idx = torch.topk(d2, k, dim=1, largest=False, sorted=True)
        out_d.append(best)
        out_i.append(torch.where(torch.isinf(best), -1, idx))
    return torch.cat(out_d), torch.cat(out_i)
