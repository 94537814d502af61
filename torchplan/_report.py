"""Shared pieces of the benchmarks: timing, peak memory, isolated runs, tables, JSON, progress.

Figures need matplotlib (the ``viz`` extra); progress bars use tqdm when it is installed.
"""

from __future__ import annotations

import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeVar

import torch

from torchplan._optional import optional, require

if TYPE_CHECKING:  # matplotlib is optional: its types are named, not imported
    from matplotlib.colors import Colormap
    from matplotlib.figure import Figure

T = TypeVar("T")

__all__ = [
    "Timing",
    "colormap",
    "format_table",
    "machine_info",
    "new_figure",
    "peak_gpu_mb",
    "peak_rss_mb",
    "progress",
    "reset_peak_gpu",
    "run_isolated",
    "sync",
    "time_call",
    "write_json",
]


def sync(device: torch.device | str | None = None) -> None:
    """Wait for queued CUDA work, so that a timer measures it."""
    if device is not None and torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)


class Timing(dict):
    """Seconds of repeated calls: ``median``, ``iqr``, ``min`` and the raw ``runs``."""

    @property
    def median(self) -> float:
        return self["median"]


def time_call(
    fn: Callable[[], Any], *, repeat: int = 3, warmup: int = 0, device: str | None = None
) -> tuple[Timing, Any]:
    """Run ``fn`` ``warmup + repeat`` times; return the last ``repeat`` timings and a result."""
    out = None
    for _ in range(warmup):
        out = fn()
        sync(device)
    runs = []
    for _ in range(repeat):
        sync(device)
        start = time.perf_counter()
        out = fn()
        sync(device)
        runs.append(time.perf_counter() - start)
    q = statistics.quantiles(runs, n=4) if len(runs) >= 2 else [runs[0]] * 3
    return Timing(median=statistics.median(runs), iqr=q[2] - q[0], min=min(runs), runs=runs), out


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far, in MiB.

    On Linux this is ``VmHWM`` of /proc/self/status: ``ru_maxrss`` survives fork and exec, so a
    child started by a large parent would report the parent's peak.
    """
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 1024.0 if sys.platform != "darwin" else peak / 2**20


def reset_peak_gpu(device: torch.device | str | None = None) -> None:
    """Start a new :func:`peak_gpu_mb` measurement on ``device`` (nothing on a CPU)."""
    if device is not None and torch.device(device).type == "cuda":
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)


def peak_gpu_mb(device: torch.device | str | None = None) -> float | None:
    """Peak GPU memory torch allocated on ``device`` since :func:`reset_peak_gpu`, in MiB.

    None for a CPU device, so a table shows "-" rather than a zero that reads as measured. This
    counts torch's allocations (``torch.cuda.max_memory_allocated``), not its cache or other
    libraries' memory.
    """
    if device is None or torch.device(device).type != "cuda":
        return None
    torch.cuda.synchronize(device)
    return torch.cuda.max_memory_allocated(device) / 2**20


def run_isolated(target: str, kwargs: dict[str, Any], *, timeout: float | None = None) -> dict:
    """Run ``module:function(**kwargs)`` in a fresh Python process and return its JSON dict.

    Used to measure one method's peak memory without the others' allocations. The function must
    return a JSON-serialisable dict; ``peak_rss_mb`` of the child is added to it, and
    ``peak_gpu_mb`` (torch's peak allocation on the current GPU) where the child used CUDA.
    """
    code = (
        "import json, sys, importlib\n"
        "import torch\n"
        "from torchplan._report import peak_rss_mb\n"
        "mod, fn = sys.argv[1].split(':')\n"
        "out = getattr(importlib.import_module(mod), fn)(**json.loads(sys.argv[2]))\n"
        "out['peak_rss_mb'] = peak_rss_mb()\n"
        "if torch.cuda.is_initialized():\n"
        "    out['peak_gpu_mb'] = torch.cuda.max_memory_allocated() / 2**20\n"
        "print('@@RESULT@@' + json.dumps(out))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, target, json.dumps(kwargs)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=os.environ.copy(),
    )
    for line in proc.stdout.splitlines():
        if line.startswith("@@RESULT@@"):
            return json.loads(line[len("@@RESULT@@") :])
    raise RuntimeError(
        f"isolated run of {target} failed (exit {proc.returncode}):\n{proc.stderr[-2000:]}"
    )


def _cpu_model() -> str:
    """The CPU's model name where the OS tells it (Linux), else the platform's word."""
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine_info(device: str = "cpu") -> dict[str, Any]:
    """What the numbers were measured on."""
    info: dict[str, Any] = {
        "python": platform.python_version(),
        "torch": torch.__version__,
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "torch_threads": torch.get_num_threads(),
        "device": str(device),
        "cpu_model": _cpu_model(),
        # the vector units the CPU kernels pick (timings move with them: AVX-512 or not)
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
    }
    if torch.device(device).type == "cuda":
        info["gpu"] = torch.cuda.get_device_name(device)
    return info


def format_table(rows: Sequence[dict[str, Any]], columns: Sequence[str] | None = None) -> str:
    """A plain-text table of ``rows`` (dicts), floats shown with 4 significant digits."""
    if not rows:
        return "(no rows)"
    columns = list(columns or rows[0].keys())

    def cell(v: Any) -> str:
        if isinstance(v, float):
            return f"{v:.4g}"
        return "-" if v is None else str(v)

    cells = [[cell(r.get(c)) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    line = "  ".join(c.ljust(w) for c, w in zip(columns, widths))
    sep = "  ".join("-" * w for w in widths)
    body = ["  ".join(v.rjust(w) for v, w in zip(row, widths)) for row in cells]
    return "\n".join([line, sep, *body])


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON, creating the folder."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2, default=str) + "\n")
    return path


def progress(
    iterable: Iterable[T], *, desc: str, total: int | None = None, enabled: bool = True
) -> Iterable[T]:
    """A tqdm progress bar on stderr (plain iteration when disabled or tqdm is missing: a bar
    only decorates, so its absence is no error)."""
    tqdm = optional("tqdm.auto") if enabled else None
    if tqdm is None:
        return iterable
    return tqdm.tqdm(iterable, desc=desc, total=total, leave=False, file=sys.stderr)


def new_figure(**kwargs: Any) -> Figure:
    """A matplotlib ``Figure`` drawn by its own Agg canvas: no pyplot, so the caller's backend
    and pyplot's figure list (a notebook's, say) are left alone. ``kwargs`` go to ``Figure``."""
    what = "drawing a figure"
    backend_agg = require("matplotlib.backends.backend_agg", "viz", what=what)
    figure = require("matplotlib.figure", "viz", what=what)
    fig = figure.Figure(**kwargs)
    backend_agg.FigureCanvasAgg(fig)
    return fig


def colormap(name: str) -> Colormap:
    """A registered matplotlib colormap by name."""
    return require("matplotlib", "viz", what="a colormap").colormaps[name]
