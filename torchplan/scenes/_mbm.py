"""MotionBenchMaker problems: a MoveIt scene and a joint-goal request, planned for the built-in
Panda. The benchmark's files are not part of the package; :func:`mbm_problems` lists them from a
folder such as ``$TORCHPLAN_SHARED/data/mbm/panda``."""

from __future__ import annotations

import re
from functools import lru_cache
from pathlib import Path
from typing import NamedTuple

import torch

from torchplan.scenes._problem import Problem, ProblemError

__all__ = ["MBMEntry", "load_mbm", "mbm_problems", "mbm_root"]


@lru_cache(maxsize=4)
def _panda(dtype: torch.dtype, device: str):
    from torchplan.robot import Robot

    return Robot.builtin("panda").to(device=device, dtype=dtype)


def load_mbm(
    scene_yaml: str | Path,
    request_yaml: str | Path,
    *,
    robot=None,
    dtype: torch.dtype | None = None,
    device: torch.device | str | None = None,
    name: str | None = None,
) -> Problem:
    """A MotionBenchMaker problem: ``World.from_moveit_scene(scene_yaml)`` and the request's
    start state and joint goal, for ``robot`` (default: ``tp.Robot.builtin("panda")``).

    Joints of ``robot`` outside its planning chain (``robot.frozen_joints``) are held at the
    request's start state, as MoveIt holds the joints outside the planning group: the problem's
    robot is ``robot.with_frozen(..., clamp=True)`` when the start state names any of them
    (values outside a joint's limits are clamped into them, logged). Start and goal
    go through ``robot.normalize`` (continuous joints wrapped, values within float32 rounding
    of a limit clamped onto it).

    Returns a :class:`Problem` with ``start``/``goal`` (dof,) in ``robot.joint_names`` order.
    Raises :class:`ProblemError` (a ValueError) for missing or malformed files.
    """
    from torchplan.errors import InputError
    from torchplan.world import SceneError, World, read_motion_plan_request

    dtype = dtype or torch.get_default_dtype()
    device = torch.device(device) if device is not None else torch.device("cpu")
    for label, path in (("scene_yaml", scene_yaml), ("request_yaml", request_yaml)):
        if not Path(path).is_file():
            raise ProblemError(f"load_mbm({label}): no such file {str(path)!r}")
    if robot is None:
        robot = _panda(dtype, str(device))
    try:
        world = World.from_moveit_scene(scene_yaml, dtype=dtype, device=device)
        request = read_motion_plan_request(request_yaml)
        held = {n: v for n, v in request.start.items() if n in robot.frozen_joints}
        robot = robot.with_frozen(held, clamp=True) if held else robot
        start = request.start_for(robot.joint_names)
        goal = request.goal_for(robot.joint_names)
    except (SceneError, InputError) as exc:
        raise ProblemError(f"load_mbm: {exc}") from exc
    scene_yaml, request_yaml = Path(scene_yaml), Path(request_yaml)
    if name is None:
        name = f"{scene_yaml.parent.name}/{scene_yaml.stem.removeprefix('scene')}"
    return Problem(
        name=name,
        start=_normalized(robot, start, dtype, device),
        goal=_normalized(robot, goal, dtype, device),
        robot=robot,
        world=world,
        description=f"MotionBenchMaker {name} ({request.group_name or 'panda'})",
        info={"scene": str(scene_yaml), "request": str(request_yaml)},
    )


def _normalized(robot, values: list[float], dtype: torch.dtype, device: torch.device):
    q = torch.tensor(values, dtype=dtype, device=robot.device)
    return robot.normalize(q).to(device)


class MBMEntry(NamedTuple):
    """One MotionBenchMaker problem on disk: ``name`` (``"box_panda/0001"``), ``scenario``,
    ``index`` (1-based), ``scene`` and ``request`` paths."""

    name: str
    scenario: str
    index: int
    scene: Path
    request: Path

    def load(self, **kwargs) -> Problem:
        """:func:`load_mbm` of this entry."""
        return load_mbm(self.scene, self.request, name=self.name, **kwargs)


def mbm_root() -> Path:
    """``$TORCHPLAN_SHARED/data/mbm/panda``; raises :class:`ProblemError` if it is missing."""
    from torchplan._paths import shared_dir

    try:
        shared = shared_dir(required=True)
    except FileNotFoundError as exc:
        raise ProblemError(f"MotionBenchMaker problems: {exc}") from None
    root = shared / "data" / "mbm" / "panda"
    if not root.is_dir():
        raise ProblemError(
            f"MotionBenchMaker problems: {root} is missing; set TORCHPLAN_SHARED to the folder "
            "holding data/mbm/panda"
        )
    return root


_SCENE = re.compile(r"scene(\d+)\.yaml$")


def mbm_problems(
    root: str | Path | None = None, scenarios: list[str] | None = None
) -> list[MBMEntry]:
    """The MotionBenchMaker problems under ``root`` (default :func:`mbm_root`), sorted.

    ``root`` holds one folder per scenario (``box_panda/``, ...) of ``sceneNNNN.yaml`` +
    ``requestNNNN.yaml`` pairs; a scene without its request is skipped. ``scenarios`` keeps only
    the named ones (with or without the ``_panda`` suffix).
    """
    root = mbm_root() if root is None else Path(root)
    if not root.is_dir():
        raise ProblemError(f"mbm_problems(root): no such folder {str(root)!r}")
    wanted = None
    if scenarios is not None:
        wanted = {s if s.endswith("_panda") else f"{s}_panda" for s in scenarios}
    entries = []
    folders = sorted(p for p in root.iterdir() if p.is_dir())
    if not folders and any(root.glob("scene*.yaml")):
        folders = [root]
    for folder in folders:
        if (
            wanted is not None
            and folder.name not in wanted
            and folder.name + "_panda" not in wanted
        ):
            continue
        for scene in sorted(folder.glob("scene*.yaml")):
            match = _SCENE.search(scene.name)
            if match is None:
                continue
            request = folder / f"request{match.group(1)}.yaml"
            if request.is_file():
                entries.append(
                    MBMEntry(
                        f"{folder.name}/{match.group(1)}",
                        folder.name,
                        int(match.group(1)),
                        scene,
                        request,
                    )
                )
    if wanted is not None:
        known = {e.scenario for e in entries}
        missing = sorted(wanted - known)
        if missing:
            raise ProblemError(
                f"mbm_problems(scenarios): no problems for {missing} under {root}; found "
                f"{sorted(p.name for p in folders)}"
            )
    return entries
