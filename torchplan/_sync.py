"""Count the host syncs and kernel launches of a block of torch code, on any device.

On CUDA a device-to-host read stalls the host until the stream drains, and every op is a kernel
launch of a few microseconds; a CPU run shows neither cost, so this module counts them::

    from torchplan._sync import count_syncs

    with count_syncs() as counts:
        checker.is_valid(q)
    counts.syncs, counts.launches, counts.by_op, counts.sites

A **sync** is an op that on CUDA must wait for the device before it can return:

* a read of a value: ``.item()``, ``bool(t)``, ``int(t)``, ``float(t)``
  (``aten._local_scalar_dense``), ``.tolist()``, ``.numpy()``, ``.cpu()``, ``np.asarray(t)``,
  and on CUDA any copy of a device tensor to the host (``aten._to_copy`` / ``aten.copy_``);
* an op whose output size depends on the data: ``nonzero``, ``unique*``, ``masked_select``,
  ``bincount``, ``equal``, indexing or index-assignment with a boolean mask (``t[mask]``,
  ``t[mask] = v``), ``repeat_interleave`` with tensor repeats and no ``output_size``.

The sites are counted on whatever device the tensors live: a CPU run flags every place that
would sync on CUDA. Host reads of tensors that are on the CPU by design count as well, so hot
paths should keep their host-side numbers as Python values. ``.to("cpu")`` of a CPU tensor is
not counted (``x.to(device)`` with the CPU as the device is the common, sync-free idiom).

A **launch** is an op that runs a kernel: every aten op dispatched except views (``view``,
slicing, ``expand``, ...), uninitialised allocations (``empty``) and the host reads above.
"""

from __future__ import annotations

import sys
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import torch
from torch.overrides import TorchFunctionMode
from torch.utils._python_dispatch import TorchDispatchMode

__all__ = ["SyncCounts", "count_syncs"]

# ops (by schema name) whose output size or host value depends on the data, whatever the
# arguments
_ALWAYS_SYNC = {
    "aten::_local_scalar_dense",
    "aten::nonzero",
    "aten::nonzero.out",
    "aten::_unique",
    "aten::_unique2",
    "aten::unique_dim",
    "aten::unique_consecutive",
    "aten::unique_dim_consecutive",
    "aten::masked_select",
    "aten::bincount",
    "aten::equal",
}
# ops that sync only when one of their indices is a boolean mask
_MASK_INDEXING = {
    "aten::index.Tensor",
    "aten::index_put",
    "aten::index_put_",
    "aten::_index_put_impl_",
}
_REPEAT = "aten::repeat_interleave.Tensor"
_TO_COPY, _COPY = "aten::_to_copy", "aten::copy_"
# dispatched ops that launch no kernel
_NO_KERNEL = {
    "aten::empty.memory_format",
    "aten::empty_strided",
    "aten::empty_like",
    "aten::new_empty",
    "aten::new_empty_strided",
    "aten::_local_scalar_dense",
}
# Tensor methods that read a tensor's values on the host without an aten op of their own
_HOST_READS = {
    torch.Tensor.tolist: "tolist",
    torch.Tensor.numpy: "numpy",
    torch.Tensor.cpu: "cpu",
    torch.Tensor.__array__: "__array__",
}

_PACKAGE = str(Path(__file__).resolve().parent)
_THIS = str(Path(__file__).resolve())


@dataclass
class SyncCounts:
    """What :func:`count_syncs` saw.

    Attributes:
        syncs: host syncs (see the module docstring).
        launches: kernels launched (aten ops dispatched, views and allocations excluded).
        by_op: syncs per op name (``"nonzero"``, ``"index (bool mask)"``, ``"tolist"``, ...).
        sites: one ``"path/to/module.py:line op"`` per sync, the innermost torchplan frame
            (or the caller's, outside the package).
    """

    syncs: int = 0
    launches: int = 0
    by_op: Counter = field(default_factory=Counter)
    sites: list[str] = field(default_factory=list)

    def _add_sync(self, name: str) -> None:
        self.syncs += 1
        self.by_op[name] += 1
        self.sites.append(f"{_site()} {name}")

    def __str__(self) -> str:
        ops = ", ".join(f"{k}: {v}" for k, v in sorted(self.by_op.items()))
        return f"{self.syncs} syncs ({ops or 'none'}), {self.launches} launches"


def _site() -> str:
    """The innermost frame in the package (other than this module), else the first outside."""
    frame: FrameType | None = sys._getframe(1)
    outside = None
    while frame is not None:
        name = frame.f_code.co_filename
        if name != _THIS:
            if name.startswith(_PACKAGE):
                return f"{Path(name).relative_to(Path(_PACKAGE).parent)}:{frame.f_lineno}"
            if outside is None and "torch" not in Path(name).parts:
                outside = f"{Path(name).name}:{frame.f_lineno}"
        frame = frame.f_back
    return outside or "?"


def _has_mask(indices: Any) -> bool:
    return any(
        isinstance(t, torch.Tensor) and t.dtype in (torch.bool, torch.uint8) for t in indices or ()
    )


def _is_view(func) -> bool:
    return bool(getattr(func, "is_view", False))


class _DispatchCounter(TorchDispatchMode):
    def __init__(self, counts: SyncCounts, state: dict) -> None:
        super().__init__()
        self.counts, self.state = counts, state

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        counts, name = self.counts, func.name()
        if name in _ALWAYS_SYNC:
            op = func.overloadpacket.__name__
            counts._add_sync("item" if op == "_local_scalar_dense" else op)
        elif name in _MASK_INDEXING and _has_mask(args[1] if len(args) > 1 else None):
            counts._add_sync(f"{func.overloadpacket.__name__} (bool mask)")
        elif name == _REPEAT and kwargs.get("output_size") is None:
            counts._add_sync("repeat_interleave (no output_size)")
        elif name in (_TO_COPY, _COPY) and not self.state["host_read"]:
            if _to_host(name, args, kwargs):
                counts._add_sync("copy to host")
        if name not in _NO_KERNEL and not _is_view(func):
            counts.launches += 1
        return func(*args, **kwargs)


def _to_host(name: str, args, kwargs) -> bool:
    """Whether a copy op moves a non-CPU tensor's values to the CPU."""
    if name == _TO_COPY:
        src, device = args[0], kwargs.get("device")
        to_cpu = device is not None and torch.device(device).type == "cpu"
        return to_cpu and src.device.type != "cpu"
    dst, src = args[0], args[1]
    return isinstance(src, torch.Tensor) and src.device.type != "cpu" and dst.device.type == "cpu"


class _FunctionCounter(TorchFunctionMode):
    def __init__(self, counts: SyncCounts, state: dict) -> None:
        super().__init__()
        self.counts, self.state = counts, state

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        name = _HOST_READS.get(func)
        if name is None:
            return func(*args, **kwargs)
        self.counts._add_sync(name)
        outer, self.state["host_read"] = self.state["host_read"], True
        try:
            return func(*args, **kwargs)
        finally:
            self.state["host_read"] = outer


@contextmanager
def count_syncs():
    """Count host syncs and kernel launches of the ops run inside the block.

    Yields a :class:`SyncCounts` that fills as the block runs. Counters nest: an outer one also
    counts what an inner one counts. Ops inside ``torch.compile``'d code are counted as the
    compiled graph runs them only where they fall back to eager.
    """
    counts = SyncCounts()
    state = {"host_read": False}
    with _FunctionCounter(counts, state), _DispatchCounter(counts, state):
        yield counts
