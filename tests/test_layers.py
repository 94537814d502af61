"""The package's layers, read from its source with ``ast``: imports run downward only, there
is no import cycle, and no module reads another module's private attributes.

Only the command line (``cli``, ``bench``) may use the top package's ``tp.`` facade.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "torchplan"

# rank of each layer; a module may import from its own package or from a lower rank
RANKS = {
    "errors": 0,
    "_paths": 0,
    "_segments": 0,
    "_rotations": 0,
    "_report": 0,
    "_optional": 0,
    "_sync": 0,
    "knn": 1,
    "robot": 2,
    "world": 2,
    "collision": 3,
    "planners": 4,
    "scenes": 5,
    "envs": 6,
    "data": 7,
    "cli": 8,
    "bench": 9,
    "__main__": 10,
}


def _modules() -> dict[str, ast.Module]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = ast.parse(path.read_text(), filename=str(path))
    return out


MODULES = _modules()


def _imports(name: str, tree: ast.Module) -> set[str]:
    """torchplan modules ``name`` imports anywhere in its body (function-level included)."""
    found = set()
    package = name if name in _packages() else name.rsplit(".", 1)[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "torchplan"}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package.split(".")[: len(package.split(".")) - node.level + 1])
                base = f"{base}.{node.module}" if node.module else base
            if base.split(".")[0] != "torchplan":
                continue
            for alias in node.names:  # `from torchplan.x import y` may name a submodule y
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in MODULES else base)
    return found


def _packages() -> set[str]:
    return {
        ".".join(p.relative_to(PACKAGE.parent).parts[:-1]) for p in PACKAGE.rglob("__init__.py")
    }


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def test_every_module_has_a_layer():
    missing = {_layer(m) for m in MODULES if _layer(m) is not None} - set(RANKS)
    assert not missing, f"give these top-level modules a rank in RANKS: {sorted(missing)}"


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != "torchplan"))
def test_imports_run_downward(module):
    mine = _layer(module)
    for target in _imports(module, MODULES[module]):
        if target == "torchplan":
            if RANKS[mine] < RANKS["cli"]:
                pytest.fail(f"{module} imports the top package; import the module instead")
            continue
        theirs = _layer(target)
        if theirs == mine:
            continue
        assert RANKS[theirs] < RANKS[mine] or (RANKS[theirs] == 0 and RANKS[mine] == 0), (
            f"{module} (layer {mine}) imports {target} (layer {theirs}): imports run downward"
        )


def test_no_import_cycle():
    graph = {m: {t for t in _imports(m, tree) if t in MODULES} for m, tree in MODULES.items()}
    # a package's __init__ re-exporting its own modules is not a cycle of concern
    for m in graph:
        graph[m] = {t for t in graph[m] if not (t != m and m.startswith(t + "."))}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                cycle = [*stack[stack.index(nxt) :], nxt]
                pytest.fail("import cycle: " + " -> ".join(cycle))
            if nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for node in sorted(graph):
        if node not in state:
            visit(node)


def _own_private_names(tree: ast.Module) -> set[str]:
    """Private names a module defines: functions, classes, attributes it assigns on objects."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
    return {n for n in names if n.startswith("_") and not n.startswith("__")}


def _foreign_modules(tree: ast.Module) -> set[str]:
    """Names bound to modules of other packages (torch, numpy, ...): their internals are theirs."""
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] != "torchplan":
                    names.add((a.asname or a.name).split(".")[0])
    return names


# NamedTuple's public methods start with an underscore
_PUBLIC_UNDERSCORED = {"_replace", "_asdict", "_fields", "_make"}


@pytest.mark.parametrize("module", sorted(MODULES))
def test_no_private_attribute_of_another_module(module):
    tree = MODULES[module]
    own, foreign = _own_private_names(tree), _foreign_modules(tree)
    bad = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute) or isinstance(node.ctx, ast.Store):
            continue
        attr = node.attr
        if not attr.startswith("_") or attr.startswith("__") or attr in own | _PUBLIC_UNDERSCORED:
            continue
        base = node.value
        if isinstance(base, ast.Name) and base.id in ("self", "cls", *foreign):
            continue
        if isinstance(base, ast.Attribute) and isinstance(base.value, ast.Name):
            if base.value.id in foreign:  # torch.nn._x and the like
                continue
        bad.append(f"line {node.lineno}: .{attr}")
    for node in ast.walk(tree):  # getattr(obj, "_private", ...) is the same crossing
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in ("getattr", "hasattr")
            and len(node.args) >= 2
            and isinstance(node.args[1], ast.Constant)
            and isinstance(node.args[1].value, str)
        ):
            attr = node.args[1].value
            if attr.startswith("_") and not attr.startswith("__") and attr not in own:
                bad.append(f"line {node.lineno}: getattr(..., {attr!r})")
    assert not bad, f"{module} reads private attributes defined elsewhere: {bad}"
