"""The probabilistic roadmap (PRM) and lazy PRM, batched over queries and over problems.

``tp.PRM(checker_or_validity, tp.PRMConfig(...))`` samples configurations, keeps the valid ones as
milestones, links each to its k nearest neighbours (LSH or exact kNN on the space's embedding),
and answers queries on that roadmap:

- **non-lazy**: every roadmap edge is checked (all of them in large batches) when it is made;
- **lazy** (Bohlin & Kavraki's lazy PRM, the paper's lazy variant): edges are not checked when
  made; a query searches the roadmap, checks only the edges of the path it found, drops the
  blocked ones and searches again, until a path is made of checked edges only. What was learnt
  about edges stays in the roadmap for later queries.

If a query is not solved, the roadmap grows in rounds (the samples double, plus a few samples
around each unsolved start and goal) until it is, or the sample budget or the time limit is spent.
The lazy search is resumable: after a check blocks edges, only the part of the search that used
them is redone. Paths are then shortcut (many random shortcuts checked in one batch per round) and
optionally densified.

Every step is a batched tensor operation on the space's device; the only Python loops are over
rounds, lazy iterations, relaxation sweeps and chunks. :func:`plan_batch` plans many problems with
different worlds at once: they share the samples and the kNN structure, each keeps the milestones
and edges valid in its world, and their roadmaps form one block-diagonal graph searched in one
pass.

The parts live in their own modules: settings and results in ``prm_config``, validity adapters
in ``validity``, the roadmap in ``roadmap``, the queries and lazy search in ``lazy``.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Sequence
from typing import NamedTuple

import torch

from torchplan.errors import (
    InputError,
    ShapeError,
    check_finite,
    check_positive_int,
    check_tensor,
    describe,
)
from torchplan.planners.lazy import Queries
from torchplan.planners.local import BudgetExceeded, interpolate_path, path_cost, shortcut_paths
from torchplan.planners.prm_config import (
    PhaseTimer,
    PlanResult,
    PlanStatus,
    PRMConfig,
    new_timings,
)
from torchplan.planners.roadmap import CLAIMED, PROVEN, Roadmaps
from torchplan.planners.roadmap_file import (
    FORMAT,
    FORMAT_VERSION,
    check_file,
    check_roadmap,
    fingerprint,
    read_file,
)
from torchplan.planners.space import ConfigSpace
from torchplan.planners.validity import Validity, certifier_for, resolve_validity, stacked_checker

__all__ = ["PRM", "PRMConfig", "PlanResult", "PlanStatus", "plan_batch"]

_LOG = logging.getLogger("torchplan")


class QueryBatch(NamedTuple):
    """Checked starts and goals broadcast to one shape (..., dof), and its batch shape."""

    start: torch.Tensor
    goal: torch.Tensor
    batch: tuple


class Solution(NamedTuple):
    """What :func:`_solve` found for (P, B) queries.

    ``status`` (P, B) int64 :class:`PlanStatus`; ``path`` (P, B, L, dof) padded by the goal
    (a failed query holds its start); ``lengths`` (P, B) int64; ``cost`` (P, B) (inf on
    failure); ``success`` (P, B) bool; ``info`` the counts of :class:`PlanResult`.
    """

    status: torch.Tensor
    path: torch.Tensor
    lengths: torch.Tensor
    cost: torch.Tensor
    success: torch.Tensor
    info: dict


def _broadcast_queries(start, goal, space: ConfigSpace, name: str, lead: int) -> QueryBatch:
    """Check and broadcast starts/goals to (..., dof); returns them and the batch shape."""
    for arg, label in ((start, "start"), (goal, "goal")):
        if not isinstance(arg, torch.Tensor):
            raise InputError(f"{name}({label}): expected a tensor, got {describe(arg)}")
        if arg.dim() < lead or arg.dim() > lead + 1 or arg.shape[-1] != space.dof:
            shapes = "(dof,) or (B, dof)" if lead == 1 else "(P, dof) or (P, B, dof)"
            raise ShapeError(
                f"{name}({label}): expected shape {shapes} with dof = {space.dof}, "
                f"got {describe(arg)}"
            )
        check_tensor(arg, f"{name}({label})", floating=True)
        if arg.device != space.device:
            raise InputError(
                f"{name}({label}): expected a tensor on {space.device} like the planner, "
                f"got {describe(arg)}"
            )
        check_finite(arg, f"{name}({label})")
    if start.dim() == goal.dim() and start.shape != goal.shape:
        raise ShapeError(f"{name}: start {describe(start)} and goal {describe(goal)} differ")
    shape = start.shape if start.dim() >= goal.dim() else goal.shape
    if lead == 2 and start.shape[0] != goal.shape[0]:
        raise ShapeError(f"{name}: start {describe(start)} and goal {describe(goal)} differ in P")
    if lead == 2 and start.dim() != goal.dim():
        start = start[:, None] if start.dim() == 2 else start
        goal = goal[:, None] if goal.dim() == 2 else goal
    return QueryBatch(start.expand(shape), goal.expand(shape), tuple(shape[:-1]))


def _solve(maps: Roadmaps, starts: torch.Tensor, goals: torch.Tensor, timings: dict) -> Solution:
    """Answer (P, B, dof) queries on the roadmaps, growing them as needed."""
    cfg, space, device = maps.config, maps.space, maps.space.device
    timer = PhaseTimer(timings, device)
    t0 = time.perf_counter()
    deadline = None if cfg.time_limit is None else t0 + cfg.time_limit
    starts, goals = space.normalize(starts.to(space.dtype)), space.normalize(goals.to(space.dtype))
    queries = Queries(maps, starts, goals)
    checked_before = maps.stats["states"]
    _check_ends(maps, queries, timer)
    queries.finish(_grow_and_search(maps, queries, timer, deadline))
    path, lengths = _assemble_paths(maps, queries, timer, deadline)
    flat = path.reshape(-1, path.shape[2], space.dof)
    cost = path_cost(space, flat, lengths.reshape(-1), check=False)
    cost = cost.reshape(queries.p_count, queries.b_count)
    success = queries.status == PlanStatus.SOLVED
    cost = cost.masked_fill(~success, float("inf"))
    info = {
        "rounds": maps.rounds,
        "samples": maps.samples_drawn,
        "focus_samples": maps.focus_drawn,
        "milestones": maps.num_milestones,
        "edges": int(maps.state.shape[0]),
        "lazy_iterations": queries.lazy_iterations,
        "checked_states": maps.stats["states"] - checked_before,
        "knn": maps.method if maps.neighbours is None else maps.neighbours.method,
        "certified": maps.certify is not None,
    }
    timings["total"] = timings.get("total", 0.0) + time.perf_counter() - t0
    return Solution(queries.status, path, lengths, cost, success, info)


def _check_ends(maps: Roadmaps, queries: Queries, timer: PhaseTimer) -> None:
    """Close the queries whose start or goal is out of bounds or invalid, with that status."""
    space, device = maps.space, maps.space.device
    p_count, b_count = queries.p_count, queries.b_count
    starts, goals = queries.starts, queries.goals
    with timer("collision"):
        in_s, in_g = space.contains(starts), space.contains(goals)
        ends = torch.cat([starts, goals], 1).reshape(-1, space.dof)
        if maps.validity.stacked:
            prob = torch.arange(p_count, device=device).repeat_interleave(2 * b_count)
            ok = maps.validity(ends, prob).reshape(p_count, 2 * b_count)
        else:
            ok = maps.validity.all_problems(ends)[0].reshape(p_count, 2 * b_count)
        st = queries.status
        st[~in_s] = PlanStatus.START_OUT_OF_BOUNDS
        st[(st < 0) & ~in_g] = PlanStatus.GOAL_OUT_OF_BOUNDS
        st[(st < 0) & ~ok[:, :b_count]] = PlanStatus.START_IN_COLLISION
        st[(st < 0) & ~ok[:, b_count:]] = PlanStatus.GOAL_IN_COLLISION


def _grow_and_search(
    maps: Roadmaps, queries: Queries, timer: PhaseTimer, deadline: float | None
) -> PlanStatus:
    """Search the roadmaps and grow them until every query is solved or the sample budget or
    the time runs out; returns the status of the queries still open."""
    cfg = maps.config
    try:
        if maps.rounds == 0 and bool(queries.open().any()):
            maps.grow(cfg.num_samples, timer, deadline, focus=queries.focus())
        while bool(queries.open().any()):
            queries.connect(timer)
            if cfg.lazy:
                queries.screen_connections(timer, deadline)
            else:
                queries.check_connections(timer, deadline)
            budget = cfg.sample_budget - maps.samples_drawn
            # the last roadmap (no samples left) is searched until no path is left on it; the
            # rounds are sized by the sample budget alone, so a seed gives one result
            last = budget <= 0
            queries.search_round(timer, deadline, None if last else cfg.round_iterations)
            if not bool(queries.open().any()) or last:
                break
            if deadline is not None and time.perf_counter() > deadline:
                raise BudgetExceeded
            count = min(maps.samples_drawn, budget)
            maps.grow(count, timer, deadline, focus=queries.focus(), trees=queries.trees())
    except BudgetExceeded:
        if maps.graph is None or maps.graph.num_vertices != maps.num_problems * maps.num_milestones:
            maps.build_graph()  # a growth step was cut short: keep the roadmap consistent
        return PlanStatus.TIME_LIMIT
    return PlanStatus.NOT_CONNECTED


def _assemble_paths(
    maps: Roadmaps, queries: Queries, timer: PhaseTimer, deadline: float | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The solved paths, shortcut and densified, in (P, B, L, dof) padded by the goal (a
    failed query holds its start), and their (P, B) lengths."""
    cfg, space = maps.config, maps.space
    starts, solved = queries.starts, queries.solved_paths
    p_count, b_count = queries.p_count, queries.b_count
    out_len = torch.zeros(p_count, b_count, dtype=torch.int64, device=starts.device)
    if not solved:
        return starts[:, :, None, :].clone(), out_len
    width = max(s.path.shape[1] for s in solved)
    fp = torch.cat([s.problem for s in solved])
    fb = torch.cat([s.query for s in solved])
    path = torch.cat([_pad_rows(s.path, s.length, width) for s in solved])
    length = torch.cat([s.length for s in solved])
    # smoothing is bounded work: it runs in full once started (a path then does not depend on
    # how close the limit was), and is skipped when the limit has passed already
    late = deadline is not None and time.perf_counter() > deadline
    with timer("smoothing"):
        if cfg.shortcut_rounds > 0 and not late:
            path, length = shortcut_paths(
                space,
                maps.validity,
                path,
                length,
                maps.resolution,
                problem=fp if maps.validity.stacked else None,
                rounds=cfg.shortcut_rounds,
                attempts=cfg.shortcut_attempts,
                seed=cfg.seed,
                batch_size=cfg.batch_size,
                stats=maps.stats,
                certify=maps.certify,
                check=False,
            )
        if cfg.path_resolution is not None:
            path, length = interpolate_path(space, path, length, cfg.path_resolution, check=False)
    width = path.shape[1]
    out_path = starts[:, :, None, :].expand(p_count, b_count, width, space.dof).clone()
    out_path[fp, fb] = path
    out_len[fp, fb] = length
    return out_path, out_len


def _pad_rows(path: torch.Tensor, length: torch.Tensor, width: int) -> torch.Tensor:
    """Rows (F, L, dof) padded to ``width`` by repeating each row's last state."""
    if path.shape[1] == width:
        return path
    j = torch.arange(width, device=path.device)[None, :]
    src = torch.minimum(j, (length[:, None] - 1)).clamp(max=path.shape[1] - 1)
    return path.gather(1, src[..., None].expand(-1, -1, path.shape[2]))


def _result(solution: Solution, timings: dict, batch: tuple, dtype: torch.dtype) -> PlanResult:
    """Reshape (P, B, ...) outputs to the caller's batch shape and dtype."""
    path = solution.path
    return PlanResult(
        success=solution.success.reshape(batch),
        path=path.reshape(*batch, *path.shape[-2:]).to(dtype),
        cost=solution.cost.reshape(batch).to(dtype),
        timings=timings,
        status=solution.status.reshape(batch),
        lengths=solution.lengths.reshape(batch),
        info=solution.info,
    )


# --- public entry points --------------------------------------------------------------------


class PRM:
    """A roadmap planner on one world; build once, answer many queries.

    Args:
        checker_or_validity: a ``tp.CollisionChecker`` (its robot gives the space: joint limits,
            continuous joints, free flyer) or any function ``q (B, dof) -> (B,) bool``.
        config: :class:`PRMConfig`.
        space: the configuration space; required with a validity function, optional with a
            checker (default: :func:`space_from_robot`). Its device is the planner's device.

    Example::

        prm = tp.PRM(checker, tp.PRMConfig(num_samples=20_000, k=15, lazy=True, seed=0))
        result = prm.plan(start, goal)        # (dof,) or (B, dof)
        result.success, result.path, result.cost, result.timings
    """

    def __init__(
        self,
        checker_or_validity,
        config: PRMConfig | None = None,
        *,
        space: ConfigSpace | None = None,
    ) -> None:
        config = PRMConfig() if config is None else config
        if not isinstance(config, PRMConfig):
            raise InputError(f"PRM(config): expected a PRMConfig, got {describe(config)}")
        if space is not None and not isinstance(space, ConfigSpace):
            raise InputError(f"PRM(space): expected a ConfigSpace, got {describe(space)}")
        fn, space = resolve_validity(checker_or_validity, space, "PRM")
        self.config, self.space = config, space
        self._source = checker_or_validity
        self._maps = Roadmaps(
            space, Validity(fn, 1, False, space.device, config.batch_size), config
        )
        self._maps.certify = certifier_for(checker_or_validity, space, config, "PRM")

    @property
    def device(self) -> torch.device:
        return self.space.device

    @property
    def num_milestones(self) -> int:
        return self._maps.num_milestones

    @property
    def roadmap(self) -> dict:
        """The roadmap: ``milestones`` (N, dof), ``edges`` (E, 2) int64 (u < v), ``cost`` (E,),
        ``state`` (E,) int8 (0 unchecked, 1 valid, 2 blocked), ``proven`` (E,) bool (valid and
        certified, see ``PRMConfig.certify``), ``confirmed`` (E,) bool (False for a valid or
        certified mark read from a file and not yet checked again), ``graph`` (CSR
        :class:`Graph`)."""
        m = self._maps
        return {
            "milestones": m.milestones,
            "edges": torch.stack([m.eu, m.ev], 1),
            "cost": m.cost,
            "state": m.state,
            "proven": (m.proven & PROVEN).bool(),
            "confirmed": (m.proven & CLAIMED) == 0,
            "graph": m.graph,
        }

    def build(self, num_samples: int | None = None) -> dict[str, float]:
        """Draw ``num_samples`` (default ``config.num_samples``) more samples into the roadmap.

        Non-lazy roadmaps check all their new edges here. Returns the timings of the build.
        """
        count = self.config.num_samples if num_samples is None else num_samples
        check_positive_int(count, "PRM.build(num_samples)", upper=1 << 40)
        timings = new_timings()
        t0 = time.perf_counter()
        self._maps.grow(count, PhaseTimer(timings, self.device), None)
        timings["total"] = time.perf_counter() - t0
        return timings

    def plan(self, start: torch.Tensor, goal: torch.Tensor) -> PlanResult:
        """Paths from ``start`` to ``goal``: (dof,) or (B, dof) each (broadcast together).

        Builds the roadmap on first use and grows it while queries are unsolved and the budget
        allows. Bad starts and goals are answered with a failure status, not an exception.
        """
        start, goal, batch = _broadcast_queries(start, goal, self.space, "PRM.plan", 1)
        dtype = start.dtype
        s = start.reshape(1, -1, self.space.dof)
        g = goal.reshape(1, -1, self.space.dof)
        timings = new_timings()
        return _result(_solve(self._maps, s, g, timings), timings, batch, dtype)

    def verify(self) -> int:
        """Check now, in batches, every edge whose valid mark was read from a file (otherwise
        each is checked when a path first uses it); returns how many were found blocked."""
        timings = new_timings()
        return self._maps.confirm_claims(PhaseTimer(timings, self.device), None)

    def to(self, device=None, dtype=None) -> PRM:
        """A copy of the planner (and its roadmap) on another device / dtype.

        The validity function is shared: it must accept configurations on the new device (move
        a checker with its own ``.to`` and build the planner on it, or pass one that does).
        """
        state = self.state_dict()
        try:
            space = self.space.to(device=device, dtype=dtype)
        except (RuntimeError, TypeError) as exc:
            raise InputError(f"PRM.to: cannot move to device {device!r}, dtype {dtype!r}") from exc
        prm = PRM(self._source, self.config, space=space)
        prm._maps.load_state_dict(state["roadmap"], trusted=True)  # made here: no claims
        return prm

    def state_dict(self) -> dict:
        """The roadmap, the space, the config and the checker's fingerprint, as tensors and
        plain values (``torch.save``; see :mod:`torchplan.planners.roadmap_file`)."""
        return {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "config": self.config.to_dict(),
            "space": self.space.state_dict(),
            "roadmap": self._maps.state_dict(),
            "fingerprint": fingerprint(self._source),
        }

    @classmethod
    def from_state_dict(
        cls,
        state: dict,
        checker_or_validity,
        *,
        config: PRMConfig | None = None,
        space: ConfigSpace | None = None,
        strict: bool = False,
        name: str = "PRM.from_state_dict",
    ) -> PRM:
        """Rebuild a planner saved by :meth:`state_dict`, for the same world's validity.

        ``config`` (default: the saved one) may change query settings; ``space`` (default: the
        saved one) may move the planner to another device. The state is validated (an
        InputError naming ``name`` and the fault); its milestones are checked again and its
        edges marked valid are checked again before a path uses them, so a tampered or
        mismatched state cannot yield a path through an obstacle. When the checker's
        fingerprint differs from the saved one, the saved blocked-edge marks are dropped too,
        with a warning in the ``torchplan`` log, or, with ``strict``, an InputError.
        """
        version = check_file(state, name)
        if config is None:
            if not isinstance(state["config"], dict):
                raise InputError(f"{name}: config must be a dict")
            try:
                config = PRMConfig.from_dict(state["config"])
            except (TypeError, ValueError) as exc:
                raise InputError(f"{name}: bad config: {exc}") from exc
        if space is None:
            try:
                space = ConfigSpace.from_state_dict(state["space"])
            except (TypeError, ValueError) as exc:
                raise InputError(f"{name}: bad space: {exc}") from exc
        check_roadmap(state["roadmap"], space.dof, name)
        try:
            prm = cls(checker_or_validity, config, space=space)
        except InputError as exc:  # the file's space or config does not fit this checker
            raise InputError(f"{name}: {exc}") from exc
        saved = state.get("fingerprint") if version >= 2 else None
        here = fingerprint(checker_or_validity)
        same = True
        if saved is not None and saved["digest"] is not None and here["digest"] is not None:
            same = saved["digest"] == here["digest"]
        if not same:
            text = (
                f"{name}: the roadmap was built for another robot, world or margin than this "
                "checker's (their fingerprints differ)"
            )
            if strict:
                raise InputError(text)
            _LOG.warning("%s; its blocked-edge marks are dropped and its edges re-checked", text)
        prm._maps.load_state_dict(state["roadmap"], same_world=same)
        return prm

    def save(self, path) -> None:
        """``torch.save`` the :meth:`state_dict`."""
        torch.save(self.state_dict(), path)

    @classmethod
    def load(
        cls, path, checker_or_validity, *, config=None, map_location=None, strict: bool = False
    ) -> PRM:
        """Load a planner saved by :meth:`save` (read with ``weights_only=True``).

        A file that cannot be read, or whose structure is wrong, is an InputError naming the
        file and the fault; see :meth:`from_state_dict` for what is checked again.
        """
        name = (
            f"PRM.load({os.fspath(path)!s})" if isinstance(path, (str, os.PathLike)) else "PRM.load"
        )
        state = read_file(path, map_location)
        check_file(state, name)
        space = None
        if map_location is not None:
            try:
                space = ConfigSpace.from_state_dict(state["space"]).to(device=map_location)
            except (TypeError, ValueError, RuntimeError) as exc:
                raise InputError(f"{name}: bad space: {exc}") from exc
        return cls.from_state_dict(
            state, checker_or_validity, config=config, space=space, strict=strict, name=name
        )

    def __repr__(self) -> str:
        m = self._maps
        return (
            f"PRM({self.space!r}, milestones={m.num_milestones}, edges={m.state.shape[0]}, "
            f"lazy={self.config.lazy}, knn={m.method})"
        )


def plan_batch(
    problems,
    starts: torch.Tensor | None = None,
    goals: torch.Tensor | None = None,
    *,
    space: ConfigSpace | None = None,
    config: PRMConfig | None = None,
) -> PlanResult:
    """Plan P problems with different worlds at once, batched along the problem axis.

    Either:

    - ``plan_batch(problems)``: a sequence of problems with ``.robot`` (the same robot),
      ``.world``, ``.start`` and ``.goal`` (like ``tp.scenes`` problems); their worlds are
      stacked with ``tp.World.stack`` into one checker; or
    - ``plan_batch(validity, starts, goals, space=...)``: ``validity(q (P, M, dof)) -> (P, M)``
      bool (problem p's world answers row p; a CollisionChecker on a stacked world works), with
      ``starts``/``goals`` (P, dof) or (P, B, dof).

    The problems share one sample sequence and one kNN structure; each keeps its own valid
    milestones and edges, and one search runs over their block-diagonal roadmaps. The result's
    batch shape is (P,) or (P, B).
    """
    config = PRMConfig() if config is None else config
    if not isinstance(config, PRMConfig):
        raise InputError(f"plan_batch(config): expected a PRMConfig, got {describe(config)}")
    if space is not None and not isinstance(space, ConfigSpace):
        raise InputError(f"plan_batch(space): expected a ConfigSpace, got {describe(space)}")
    if isinstance(problems, Sequence) and not isinstance(problems, (str, bytes)):
        if len(problems) == 0:
            raise InputError("plan_batch(problems): expected at least one problem, got none")
        if starts is None:
            starts = _stack_ends(problems, "start")
        if goals is None:
            goals = _stack_ends(problems, "goal")
        if space is None:
            space = getattr(problems[0], "space", None)
        problems = stacked_checker(problems)
    fn, space = resolve_validity(problems, space, "plan_batch")
    if starts is None or goals is None:
        raise InputError(
            "plan_batch: with a validity function, pass starts and goals (P, dof) or (P, B, dof)"
        )
    starts, goals, batch = _broadcast_queries(starts, goals, space, "plan_batch", 2)
    p_count = starts.shape[0]
    if p_count == 0:
        raise InputError("plan_batch(starts): expected at least one problem, got P = 0")
    dtype = starts.dtype
    s = starts.reshape(p_count, -1, space.dof)
    g = goals.reshape(p_count, -1, space.dof)
    validity = Validity(fn, p_count, True, space.device, config.batch_size)
    maps = Roadmaps(space, validity, config)
    maps.certify = certifier_for(problems, space, config, "plan_batch")
    timings = new_timings()
    return _result(_solve(maps, s, g, timings), timings, batch, dtype)


def _stack_ends(problems: Sequence, label: str) -> torch.Tensor:
    """The problems' starts or goals stacked (P, dof); an InputError for a problem without."""
    rows = []
    for i, p in enumerate(problems):
        value = getattr(p, label, None)
        try:
            rows.append(torch.as_tensor(value))
        except (TypeError, ValueError, RuntimeError) as exc:
            raise InputError(
                f"plan_batch(problems[{i}].{label}): expected a (dof,) tensor, got "
                f"{describe(value)}"
            ) from exc
    try:
        return torch.stack(rows)
    except RuntimeError as exc:
        shapes = sorted({tuple(r.shape) for r in rows})
        raise InputError(f"plan_batch(problems): the {label}s differ in shape: {shapes}") from exc
