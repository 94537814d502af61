"""The public names other code relies on import from where the design says they live."""

from __future__ import annotations

import importlib

import pytest

import torchplan as tp

CONTRACT = {
    "torchplan.knn": [
        "LSHIndex",
        "LSHConfig",
        "KNNResult",
        "CuckooTable",
        "knn_brute",
        "knn_quality",
    ],
    "torchplan": [
        "Robot",
        "World",
        "CollisionChecker",
        "PRM",
        "PRMConfig",
        "PlanResult",
        "PlanStatus",
        "plan_batch",
        "LSHIndex",
        "knn_brute",
        "__version__",
    ],
    "torchplan.scenes": ["load_mbm", "load", "Problem"],
    "torchplan.errors": ["InputError", "ShapeError", "DTypeError", "DeviceError"],
}


@pytest.mark.parametrize(("module", "names"), CONTRACT.items())
def test_contract_names_import(module, names):
    mod = importlib.import_module(module)
    for name in names:
        assert getattr(mod, name) is not None, f"{module}.{name}"


def test_every_exported_name_resolves():
    for name in tp.__all__:
        assert getattr(tp, name) is not None, name
    for sub in ("knn", "robot", "world", "collision", "planners", "scenes", "envs"):
        mod = importlib.import_module(f"torchplan.{sub}")
        for name in mod.__all__:
            assert getattr(mod, name) is not None, f"torchplan.{sub}.{name}"
