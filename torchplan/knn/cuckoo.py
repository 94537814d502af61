"""A cuckoo hash table of int64 keys -> int64 values, built and probed with batched tensor ops.

Layout: ``f`` sub-tables of ``S`` slots each (``f >= 3``), one item per slot; key ``k`` may live
only at slot ``h_t(k)`` of sub-table ``t``, so a lookup reads at most ``f`` slots.

Build (after Alcantara et al. 2009, with scatter instead of atomic exchange): every pending item
writes its id into its current slot with ``scatter_reduce(amax)``; reading the slot back tells
which item won. A winner takes the slot and the item it displaced (if any) becomes pending in its
next sub-table, as do the losers of the round. Rounds are bounded; if items are still pending the
table is rebuilt with new hash constants, and after ``max_rebuilds`` failures
:class:`~torchplan.errors.CuckooBuildError` reports the numbers.

Hashes are ``((a . c(k) + b) mod p) * S >> 31`` with ``p = 2**31 - 1`` (reduced by folding, no
division) and ``c(k)`` the key split into three chunks of at most 22 bits: no product overflows
int64, and distinct keys stay distinct vectors of the universal family ``(a . c + b) mod p``.
"""

from __future__ import annotations

import math
import operator
from dataclasses import dataclass
from typing import Any

import torch

from torchplan.errors import CuckooBuildError, InputError, check_tensor, describe

__all__ = ["CuckooTable"]

_PRIME = (1 << 31) - 1
_MASK22 = (1 << 22) - 1
_MASK20 = (1 << 20) - 1
_MAX_SUBTABLES = 64  # a lookup reads one slot per sub-table


def _check_int(value: Any, name: str, low: int, high: int | None) -> int:
    """``value`` as an int in [low, high] (high None: unbounded), else InputError naming it."""
    try:
        if isinstance(value, bool):
            raise TypeError
        value = operator.index(value)  # numpy and torch integers too
    except (TypeError, ValueError, RuntimeError):
        raise InputError(f"CuckooTable.build({name}): expected an int, got {value!r}") from None
    if value < low or (high is not None and value > high):
        span = f">= {low}" if high is None else f"in [{low}, {high}]"
        raise InputError(f"CuckooTable.build({name}): expected an int {span}, got {value}")
    return value


def _chunks(keys: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Split int64 keys into (low 22 bits, middle 22 bits, top 20 bits), each non-negative."""
    return keys & _MASK22, (keys >> 22) & _MASK22, (keys >> 44) & _MASK20


def _fold_prime(x: torch.Tensor) -> torch.Tensor:
    """A value in [0, 2**31] congruent to ``x`` mod ``2**31 - 1`` (0 <= x < 2**62), by folding."""
    x = (x & _PRIME) + (x >> 31)
    return (x & _PRIME) + (x >> 31)


def _slots(chunks, coeffs: torch.Tensor, size: int) -> torch.Tensor:
    """Slot of every key in every sub-table: (f, N) int64; ``coeffs`` is (f, 4) int64."""
    c0, c1, c2 = chunks
    a0, a1, a2, b = (coeffs[:, i : i + 1] for i in range(4))
    return ((_fold_prime(a0 * c0 + a1 * c1 + a2 * c2 + b) * size) >> 31).clamp_(max=size - 1)


@dataclass
class CuckooTable:
    """Maps unique int64 keys to int64 values; lookups take at most ``num_subtables`` probes.

    Build with :meth:`build`; query with :meth:`lookup`. Attributes are tensors on one device:

    Attributes:
        slot_keys: (f, S) int64 key stored in each slot (undefined where ``slot_item < 0``).
        slot_item: (f, S) int64 index of the item in each slot, -1 when empty.
        values: (N,) int64 value of each item.
        coeffs: (f, 4) int64 hash constants of each sub-table.
        rounds: eviction rounds the successful build took; rebuilds: failed attempts before it.
    """

    slot_keys: torch.Tensor
    slot_item: torch.Tensor
    values: torch.Tensor
    coeffs: torch.Tensor
    rounds: int = 0
    rebuilds: int = 0

    @property
    def num_subtables(self) -> int:
        return self.slot_item.shape[0]

    @property
    def slots_per_subtable(self) -> int:
        return self.slot_item.shape[1]

    @property
    def load_factor(self) -> float:
        return self.values.shape[0] / max(1, self.slot_item.numel())

    @property
    def device(self) -> torch.device:
        return self.values.device

    def __len__(self) -> int:
        return self.values.shape[0]

    @classmethod
    def build(
        cls,
        keys: torch.Tensor,
        values: torch.Tensor | None = None,
        *,
        num_subtables: int = 3,
        load_factor: float = 0.7,
        max_rounds: int | None = None,
        max_rebuilds: int = 4,
        seed: int = 0,
        check_unique: bool = True,
    ) -> CuckooTable:
        """Build a table holding ``keys[i] -> values[i]``.

        Args:
            keys: (N,) int64 unique keys (any int64 value).
            values: (N,) int64 values; ``arange(N)`` when omitted.
            num_subtables: f sub-tables, 3 <= f <= 64 (3 reaches loads up to ~0.9).
            load_factor: N / (f * S) in (0, 0.95]; lower builds faster and fails less.
            max_rounds: eviction rounds per attempt (>= 1); default
                ``max(64, 8 * ceil(log2 N))``.
            max_rebuilds: attempts with fresh hash constants before giving up (>= 0).
            seed: seeds the hash constants (an int; the same seed gives the same table).
            check_unique: verify that keys are unique (one sort); disable if known.
        """
        check_tensor(keys, "CuckooTable.build(keys)", shape=("N",), dtype=torch.int64)
        n = keys.shape[0]
        if values is None:
            values = torch.arange(n, device=keys.device)
        check_tensor(values, "CuckooTable.build(values)", shape=(n,), dtype=torch.int64)
        if values.device != keys.device:
            raise InputError(
                f"CuckooTable.build(values): expected a tensor on {keys.device} like keys, "
                f"got {describe(values)}"
            )
        f = _check_int(num_subtables, "num_subtables", 3, _MAX_SUBTABLES)
        if max_rounds is not None:
            max_rounds = _check_int(max_rounds, "max_rounds", 1, None)
        max_rebuilds = _check_int(max_rebuilds, "max_rebuilds", 0, None)
        seed = _check_int(seed, "seed", -(2**63), 2**63 - 1)
        if (
            isinstance(load_factor, bool)
            or not isinstance(load_factor, (int, float))
            or not (0.0 < float(load_factor) <= 0.95)
        ):
            raise InputError(
                f"CuckooTable.build(load_factor): expected a number in (0, 0.95], "
                f"got {load_factor!r}"
            )
        if not isinstance(check_unique, bool):
            raise InputError(
                f"CuckooTable.build(check_unique): expected a bool, got {check_unique!r}"
            )
        if check_unique and n > 1:
            s = torch.sort(keys).values
            dup = s[1:] == s[:-1]
            if bool(dup.any()):
                first = int(s[1:][dup][0])
                raise InputError(
                    f"CuckooTable.build(keys): expected unique keys, got {int(dup.sum())} "
                    f"duplicates (e.g. {first})"
                )
        size = max(1, math.ceil(n / (f * float(load_factor))))
        if max_rounds is None:
            max_rounds = max(64, 8 * math.ceil(math.log2(max(n, 2))))
        chunks = _chunks(keys)
        gen = torch.Generator().manual_seed(seed)
        if n == 0:  # nothing to place: empty slots, and lookups find nothing
            coeffs = torch.randint(1, _PRIME, (f, 4), generator=gen, dtype=torch.int64)
            slot_item = torch.full((f, size), -1, dtype=torch.int64, device=keys.device)
            return cls(torch.zeros_like(slot_item), slot_item, values, coeffs.to(keys.device))
        pending_total = 0
        rounds = 0
        for attempt in range(max_rebuilds + 1):
            coeffs = torch.randint(1, _PRIME, (f, 4), generator=gen, dtype=torch.int64)
            coeffs = coeffs.to(keys.device)
            slots = _slots(chunks, coeffs, size)  # (f, N)
            slot_item, rounds, pending_total = _place(slots, n, f, size, max_rounds)
            if pending_total == 0:
                slot_keys = torch.where(slot_item >= 0, keys[slot_item.clamp(min=0)], 0)
                return cls(slot_keys, slot_item, values, coeffs, rounds=rounds, rebuilds=attempt)
        raise CuckooBuildError(
            f"CuckooTable.build: {pending_total} of {n} keys still unplaced after "
            f"{max_rebuilds + 1} attempts of {max_rounds} eviction rounds "
            f"({f} sub-tables x {size} slots, load {n / (f * size):.3f}); "
            "lower load_factor or add sub-tables"
        )

    def lookup(self, query_keys: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Values of ``query_keys`` (any shape, int64) and a found mask; missing keys give -1."""
        check_tensor(query_keys, "CuckooTable.lookup(query_keys)", dtype=torch.int64)
        if query_keys.device != self.device:
            raise InputError(
                f"CuckooTable.lookup(query_keys): expected a tensor on {self.device}, "
                f"got {describe(query_keys)}"
            )
        shape = query_keys.shape
        q = query_keys.reshape(-1)
        if len(self) == 0:
            return torch.full_like(query_keys, -1), torch.zeros_like(query_keys, dtype=torch.bool)
        slots = _slots(_chunks(q), self.coeffs, self.slots_per_subtable)  # (f, Q)
        offsets = torch.arange(self.num_subtables, device=q.device) * self.slots_per_subtable
        flat = slots + offsets[:, None]
        items = self.slot_item.reshape(-1)[flat]
        hit = (items >= 0) & (self.slot_keys.reshape(-1)[flat] == q)
        found = hit.any(0)
        item = torch.where(hit, items, -1).amax(0)
        vals = torch.where(found, self.values[item.clamp(min=0)], -1)
        return vals.reshape(shape), found.reshape(shape)

    def to(self, device: torch.device | str) -> CuckooTable:
        return CuckooTable(
            self.slot_keys.to(device),
            self.slot_item.to(device),
            self.values.to(device),
            self.coeffs.to(device),
            rounds=self.rounds,
            rebuilds=self.rebuilds,
        )


def _place(
    slots: torch.Tensor, n: int, f: int, size: int, max_rounds: int
) -> tuple[torch.Tensor, int, int]:
    """Scatter-based eviction rounds. Returns (slot_item (f, S), rounds used, items unplaced)."""
    device = slots.device
    table = torch.full((f * size,), -1, dtype=torch.int64, device=device)
    pending = torch.arange(n, device=device)
    sub = torch.zeros(n, dtype=torch.int64, device=device)  # current sub-table of each pending item
    offsets = torch.arange(f, device=device) * size
    rounds = 0
    while pending.numel() > 0 and rounds < max_rounds:
        rounds += 1
        target = slots[sub, pending] + offsets[sub]
        previous = table[target]  # occupants before this round (-1: empty)
        # One winner per slot: the largest item id writing there (deterministic).
        table.scatter_reduce_(0, target, pending, reduce="amax", include_self=False)
        won = table[target] == pending
        # Displaced occupants: the previous item of every slot that a pending item won.
        evicted = previous[won]
        evicted = evicted[evicted >= 0]
        losers = pending[~won]
        loser_sub = sub[~won]
        # An evicted item sat in the sub-table it was displaced from: move it to the next one.
        evicted_sub = torch.div(target[won][previous[won] >= 0], size, rounding_mode="floor")
        pending = torch.cat([losers, evicted])
        sub = torch.cat([(loser_sub + 1) % f, (evicted_sub + 1) % f])
    return table.view(f, size), rounds, int(pending.numel())
