"""The package as a dependency: no process-wide side effects on import, a lean core, optional
packages that say which extra installs them, metadata that matches the code."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

import torchplan
from torchplan._optional import OPTIONAL, optional, require
from torchplan.errors import MissingDependencyError

ROOT = Path(__file__).resolve().parent.parent
SUBPACKAGES = ["knn", "robot", "world", "collision", "planners", "scenes"]


def _run(code: str, env: dict[str, str] | None = None) -> dict:
    """Run ``code`` in a fresh interpreter (it prints one JSON line last) and return that."""
    import os

    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, **(env or {})},
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


# --- imports change nothing outside the package ---------------------------------------------


@pytest.fixture(scope="module")
def imported_then_drawn(tmp_path_factory) -> dict:
    """What a fresh process holds after importing torchplan's core, then after drawing a plot
    (with a backend set by the user that is not Agg, so that a switch to Agg would show)."""
    png = tmp_path_factory.mktemp("plot") / "disc.png"
    return _run(
        f"""
        import json, sys
        import torchplan
        for name in {SUBPACKAGES!r}:
            getattr(torchplan, name)
        import torchplan.knn, torchplan.robot, torchplan.world, torchplan.collision
        import torchplan.planners, torchplan.scenes
        out = {{
            "gymnasium": [m for m in sys.modules if m.split(".")[0] == "gymnasium"],
            "pyplot": "matplotlib.pyplot" in sys.modules,
        }}
        try:
            import torch
            problem = torchplan.scenes.load("disc2d", num_discs=8, num_queries=1, seed=0)
            path = torch.stack([problem.start[0], problem.goal[0]])
            torchplan.scenes.plot_path(problem, [path], {str(png)!r})
            out["drawn"] = {str(png)!r}
        except ImportError as e:  # matplotlib or scipy absent: nothing to draw with
            out["drawn"] = None
        out["pyplot_after_drawing"] = "matplotlib.pyplot" in sys.modules
        if "matplotlib" in sys.modules:
            out["backend"] = sys.modules["matplotlib"].get_backend()
        print(json.dumps(out))
        """,
        env={"MPLBACKEND": "svg"},
    )


def test_importing_the_package_has_no_side_effects(imported_then_drawn):
    out = imported_then_drawn
    assert out["gymnasium"] == [], "importing torchplan's core must not import gymnasium"
    assert not out["pyplot"], "importing torchplan must not import matplotlib.pyplot"


def test_drawing_leaves_the_matplotlib_backend_alone(imported_then_drawn):
    out = imported_then_drawn
    if out["drawn"] is None:
        pytest.skip("matplotlib or scipy is not installed")
    assert Path(out["drawn"]).stat().st_size > 0
    assert not out["pyplot_after_drawing"], "plot_path must draw without pyplot"
    assert out["backend"] == "svg", "plot_path changed the process's matplotlib backend"


def test_the_library_logger_has_a_null_handler():
    handlers = logging.getLogger("torchplan").handlers
    assert any(isinstance(h, logging.NullHandler) for h in handlers)
    # and nothing that would print: the application decides
    assert not any(isinstance(h, logging.StreamHandler) for h in handlers)


# --- a lean core ----------------------------------------------------------------------------

# a finder that makes some packages look uninstalled
_BLOCK = """
import importlib.abc, json, sys
BLOCKED = {blocked!r}
class _Absent(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {{name!r}}", name=name)
        return None
sys.meta_path.insert(0, _Absent())
"""


def _core_closure() -> set[str]:
    """Distributions the core dependencies bring, transitively (as installed here)."""
    from importlib.metadata import PackageNotFoundError, requires

    requirements = pytest.importorskip("packaging.requirements")
    todo = list(_names(_pyproject()["project"]["dependencies"]))
    seen: set[str] = set()
    while todo:
        name = todo.pop().lower().replace("_", "-")
        if name in seen:
            continue
        seen.add(name)
        try:
            reqs = requires(name) or []
        except PackageNotFoundError:
            continue
        for text in reqs:
            req = requirements.Requirement(text)
            if req.marker is None or req.marker.evaluate({"extra": ""}):
                todo.append(req.name)
    return seen


def _absent_extras() -> list[str]:
    """The optional modules that a core install lacks (some come with its dependencies:
    pytorch-kinematics brings matplotlib and scipy)."""
    closure = _core_closure()
    return sorted(m for m, w in OPTIONAL.items() if w.distribution.lower() not in closure)


@pytest.fixture(scope="module")
def core_alone() -> dict:
    """knn, a built-in robot, a world of primitives, a checker and a plan, in a process where
    the extras' packages are absent; each step's outcome (an error's text or a value)."""
    blocked = _absent_extras()
    assert "trimesh" in blocked and "gymnasium" in blocked
    return _run(
        _BLOCK.format(blocked=blocked)
        + """
import torch
import torchplan as tp
from torchplan.knn import LSHIndex, knn_brute

out = {}
def step(name, fn):
    try:
        out[name] = fn()
    except Exception as e:
        out[name] = {"error": f"{type(e).__name__}: {e}"}

def knn():
    points = torch.rand(1000, 4, generator=torch.Generator().manual_seed(0))
    res, exact = LSHIndex(points).all_knn(5), knn_brute(points, 5)
    return {"shape": list(res.idx.shape), "agree": float((res.idx == exact.idx).float().mean())}

step("knn", knn)
step("robot", lambda: tp.Robot.builtin("panda"))
robot = out.pop("robot")
q = ((robot.lower + robot.upper) / 2)[None] if isinstance(robot, tp.Robot) else None
step("spheres", lambda: list(robot.spheres(q).shape))

def plan():
    world = tp.World(cuboids=torch.tensor([[0.6, 0.0, 0.3, 0, 0, 0, 1, 0.2, 0.2, 0.2]]))
    checker = tp.CollisionChecker(robot, world)
    result = tp.PRM(checker, tp.PRMConfig(num_samples=200, k=8, seed=0)).plan(q[0], q[0] * 0.9)
    return {"valid": bool(checker.is_valid(q).all()), "status": str(result.status)}

step("plan", plan)
out["loaded"] = sorted({m.split(".")[0] for m in sys.modules} & set(BLOCKED))
print(json.dumps(out))
"""
    )


def test_knn_and_robots_work_with_the_core_alone(core_alone):
    assert core_alone["knn"]["shape"] == [1000, 5]
    assert core_alone["knn"]["agree"] > 0.5
    assert core_alone["spheres"][0] == 1 and core_alone["spheres"][-1] == 4, core_alone
    assert core_alone["loaded"] == []


def test_primitive_worlds_and_planning_work_with_the_core_alone(core_alone):
    assert "error" not in core_alone["plan"], core_alone["plan"]
    assert core_alone["plan"]["valid"]


def test_a_missing_extra_is_named():
    out = _run(
        _BLOCK.format(blocked=["matplotlib", "mpl_toolkits", "scipy"])
        + """
import torch
import torchplan as tp
from torchplan._report import colormap, new_figure

errors = {}
for what, call in [
    ("figure", lambda: new_figure()),
    ("colormap", lambda: colormap("viridis")),
    ("disc2d", lambda: tp.scenes.load("disc2d")),
    ("plot", lambda: tp.scenes.plot_path(tp.scenes.load("ompl2d"), [], "x.png")),
]:
    try:
        call()
        errors[what] = None
    except Exception as e:
        errors[what] = [type(e).__name__, str(e)]
print(json.dumps(errors))
"""
    )
    for what, extra in [("figure", "viz"), ("colormap", "viz"), ("disc2d", "mesh")]:
        assert out[what][0] == "MissingDependencyError", (what, out[what])
        assert f"pip install 'torchplan[{extra}]'" in out[what][1], (what, out[what])
    if out["plot"][0] != "ProblemError":  # without the shared disc world the problem fails first
        assert out["plot"][0] == "MissingDependencyError" and "torchplan[viz]" in out["plot"][1]


# --- require / optional ---------------------------------------------------------------------


def test_require_returns_an_installed_module():
    assert require("json").dumps([1]) == "[1]"
    assert require("os.path").join("a", "b") == str(Path("a") / "b")


def test_require_names_the_extra_of_a_missing_package():
    with pytest.raises(MissingDependencyError) as info:
        require("torchplan_absent_package.sub", "mesh", what="a mesh feature")
    error = info.value
    assert isinstance(error, ImportError) and isinstance(error, ModuleNotFoundError)
    assert "a mesh feature needs torchplan_absent_package" in str(error)
    assert "pip install 'torchplan[mesh]'" in str(error)
    assert error.extra == "mesh" and error.module == "torchplan_absent_package.sub"
    assert error.name == "torchplan_absent_package"


def test_require_takes_the_extra_from_the_table(monkeypatch):
    monkeypatch.setitem(sys.modules, "faiss", None)  # None in sys.modules: import fails
    with pytest.raises(MissingDependencyError, match=r"faiss-cpu.*torchplan\[bench\]"):
        require("faiss")


def test_require_passes_on_an_installed_package_that_is_broken(tmp_path, monkeypatch):
    (tmp_path / "torchplan_broken_pkg.py").write_text("import torchplan_missing_inner\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ModuleNotFoundError) as info:
        require("torchplan_broken_pkg", "mesh")
    assert not isinstance(info.value, MissingDependencyError)
    assert info.value.name == "torchplan_missing_inner"


def test_optional_gives_none_for_a_missing_package():
    assert optional("torchplan_absent_package") is None
    assert optional("json") is not None


# --- metadata -------------------------------------------------------------------------------


def _pyproject() -> dict:
    tomllib = pytest.importorskip("tomllib")
    return tomllib.loads((ROOT / "pyproject.toml").read_text())


def _names(requirements: list[str]) -> set[str]:
    import re

    return {re.split(r"[\s<>=!~;\[]", r, maxsplit=1)[0].lower() for r in requirements}


def test_every_optional_package_is_in_its_extra():
    extras = _pyproject()["project"]["optional-dependencies"]
    for module, where in OPTIONAL.items():
        assert where.extra in extras, f"{module}: no extra {where.extra!r} in pyproject.toml"
        assert where.distribution in _names(extras[where.extra]), (
            f"{module}: {where.distribution} is not in the {where.extra!r} extra"
        )


def test_the_core_dependencies_are_lean():
    core = _names(_pyproject()["project"]["dependencies"])
    assert core == {"torch", "numpy", "pytorch-kinematics", "lxml", "pyyaml"}
    assert not core & {w.distribution for w in OPTIONAL.values()}


def test_metadata():
    project = _pyproject()["project"]
    assert project["license"] == "Apache-2.0"
    assert (ROOT / project["license-files"][0]).is_file()
    assert project["authors"] and project["classifiers"] and project["keywords"]
    from importlib.metadata import version

    assert torchplan.__version__ == version("torchplan") == project["version"]


# --- benchmark helpers ----------------------------------------------------------------------


def test_peak_gpu_memory(device):
    import torch

    from torchplan._report import peak_gpu_mb, reset_peak_gpu

    reset_peak_gpu(device)
    if device.type != "cuda":
        assert peak_gpu_mb(device) is None  # not measured, rather than a zero
        return
    base = peak_gpu_mb(device)
    block = torch.empty(64 * 2**20, dtype=torch.uint8, device=device)
    assert peak_gpu_mb(device) >= base + 64
    del block
    reset_peak_gpu(device)
    assert peak_gpu_mb(device) < base + 64
