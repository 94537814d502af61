"""The ``torchplan`` command: ``torchplan demo | plan | bench NAME | spherize | data ...``.

Each command lives in its own module with a ``main(argv) -> int``; this file only dispatches, so
a command's imports are paid only when it runs.
"""

from __future__ import annotations

import importlib
import sys

# command words -> (module, one-line help)
COMMANDS: dict[tuple[str, ...], tuple[str, str]] = {
    ("demo",): ("torchplan.cli.demo", "plan the piano mover's problem and print the time split"),
    ("plan",): ("torchplan.cli.plan", "plan a problem file or built-in problem; write a PNG"),
    ("spherize",): ("torchplan.cli.spherize", "fit conservative spheres to a URDF's links"),
    ("bench", "knn"): ("torchplan.bench.knn", "LSH kNN against brute force, cKDTree, faiss"),
    ("bench", "collision"): ("torchplan.bench.collision", "sphere collision fidelity, throughput"),
    ("bench", "prm"): ("torchplan.bench.prm", "PRM on MotionBenchMaker and the paper's scenes"),
    ("bench", "env"): ("torchplan.bench.env", "steps per second of the batched environments"),
    ("bench", "cuda"): ("torchplan.bench.cuda", "the GPU check: CUDA tests and device timings"),
    ("data", "generate"): ("torchplan.data._cli", "expert episodes as a Minari dataset (on Ray)"),
    ("data", "bench"): ("torchplan.data._bench", "dataset generation speed, one process and Ray"),
}


def _usage(prefix: tuple[str, ...] = ()) -> str:
    what = " ".join(["torchplan", *prefix])
    lines = [f"usage: {what} COMMAND [options]", "", "commands:"]
    for words, (_, text) in COMMANDS.items():
        if words[: len(prefix)] == prefix:
            lines.append(f"  {' '.join(words):<18} {text}")
    lines.append("")
    lines.append("Run 'torchplan COMMAND --help' for a command's options.")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if argv[0] == "--version":
        from torchplan import __version__

        print(__version__)
        return 0
    if argv[0] == "bench" and (len(argv) == 1 or argv[1] in ("-h", "--help")):
        print(_usage(("bench",)))
        return 0
    for words, (module_name, _) in sorted(COMMANDS.items(), key=lambda kv: -len(kv[0])):
        if tuple(argv[: len(words)]) == words:
            module = importlib.import_module(module_name)
            prog = "torchplan " + " ".join(words)
            return int(module.main(argv[len(words) :], prog=prog) or 0)
    print(f"torchplan: unknown command {' '.join(argv[:2])!r}\n", file=sys.stderr)
    print(_usage(), file=sys.stderr)
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
