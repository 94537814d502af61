"""Locality-sensitive hash families, the universal hash of Eq. 6, exact bucket codes, Morton keys.

One LSH table hashes a point ``x`` (D,) to an integer vector ``g(x)`` of G = M + Ms entries:

- M p-stable entries for the weighted l2 metric (Eq. 4-5): ``h_i = floor((a_i . x^ + b_i) / W)``
  with ``x^ = λ ⊙ x`` restricted to the Euclidean columns and ``b_i ~ U[0, W)``; the paper draws
  ``a_i ~ N(0, I)``, here a table's directions are orthogonal, of the Gaussian's mean squared
  length (:func:`orthogonal_directions`), which removes its bad draws;
- Ms sign entries per group of columns holding a unit vector (Eq. 7-8):
  ``h = [r . x >= 0]`` with ``r ~ N(0, I)`` on that group; P[h(x) = h(y)] = 1 - θ(x, y) / π.

Concatenating them is the composition of Sec. IV-D (translation + spherical joints). ``g`` is
reduced to one int64 key by the universal hash ``k = Σ r_i g_i`` (Eq. 6, ``r_i ∈ [0, 32768)``),
the key the cuckoo table stores. Because different ``g`` may share a key, every bucket also keeps
an exact code of ``g`` (mixed radix over the observed range, in one or more int64 words) so that
key collisions are filtered exactly.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

__all__ = ["CodeLayout", "TableHash", "cell_hilbert", "morton_keys", "universal_hash"]

_WORD_LIMIT = 1 << 62


@dataclass
class TableHash:
    """The hash functions of one table.

    Attributes:
        proj: (M, D) float, p-stable directions a_i, already multiplied by the metric weights λ and
            zero on the sign-hashed columns, so that ``f = (x @ proj.T + offset) / width``.
        offset: (M,) float, b_i ~ U[0, width).
        width: bucket width W (in weighted units).
        sign_proj: (Ms, D) float directions of the sign hashes (zero outside their group).
        coeffs: (M + Ms,) int64 universal-hash coefficients r_i in [0, 32768).
        low, high: (M,) float, whole cells: the range of ``f`` in which cells are W wide; None
            (the default) leaves every cell W wide. Beyond it, values are squashed (monotonic)
            into one more cell on each side (:meth:`squash`), so that outliers share cells of
            their own, far from the bulk, and the cells' range stays that of the bulk.
        soft: (M,) float, the squashing's scale in cells (how far beyond the range a value is
            halfway through its outer cell).
    """

    proj: torch.Tensor
    offset: torch.Tensor
    width: float
    sign_proj: torch.Tensor
    coeffs: torch.Tensor
    low: torch.Tensor | None = None
    high: torch.Tensor | None = None
    soft: torch.Tensor | None = None

    @classmethod
    def draw(
        cls,
        dim: int,
        num_hashes: int,
        width: float,
        weights: torch.Tensor | None,
        spherical: tuple[tuple[int, int], ...],
        sign_hashes: int,
        generator: torch.Generator,
        dtype: torch.dtype,
        orthogonal: bool = True,
    ) -> TableHash:
        """Draw one table's hash functions on the CPU from ``generator``: p-stable directions
        orthogonal (:func:`orthogonal_directions`) or, with ``orthogonal=False``, Gaussian."""
        euclid = torch.ones(dim, dtype=torch.float64)
        for lo, hi in spherical:
            euclid[lo:hi] = 0.0
        w = torch.ones(dim, dtype=torch.float64) if weights is None else weights.double().cpu()
        a = torch.zeros(num_hashes, dim, dtype=torch.float64)
        cols = euclid.nonzero().squeeze(1)
        if cols.numel():
            a[:, cols] = (
                orthogonal_directions(num_hashes, cols.numel(), generator)
                if orthogonal
                else torch.randn(num_hashes, cols.numel(), generator=generator, dtype=torch.float64)
            )
        proj = a * w
        offset = torch.rand(num_hashes, generator=generator, dtype=torch.float64) * width
        rows = []
        for lo, hi in spherical:
            r = torch.zeros(sign_hashes, dim, dtype=torch.float64)
            r[:, lo:hi] = torch.randn(
                sign_hashes, hi - lo, generator=generator, dtype=torch.float64
            )
            rows.append(r)
        sign_proj = torch.cat(rows) if rows else torch.zeros(0, dim, dtype=torch.float64)
        g = num_hashes + sign_proj.shape[0]
        coeffs = torch.randint(0, 32768, (g,), generator=generator, dtype=torch.int64)
        return cls(proj.to(dtype), offset.to(dtype), float(width), sign_proj.to(dtype), coeffs)

    @property
    def num_pstable(self) -> int:
        return self.proj.shape[0]

    def to(self, device: torch.device | str) -> TableHash:
        def move(t: torch.Tensor | None) -> torch.Tensor | None:
            return None if t is None else t.to(device)

        return TableHash(
            self.proj.to(device),
            self.offset.to(device),
            self.width,
            self.sign_proj.to(device),
            self.coeffs.to(device),
            move(self.low),
            move(self.high),
            move(self.soft),
        )

    def with_range(self, f: torch.Tensor, quantile: float = 1e-3) -> TableHash:
        """This hash with the cells' range fitted to the p-stable coordinates ``f`` (S, M) of a
        sample of the points: the ``quantile`` and ``1 - quantile`` quantiles, widened by half
        their distance and two cells, rounded out to whole cells. Every point of data without
        outliers falls inside, so its cells are the unbounded family's."""
        if f.shape[0] == 0 or f.shape[1] == 0:
            return self
        qs = torch.tensor([quantile, 1.0 - quantile], dtype=f.dtype, device=f.device)
        lo, hi = torch.quantile(f, qs, dim=0)
        soft = 0.5 * (hi - lo) + 2.0
        return TableHash(
            self.proj, self.offset, self.width, self.sign_proj, self.coeffs,
            torch.floor(lo - soft), torch.ceil(hi + soft), soft,
        )  # fmt: skip

    def project(self, x: torch.Tensor) -> torch.Tensor:
        """Continuous p-stable coordinates ``f = (a . x^ + b) / W``: (N, D) -> (N, M), squashed
        beyond the cells' range where the hash has one (:meth:`squash`)."""
        return self.squash(torch.addmm(self.offset, x, self.proj.T) / self.width)

    def squash(self, f: torch.Tensor) -> torch.Tensor:
        """``f`` (N, M) with the values beyond ``[low, high)`` mapped monotonically into the
        cells ``low - 1`` and ``high`` (each value's order kept, so windows in those cells
        stay spatially local; infinite values land on their outer edge)."""
        low, high, soft = self.low, self.high, self.soft
        if low is None or high is None or soft is None:
            return f
        over = (f - high).clamp_(min=0)
        under = (low - f).clamp_(min=0)
        f = torch.where(f >= high, high + 1 - soft / (over + soft), f)
        return torch.where(f < low, low - 1 + soft / (under + soft), f)

    def lsh(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``g(x)`` (N, G) int64 and the fractional positions ``f - floor(f)`` (N, M) in [0, 1)."""
        f = self.project(x)
        h = torch.floor(f)
        frac = f - h
        g = h.to(torch.int64)
        if self.sign_proj.shape[0]:
            s = (x @ self.sign_proj.T >= 0).to(torch.int64)
            g = torch.cat([g, s], dim=1)
        return g, frac


def orthogonal_directions(count: int, dim: int, generator: torch.Generator) -> torch.Tensor:
    """(count, dim) float64 directions of length √dim, mutually orthogonal in blocks of ``dim``
    rows, each block a uniformly random rotation's rows.

    A Gaussian row has the same direction distribution and mean squared length, so the family
    stays rotation invariant (collisions depend on distance only), but Gaussian rows of one
    table can be short or nearly parallel, and such a table misses neighbours whatever its
    probes; orthogonal rows of equal length remove those bad draws.
    """
    out = torch.empty(count, dim, dtype=torch.float64)
    for lo in range(0, count, dim):
        rows = min(dim, count - lo)
        q, r = torch.linalg.qr(torch.randn(dim, rows, generator=generator, dtype=torch.float64))
        q = q * torch.sign(torch.diagonal(r))  # Haar-uniform: fix the signs QR leaves open
        out[lo : lo + rows] = q.T * math.sqrt(dim)
    return out


def universal_hash(g: torch.Tensor, coeffs: torch.Tensor) -> torch.Tensor:
    """Eq. 6: ``k = Σ r_i g_i``, (..., G) int64 -> (...,) int64 (no overflow for |g_i| < 2**40)."""
    return (g * coeffs).sum(-1)


@dataclass
class CodeLayout:
    """Exact, order-preserving packing of ``g`` vectors into int64 words.

    Entry ``i`` is stored as ``g_i - low_i`` (in ``[0, radix_i)``) with stride ``stride_i`` in word
    ``word_i``; consecutive entries share a word while the product of radices stays below 2**62.
    Vectors outside the observed range have no code (no indexed point can match them).
    """

    low: torch.Tensor  # (G,) int64
    radix: torch.Tensor  # (G,) int64
    word: torch.Tensor  # (G,) int64
    stride: torch.Tensor  # (G,) int64
    num_words: int
    span: int  # distinct codes of the first word (the product of its radices)

    @classmethod
    def fit(cls, g: torch.Tensor) -> CodeLayout:
        """The layout for the range of ``g`` (N, G); one host sync to size the words."""
        low = g.amin(0)
        radix = g.amax(0) - low + 1
        radices = radix.tolist()
        word, stride = [], []
        w, s, span = 0, 1, 1
        for r in radices:
            if s * r >= _WORD_LIMIT:
                w, s = w + 1, 1
            word.append(w)
            stride.append(s)
            s *= r
            if w == 0:
                span = s
        dev = g.device
        return cls(
            low,
            radix,
            torch.tensor(word, dtype=torch.int64, device=dev),
            torch.tensor(stride, dtype=torch.int64, device=dev),
            w + 1,
            span,
        )

    def to(self, device: torch.device | str) -> CodeLayout:
        return CodeLayout(
            self.low.to(device),
            self.radix.to(device),
            self.word.to(device),
            self.stride.to(device),
            self.num_words,
            self.span,
        )

    def in_range(self, g: torch.Tensor) -> torch.Tensor:
        """(..., G) -> (...,) bool: whether ``g`` lies in the indexed range."""
        d = g - self.low
        return ((d >= 0) & (d < self.radix)).all(-1)

    def encode(self, g: torch.Tensor) -> torch.Tensor:
        """(..., G) int64 -> (..., num_words) int64 codes (garbage where not ``in_range``)."""
        terms = (g - self.low) * self.stride
        if self.num_words == 1:
            return terms.sum(-1, keepdim=True)
        out = terms.new_zeros((*terms.shape[:-1], self.num_words))
        return out.index_add_(-1, self.word, terms)

    def delta(self, coord: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        """Code change of adding ``step`` to entry ``coord``: (...,) -> (..., num_words)."""
        out = torch.zeros((*coord.shape, self.num_words), dtype=torch.int64, device=coord.device)
        return out.scatter_(-1, self.word[coord][..., None], (self.stride[coord] * step)[..., None])


def morton_keys(frac: torch.Tensor, bits: int | None = None) -> torch.Tensor:
    """Interleave the bits of fractional positions (N, M) in [0, 1) into one int64 per row.

    Sorting a bucket by this key lays its points out along a Z-order curve of the cell, so a
    window of consecutive positions is spatially local. At most 62 bits are used.
    """
    m = frac.shape[1]
    m_used = min(m, 62)
    if bits is None:
        bits = max(1, min(16, 62 // max(1, m_used)))
    scale = float(1 << bits)
    q = (frac[:, :m_used] * scale).to(torch.int64).clamp_(0, (1 << bits) - 1)
    return _interleave(q, bits)


def cell_hilbert(cells: torch.Tensor, radix: torch.Tensor) -> torch.Tensor | None:
    """Hilbert-curve keys of integer cells (N, M) with entries in ``[0, radix)`` (M,), or None
    (M = 0).

    Cells sorted by this key (ties broken by the exact code) lie along a Hilbert curve: a run of
    consecutive buckets is a compact clump of cells, each a neighbour of the last, so tiles of
    consecutive queries share many probes, and a tile scans fewer candidates than in
    lexicographic code order or along a Z-order curve. The key is Skilling's transposed Hilbert
    index (AIP Conf. Proc. 707, 2004) with its bits interleaved. Where the bits of all
    coordinates do not fit in 62, only their leading bits are used.
    """
    m = cells.shape[1]
    if m == 0 or m > 62:
        return None
    need = max(1, int(radix.max() - 1).bit_length())  # one host sync (build time)
    bits = min(need, 62 // m)
    x = (cells >> (need - bits)).T.contiguous()  # (M, N): one row per coordinate
    top = 1 << (bits - 1)
    q = top
    while q > 1:  # undo the excess rotations and reflections, from the top bit down
        low = q - 1
        for i in range(m):
            hit = (x[i] & q) != 0
            swap = (x[0] ^ x[i]) & low
            first = torch.where(hit, x[0] ^ low, x[0] ^ swap)
            if i:
                x[i] = torch.where(hit, x[i], x[i] ^ swap)
            x[0] = first
        q >>= 1
    for i in range(1, m):  # Gray code
        x[i] ^= x[i - 1]
    fix = torch.zeros_like(x[0])
    q = top
    while q > 1:
        fix = torch.where((x[m - 1] & q) != 0, fix ^ (q - 1), fix)
        q >>= 1
    x ^= fix
    return _interleave(x.T, bits)


def _interleave(q: torch.Tensor, bits: int) -> torch.Tensor:
    """Bit ``b`` of column ``j`` of (N, M) non-negative ints -> bit ``b * M + (M - 1 - j)``."""
    out = torch.zeros(q.shape[0], dtype=torch.int64, device=q.device)
    for b in range(bits - 1, -1, -1):
        for j in range(q.shape[1]):
            out = (out << 1) | ((q[:, j] >> b) & 1)
    return out
