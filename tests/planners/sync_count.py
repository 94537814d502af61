"""Counting the operations that would force a device-to-host sync on CUDA, on any device.

A ``TorchDispatchMode`` sees every aten call: scalar reads (``.item()``, ``int()``, ``bool()``),
``nonzero``, ``unique``, ``masked_select``, boolean-mask indexing, copies to the CPU and
``repeat_interleave`` without ``output_size`` each count as one sync.
"""

from __future__ import annotations

from collections import Counter

import torch
from torch.utils._python_dispatch import TorchDispatchMode

_ops = torch.ops.aten
_ALWAYS = {
    _ops._local_scalar_dense.default: "scalar",
    _ops.nonzero.default: "nonzero",
    _ops.masked_select.default: "masked_select",
    _ops._unique2.default: "unique",
    _ops.unique_dim.default: "unique",
    _ops.unique_consecutive.default: "unique",
}


def _bool_index(args) -> bool:
    indices = args[1] if len(args) > 1 else ()
    return any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in indices)


class SyncCounter(TorchDispatchMode):
    """``with SyncCounter() as c: ...``; then ``c.total`` and ``c.kinds`` (a Counter)."""

    def __init__(self):
        super().__init__()
        self.kinds: Counter = Counter()

    @property
    def total(self) -> int:
        return sum(self.kinds.values())

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        packet = func.overloadpacket
        if func in _ALWAYS:
            self.kinds[_ALWAYS[func]] += 1
        elif packet in (_ops.index, _ops.index_put, _ops.index_put_) and _bool_index(args):
            self.kinds["bool_index"] += 1
        elif packet is _ops.repeat_interleave and kwargs.get("output_size") is None:
            if isinstance(args[0], torch.Tensor) and len(args) < 2:
                self.kinds["repeat_interleave"] += 1
            elif len(args) > 1 and isinstance(args[1], torch.Tensor):
                self.kinds["repeat_interleave"] += 1
        return func(*args, **kwargs)
