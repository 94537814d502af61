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
"""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import torch

from torchplan.errors import (
    InputError,
    ShapeError,
    check_finite,
    check_positive_int,
    check_tensor,
    describe,
)
from torchplan.knn import KNNResult, knn_brute
from torchplan.planners.certify import MotionCertifier
from torchplan.planners.graph import (
    Graph,
    GraphSearch,
    extract_paths,
    graph_from_edges,
    out_entries,
    shortest_paths,
)
from torchplan.planners.local import (
    BudgetExceeded,
    check_motion_groups,
    check_motions,
    interpolate_path,
    path_cost,
    shortcut_paths,
)
from torchplan.planners.sampling import hash_uniform
from torchplan.planners.space import ConfigSpace, space_from_robot

__all__ = ["PRM", "PRMConfig", "PlanResult", "PlanStatus", "plan_batch"]

TIMING_KEYS = (
    "sampling",
    "collision",
    "knn",
    "graph",
    "local_planning",
    "search",
    "smoothing",
    "total",
)


class PlanStatus(enum.IntEnum):
    """Why a query ended the way it did (``PlanResult.status`` holds these codes)."""

    SOLVED = 0
    START_OUT_OF_BOUNDS = 1
    GOAL_OUT_OF_BOUNDS = 2
    START_IN_COLLISION = 3
    GOAL_IN_COLLISION = 4
    NOT_CONNECTED = 5  # no path on the largest roadmap the sample budget allowed
    TIME_LIMIT = 6  # the time limit passed before a path was found


_STATUS_TEXT = {
    PlanStatus.SOLVED: "solved",
    PlanStatus.START_OUT_OF_BOUNDS: "start is outside the configuration space's bounds",
    PlanStatus.GOAL_OUT_OF_BOUNDS: "goal is outside the configuration space's bounds",
    PlanStatus.START_IN_COLLISION: "start is invalid (in collision)",
    PlanStatus.GOAL_IN_COLLISION: "goal is invalid (in collision)",
    PlanStatus.NOT_CONNECTED: "start and goal not connected within the sample budget",
    PlanStatus.TIME_LIMIT: "time limit reached before start and goal were connected",
}


@dataclass(frozen=True)
class PRMConfig:
    """Settings of :class:`PRM` and :func:`plan_batch`. The defaults solve typical problems.

    Attributes:
        num_samples: samples drawn in the first round (>= 1). The paper's piano uses 50,000.
        k: neighbours per milestone (>= 1); also how many milestones a start or goal links to.
        lazy: lazy PRM (check edges only when a path uses them) instead of checking all edges.
        seed: seed of the sampling (samples are a pure function of seed and sample number).
        max_samples: total sample budget over all rounds; None = 32 x num_samples.
        time_limit: seconds per ``plan`` / ``plan_batch`` call (> 0), None for no limit. Checked
            between batches of work, so a call may overrun by one batch; a growth round that
            would not end in time is made smaller (from the last round's cost), so near the
            limit the roadmap depends on timing. With None, results are a pure function of
            the seed.
        knn: "auto" (LSH when available, else exact), "lsh" (``torchplan.knn.LSHIndex``) or
            "exact" (``knn_brute``).
        lsh: an ``LSHConfig`` for the LSH index; None: one table, tiles of 32 queries and
            windows of 64 points (a roadmap needs near neighbours, not exactly the nearest:
            about 0.9 of them at a fraction of the cost of recall 0.95).
        resolution: largest step between checked configurations of a motion, in the space's
            metric; None = the space's own resolution.
        focus_samples: extra samples drawn around each unsolved start and goal in every round
            of a ``plan`` call (0 disables; at most half the round's samples in all), for starts
            and goals in cramped places.
        tree_samples: extra samples per unsolved start and goal in every round after the first,
            grown out of the milestones likely connected to it (by edges checked, or passed by
            the coarse screen) as a batched RRT would: each is a step, log-uniform as for
            ``focus_samples``, from the nearest of those milestones toward a uniform random
            configuration. The connected parts of the roadmap around a start and a goal thus
            reach out of cramped spots (a hand inside a cage) where uniform samples rarely land
            (0 disables; shares the half-round cap).
        lazy_neighbourhood: lazy PRM screens, with each found path, up to this many unknown
            roadmap edges that leave the path's milestones, at 8 x the resolution (0: the path
            alone). The blocked ones are dropped at once, in one batch of checks, instead of
            one search each: far fewer searches where passages are narrow.
        round_iterations: lazy iterations (searches) per roadmap before it grows again (None:
            until no path is left on it). A roadmap without a passage can take thousands of
            searches to prove so, one blocked edge at a time; growing sooner lets new samples
            (``tree_samples``) fill the passage.
        witness_penalty: if > 0, samples invalid everywhere (about a quarter as many as the
            valid ones) are kept as witnesses of blocked space, and an unchecked edge with one
            of its milestone's 4 nearest witnesses inside its ellipse costs
            ``1 + witness_penalty`` times its length in the search, so lazy PRM tries
            likely-free edges first. The roadmap itself is unchanged. Off by default: on
            MotionBenchMaker problems it saved few lazy iterations for the cost of a kNN query
            of every milestone among the witnesses.
        learn_witnesses: with ``witness_penalty > 0``, also make the configurations found in
            collision during lazy checks witnesses. Fewer lazy iterations on most problems,
            more in narrow passages (whose edges all pass near collisions), so off by default.
        shortcut_rounds: rounds of batched shortcutting of found paths (0 disables).
        shortcut_attempts: shortcuts tried per path and round.
        path_resolution: if set, returned paths are densified so that consecutive states are at
            most this far apart (the metric's units); None returns waypoints.
        batch_size: most configurations per call of the validity function (memory bound).
        search: graph search sweeps: "auto" (dense on CUDA, frontier elsewhere), "frontier" or
            "dense".
        search_delta: frontier sweeps expand only queued vertices whose ``cost + heuristic`` is
            within this many mean edge lengths of the smallest (delta-stepping on A*'s key);
            None expands every queued vertex (plain Bellman-Ford sweeps). Costs are exact
            either way; the bucket focuses the search on the goal.
        certify: prove the motions of returned paths collision-free at every point, not only
            at states ``resolution`` apart (``torchplan.planners.certify``: clearances and
            bounds on how fast the robot's spheres move). "auto" (default) certifies when the
            planner is given a ``tp.CollisionChecker`` (or its bound ``is_valid``) whose robot
            and space admit a motion bound (a ``tp.Robot`` in its joint box, or a free flyer in
            its ``SE3Space``) and falls back to the resolution check otherwise (a plain
            validity function); True requires it (an error if impossible); False always uses
            the resolution check.
            Certified motions clear obstacles and self pairs by more than the checker's margin
            (less 10 µm of rounding slack); motions passing within 1 mm of contact beyond the
            margin may be rejected.
    """

    num_samples: int = 4096
    k: int = 15
    lazy: bool = True
    seed: int = 0
    max_samples: int | None = None
    time_limit: float | None = 30.0
    knn: str = "auto"
    lsh: object | None = None
    resolution: float | None = None
    focus_samples: int = 256
    tree_samples: int = 1024
    lazy_neighbourhood: int = 1024
    round_iterations: int | None = 128
    witness_penalty: float = 0.0
    learn_witnesses: bool = False
    shortcut_rounds: int = 12
    shortcut_attempts: int = 16
    path_resolution: float | None = None
    batch_size: int = 32768
    search: str = "auto"
    search_delta: float | None = 2.0
    certify: bool | str = "auto"

    def __post_init__(self) -> None:
        check_positive_int(self.num_samples, "PRMConfig(num_samples)")
        check_positive_int(self.k, "PRMConfig(k)")
        check_positive_int(self.batch_size, "PRMConfig(batch_size)")
        if self.max_samples is not None:
            check_positive_int(self.max_samples, "PRMConfig(max_samples)")
            if self.max_samples < self.num_samples:
                raise InputError(
                    f"PRMConfig(max_samples): expected >= num_samples = {self.num_samples}, got "
                    f"{self.max_samples}"
                )
        wp = self.witness_penalty
        if isinstance(wp, bool) or not isinstance(wp, (int, float)) or not wp >= 0:
            raise InputError(f"PRMConfig(witness_penalty): expected a number >= 0, got {wp!r}")
        if self.round_iterations is not None:
            check_positive_int(self.round_iterations, "PRMConfig(round_iterations)")
        for name in ("time_limit", "resolution", "path_resolution", "search_delta"):
            value = getattr(self, name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
                raise InputError(
                    f"PRMConfig({name}): expected a positive number or None, got {value!r}"
                )
        for name in (
            "focus_samples",
            "tree_samples",
            "lazy_neighbourhood",
            "shortcut_rounds",
            "shortcut_attempts",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise InputError(f"PRMConfig({name}): expected an int >= 0, got {value!r}")
        if self.knn not in ("auto", "lsh", "exact"):
            raise InputError(f"PRMConfig(knn): expected 'auto', 'lsh' or 'exact', got {self.knn!r}")
        if self.search not in ("auto", "frontier", "dense"):
            raise InputError(
                f"PRMConfig(search): expected 'auto', 'frontier' or 'dense', got {self.search!r}"
            )
        if not isinstance(self.learn_witnesses, bool):
            raise InputError(
                f"PRMConfig(learn_witnesses): expected a bool, got {self.learn_witnesses!r}"
            )
        if not (self.certify is True or self.certify is False or self.certify == "auto"):
            raise InputError(
                f"PRMConfig(certify): expected True, False or 'auto', got {self.certify!r}"
            )
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise InputError(f"PRMConfig(seed): expected an int, got {self.seed!r}")

    @property
    def sample_budget(self) -> int:
        return self.max_samples if self.max_samples is not None else 32 * self.num_samples

    def to_dict(self) -> dict:
        """Plain values (the LSH config as a dict), for saving."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        if out["lsh"] is not None and dataclasses.is_dataclass(out["lsh"]):
            out["lsh"] = dataclasses.asdict(out["lsh"])
        return out

    @staticmethod
    def from_dict(values: dict) -> PRMConfig:
        values = dict(values)
        if isinstance(values.get("lsh"), dict):
            from torchplan.knn import LSHConfig

            values["lsh"] = LSHConfig(**values["lsh"])
        return PRMConfig(**values)


@dataclass
class PlanResult:
    """Answers to a batch of queries; ``*batch`` is the queries' batch shape (``()`` for one).

    Attributes:
        success: (*batch) bool.
        path: (*batch, L, dof) states from start to goal, each padded after its ``lengths``
            by repeating its goal (a padded path is still a valid motion); a failed query holds
            its start, length 0.
        cost: (*batch) path length in the space's metric (``inf`` on failure).
        timings: seconds spent in this call by phase: sampling, collision (milestone checks),
            knn (index builds and queries), graph (edge lists and the CSR roadmap),
            local_planning (edge and path checks), search (graph search and path extraction),
            smoothing (shortcuts and densifying), total.
        status: (*batch) int64 :class:`PlanStatus` codes.
        lengths: (*batch) int64 number of states of each path.
        info: counts: rounds, samples, milestones, edges, lazy_iterations, checked_states;
            ``certified``: whether the motions were certified (``PRMConfig.certify``).
    """

    success: torch.Tensor
    path: torch.Tensor
    cost: torch.Tensor
    timings: dict[str, float]
    status: torch.Tensor
    lengths: torch.Tensor
    info: dict = field(default_factory=dict)

    def paths(self) -> list[torch.Tensor]:
        """The paths unpadded, in row-major batch order: a list of (L_i, dof) tensors."""
        flat = self.path.reshape(-1, *self.path.shape[-2:])
        return [flat[i, :n] for i, n in enumerate(self.lengths.reshape(-1).tolist())]

    @property
    def messages(self) -> list[str]:
        """One sentence per query (row-major batch order) saying how it ended."""
        return [_STATUS_TEXT[PlanStatus(int(s))] for s in self.status.reshape(-1).tolist()]

    def __repr__(self) -> str:
        solved = int(self.success.sum())
        total = self.success.numel()
        t = ", ".join(f"{k}={v * 1e3:.1f}ms" for k, v in self.timings.items())
        return f"PlanResult(solved {solved}/{total}, batch {tuple(self.success.shape)}, {t})"


# --- validity functions ---------------------------------------------------------------------


def _is_checker(obj) -> bool:
    return hasattr(obj, "is_valid") and hasattr(obj, "robot")


def _check_validity_output(out, name: str, shape: tuple[int, ...], device) -> torch.Tensor:
    if not isinstance(out, torch.Tensor) or out.dtype != torch.bool or tuple(out.shape) != shape:
        raise InputError(
            f"{name}: the validity function must return a bool tensor of shape {shape}, got "
            f"{describe(out)}"
        )
    if out.device != device:
        raise InputError(
            f"{name}: the validity function returned a tensor on {out.device}, expected {device}"
        )
    return out


class _Validity:
    """Wraps the user's validity into ``validate(q (M, dof), problem (M,) | None) -> (M,)``.

    ``stacked`` validity functions take (P, M, dof) and answer (P, M): one row per world.
    """

    def __init__(self, fn: Callable, num_problems: int, stacked: bool, device, batch_size: int):
        self.fn, self.num_problems, self.stacked = fn, num_problems, stacked
        self.device, self.batch_size = device, batch_size

    def _call(self, q: torch.Tensor) -> torch.Tensor:
        out = self.fn(q)
        return _check_validity_output(out, "validity", tuple(q.shape[:-1]), self.device)

    def __call__(self, q: torch.Tensor, problem: torch.Tensor | None) -> torch.Tensor:
        if not self.stacked:
            return self._call(q)
        p_count, m = self.num_problems, q.shape[0]
        if m == 0:
            return torch.zeros(0, dtype=torch.bool, device=q.device)
        if problem is None:
            raise AssertionError("stacked validity needs the problem of every configuration")
        order = torch.argsort(problem, stable=True)
        pb = problem[order]
        counts = torch.bincount(pb, minlength=p_count)
        width = int(counts.max())
        start = torch.cumsum(counts, 0) - counts
        pos = torch.arange(m, device=q.device) - start[pb]
        packed = q[order[0]].expand(p_count, width, q.shape[1]).clone()  # filler: a real state
        packed[pb, pos] = q[order]
        ok = self._call(packed)[pb, pos]
        out = torch.empty_like(ok)
        out[order] = ok
        return out

    def all_problems(self, q: torch.Tensor) -> torch.Tensor:
        """(M, dof) -> (P, M): validity of every configuration in every problem, in batches."""
        outs = []
        for s in range(0, q.shape[0], self.batch_size):
            part = q[s : s + self.batch_size]
            if self.stacked:
                outs.append(self._call(part.expand(self.num_problems, *part.shape)))
            else:
                outs.append(self._call(part)[None])
        if not outs:
            return torch.zeros(self.num_problems, 0, dtype=torch.bool, device=q.device)
        return torch.cat(outs, 1)


# --- kNN ------------------------------------------------------------------------------------


def _lsh_available() -> bool:
    try:
        from torchplan.knn import LSHIndex  # noqa: F401
    except ImportError:
        return False
    return True


class _Neighbours:
    """kNN over the milestones' embedding: an LSH index or exact brute force."""

    def __init__(self, points: torch.Tensor, method: str, lsh_config):
        self.points = points
        self.method = method
        self.index = None
        if method == "lsh" and points.shape[0] > 0:
            from torchplan.knn import LSHConfig, LSHIndex

            config = lsh_config
            if config is None:
                config = LSHConfig(num_tables=1, tile_size=32, bucket_budget=64)
            self.index = LSHIndex(points, config)

    def all_knn(self, k: int) -> KNNResult:
        n = self.points.shape[0]
        k = min(k, n - 1)
        if k < 1:
            device = self.points.device
            return KNNResult(
                torch.empty(n, 0, dtype=self.points.dtype, device=device),
                torch.empty(n, 0, dtype=torch.int64, device=device),
            )
        if self.index is not None:
            return self.index.all_knn(k)
        return knn_brute(self.points, k)

    def query(self, queries: torch.Tensor, k: int, with_dists: bool = False):
        n = self.points.shape[0]
        if n == 0 or queries.shape[0] == 0:
            idx = torch.full((queries.shape[0], k), -1, dtype=torch.int64, device=queries.device)
            inf = torch.full(idx.shape, float("inf"), dtype=queries.dtype, device=queries.device)
            res = KNNResult(inf, idx)
        elif self.index is not None:
            res = self.index.query(queries, k)
        else:
            res = knn_brute(self.points, k, queries)
        return res if with_dists else res.idx


# --- the roadmap engine ---------------------------------------------------------------------

_UNKNOWN, _VALID, _INVALID = 0, 1, 2
_PROVEN, _SCREENED = 1, 2  # bits of _Roadmaps.proven


class _Timer:
    def __init__(self, timings: dict, device: torch.device):
        self.timings, self.device = timings, device

    def __call__(self, key: str):
        return _Phase(self.timings, key, self.device)


class _Phase:
    def __init__(self, timings, key, device):
        self.timings, self.key, self.device = timings, key, device

    def __enter__(self):
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        self.timings[self.key] = self.timings.get(self.key, 0.0) + time.perf_counter() - self.t0
        return False


class _Roadmaps:
    """Roadmaps of P problems that share samples and kNN candidates (P = 1 for :class:`PRM`).

    Milestones are the samples valid in at least one problem (U of them); ``member[p, u]`` says
    whether milestone u is valid in problem p. Vertex ``p * U + u`` of the block-diagonal graph
    is milestone u in problem p. Undirected edges are stored once as (problem, u < v) with their
    cost and check state (unknown / valid / invalid).
    """

    def __init__(self, space: ConfigSpace, validity: _Validity, config: PRMConfig):
        self.space, self.validity, self.config = space, validity, config
        self.certify = None  # a MotionCertifier, set by the planner when it has a checker
        self.num_problems = validity.num_problems
        self.resolution = config.resolution if config.resolution is not None else space.resolution
        self.method = config.knn
        if self.method == "auto":
            self.method = "lsh" if _lsh_available() else "exact"
        if self.method == "lsh" and not _lsh_available():
            raise InputError("PRMConfig(knn='lsh'): torchplan.knn.LSHIndex is not available")
        device, dtype = space.device, space.dtype
        self.samples_drawn = 0
        self.focus_drawn = 0
        self.grow_rate: float | None = None  # seconds per sample of the last growth
        self.rounds = 0
        self.milestones = torch.empty(0, space.dof, dtype=dtype, device=device)
        self.member = torch.empty(self.num_problems, 0, dtype=torch.bool, device=device)
        self.eu = torch.empty(0, dtype=torch.int64, device=device)
        self.ev = torch.empty(0, dtype=torch.int64, device=device)
        self.ep = torch.empty(0, dtype=torch.int64, device=device)
        self.cost = torch.empty(0, dtype=dtype, device=device)
        self.state = torch.empty(0, dtype=torch.int8, device=device)
        # bit 0 (_PROVEN): a valid edge is certified; with a certifier, non-lazy roadmaps check
        # their edges at the resolution (cheap, early exits) and certify only the edges of
        # found paths. Bit 1 (_SCREENED): an unknown edge passed the lazy coarse screen
        self.proven = torch.empty(0, dtype=torch.int8, device=device)
        self.suspect = torch.empty(0, dtype=torch.int8, device=device)  # witnesses near, <= 3
        self.embed_length = torch.empty(0, dtype=dtype, device=device)
        self.witnesses = torch.empty(0, space.dof, dtype=dtype, device=device)
        self.graph: Graph | None = None
        self.entry_of: torch.Tensor | None = None
        self.neighbours: _Neighbours | None = None
        self.stats = {"states": 0}

    # -- building --

    @property
    def num_milestones(self) -> int:
        """Samples valid in at least one problem (the vertices of each problem's graph)."""
        return self.milestones.shape[0]

    def _candidate_k(self) -> int:
        """kNN candidates per milestone: k, or more when problems keep only part of them."""
        k = self.config.k
        if self.num_problems == 1 or self.num_milestones == 0:
            return k
        frac = float(self.member.float().mean(1).min().clamp(min=1e-3))
        return min(max(k, math.ceil(k / frac)), 4 * k)

    def grow(
        self,
        count: int,
        timer: _Timer,
        deadline: float | None,
        focus: torch.Tensor | None = None,
        trees: tuple[torch.Tensor, torch.Tensor] | None = None,
    ) -> None:
        """Draw ``count`` more samples, keep the valid ones, relink, and (non-lazy) check edges.

        ``focus`` (F, dof): configurations (unsolved starts and goals) around which
        ``config.focus_samples`` extra samples each are drawn, at log-uniform distances from
        twice the resolution to a tenth of the space's diameter: a start or goal in a cramped
        spot then gets milestones it can reach. ``trees``: (nodes (N, dof), tree (N,) int64 in
        [0, F)), the configurations likely connected to each focus row, from which
        ``config.tree_samples`` more each are grown (see :class:`PRMConfig`).
        """
        space, device = self.space, self.space.device
        t0 = time.perf_counter()
        with timer("sampling"):
            index = torch.arange(self.samples_drawn, self.samples_drawn + count, device=device)
            q = space.sample(index, self.config.seed)
            lottery = hash_uniform(self.config.seed, index, 1, stream=13)[:, 0]
            per, per_tree = self.config.focus_samples, self.config.tree_samples
            if trees is None:
                per_tree = 0
            if focus is not None and focus.shape[0] > 0:  # at most half the round's samples
                cap = max(8, count // (2 * focus.shape[0]))
                if per + per_tree > cap:
                    per, per_tree = (
                        cap * per // (per + per_tree),
                        cap * per_tree // (per + per_tree),
                    )
            extra = []
            if focus is not None and focus.shape[0] > 0 and per > 0:
                extra.append(self._focus_samples(focus, per))
            if focus is not None and focus.shape[0] > 0 and per_tree > 0:
                extra.append(self._tree_samples(*trees, focus.shape[0], per_tree))
            for near, near_index in extra:
                q = torch.cat([q, near])
                lottery = torch.cat(
                    [lottery, hash_uniform(self.config.seed, near_index, 1, stream=14)[:, 0]]
                )
        self.samples_drawn += count
        with timer("collision"):
            ok = self.validity.all_problems(q)  # (P, count)
            keep = ok.any(0)
            self.milestones = torch.cat([self.milestones, q[keep]])
            self.member = torch.cat([self.member, ok[:, keep]], 1)
            if self.config.witness_penalty > 0:
                # some samples invalid everywhere stay as witnesses of blocked space: up to a
                # quarter as many as the valid ones, drawn by a counter-based lottery
                share = min(1.0, 0.25 * int(keep.sum()) / max(int((~keep).sum()), 1))
                self.witnesses = torch.cat([self.witnesses, q[~keep & (lottery < share)]])
        self.rounds += 1
        with timer("knn"):
            self.neighbours = _Neighbours(
                space.embed(self.milestones), self.method, self.config.lsh
            )
            kc = self._candidate_k()
            nbr = self.neighbours.all_knn(kc)
        with timer("graph"):
            self._link(nbr.idx, nbr.dists)
        if not self.config.lazy:
            self.check_unknown_edges(timer, deadline)
        with timer("graph"):
            self._build_graph()
        self.grow_rate = (time.perf_counter() - t0) / max(self.samples_drawn, 1)

    def fitting_count(self, deadline: float | None, count: int) -> int:
        """The most samples, up to ``count``, whose growth likely ends before ``deadline``:
        from the last growth's seconds per sample drawn so far, times the samples after this
        one (relinking redoes the kNN of every milestone), with a 1.25x margin."""
        if deadline is None or self.grow_rate is None:
            return count
        avail = (deadline - time.perf_counter()) / (1.25 * self.grow_rate) - self.samples_drawn
        return int(min(max(avail, 0), count))

    def _step_range(self) -> tuple[float, float]:
        """Log of the smallest and largest step of focus and tree samples."""
        return (
            math.log(2.0 * self.resolution),
            math.log(max(0.1 * self.space.extent, 4.0 * self.resolution)),
        )

    def _focus_samples(self, focus: torch.Tensor, per: int) -> tuple[torch.Tensor, torch.Tensor]:
        space, dof = self.space, self.space.dof
        n = focus.shape[0] * per
        index = torch.arange(self.focus_drawn, self.focus_drawn + n, device=focus.device)
        self.focus_drawn += n
        u = hash_uniform(self.config.seed, index, 2 * dof + 1, stream=11, dtype=space.dtype)
        noise = torch.sqrt(-2.0 * torch.log1p(-u[:, :dof])) * torch.cos(2 * math.pi * u[:, dof:-1])
        lo, hi = self._step_range()
        scale = torch.exp(lo + u[:, -1] * (hi - lo))
        return space.perturb(focus.repeat_interleave(per, 0), noise, scale), index

    def _tree_samples(
        self, nodes: torch.Tensor, tree: torch.Tensor, num_trees: int, per: int, cap: int = 512
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``per`` samples per tree: a step from its node nearest a uniform random target
        toward it (nodes (N, dof), tree (N,) in [0, num_trees); at most ``cap`` nodes of a tree,
        drawn by lottery, compete)."""
        space, device = self.space, nodes.device
        n = num_trees * per
        index = torch.arange(self.focus_drawn, self.focus_drawn + n, device=device)
        self.focus_drawn += n
        target = space.sample(index, self.config.seed ^ 0x7E4A5EED)
        # nodes of each tree in a padded (num_trees, width) table, in lottery order
        ticket = hash_uniform(
            self.config.seed,
            torch.arange(tree.numel(), device=device),
            1,
            stream=16,
            dtype=torch.float64,
        )[:, 0]
        order = torch.argsort(tree.to(torch.float64) + ticket)  # by tree, shuffled within
        tree_sorted = tree[order]
        counts = torch.bincount(tree_sorted, minlength=num_trees)
        rank = (
            torch.arange(tree.numel(), device=device)
            - (torch.cumsum(counts, 0) - counts)[tree_sorted]
        )
        keep = rank < cap
        width = max(1, min(cap, int(counts.max())))
        table = torch.full((num_trees, width), -1, dtype=torch.int64, device=device)
        table[tree_sorted[keep], rank[keep]] = order[keep]
        rows = table.repeat_interleave(per, 0)  # (n, width)
        d = space.distance(target[:, None, :], nodes[rows.clamp(min=0)])
        d = d.masked_fill(rows < 0, float("inf"))
        dist, j = d.min(1)
        near = nodes[rows.gather(1, j[:, None]).squeeze(1).clamp(min=0)]
        u = hash_uniform(self.config.seed, index, 1, stream=15, dtype=space.dtype)[:, 0]
        lo, hi = self._step_range()
        step = torch.exp(lo + u * (hi - lo))
        t = (step / dist.clamp(min=1e-12)).clamp(max=1.0)
        return space.interpolate(near, target, t), index

    def components(self, screened: bool = False) -> torch.Tensor:
        """(P * U,) int64 label of each vertex: the smallest vertex joined to it by edges
        known valid (and, with ``screened``, unknown edges that passed the coarse screen);
        min-label propagation with pointer jumping, a host sync per sweep."""
        u_count = self.num_milestones
        label = torch.arange(self.num_problems * u_count, device=self.space.device)
        good = self.state == _VALID
        if screened:
            good |= (self.state == _UNKNOWN) & ((self.proven & _SCREENED) != 0)
        valid = good.nonzero().squeeze(1)
        if valid.numel() == 0:
            return label
        a = self.ep[valid] * u_count + self.eu[valid]
        b = self.ep[valid] * u_count + self.ev[valid]
        while True:
            new = label.clone()
            new.scatter_reduce_(0, a, label[b], "amin")
            new.scatter_reduce_(0, b, label[a], "amin")
            new = new[new]
            if torch.equal(new, label):
                return label
            label = new

    def _link(self, nbr: torch.Tensor, nbr_dist: torch.Tensor) -> None:
        """Edges from the kNN lists (N, kc): per problem the first k candidates valid in it,
        symmetric, deduplicated, merged with the old edges (their states kept).

        An edge is *suspect* when one of its milestone's nearest witnesses lies inside the
        ellipse ``d(u, w) + d(w, v) <= 1.25 d(u, v)`` around it (distances in the kNN
        embedding): it likely crosses blocked space, and the search prices it up.
        """
        n_count, kc = nbr.shape
        device = nbr.device
        k = self.config.k
        self.graph, self.entry_of = None, None  # edge ids change: the old graph is stale
        found = nbr >= 0
        safe = nbr.clamp(min=0)
        if self.num_problems == 1:
            edge = found[None]
        else:
            edge = self.member[:, :, None] & self.member[:, safe] & found[None]  # (P, N, kc)
            edge &= torch.cumsum(edge, -1) <= k
        p, row, col = edge.nonzero(as_tuple=True)
        a, b = row, nbr[row, col]
        if self.config.witness_penalty > 0 and self.witnesses.shape[0] > 0 and kc > 0:
            flag = self._suspects(nbr, nbr_dist)[row, col]
        else:
            flag = torch.zeros_like(a, dtype=torch.bool)
        lo, hi = torch.minimum(a, b), torch.maximum(a, b)
        keys = (p * n_count + lo) * n_count + hi
        old_keys = (self.ep * n_count + self.eu) * n_count + self.ev
        all_keys = torch.cat([old_keys, keys])
        zeros = torch.zeros(keys.shape[0], dtype=torch.int8, device=device)
        all_state = torch.cat([self.state, zeros])
        all_flag = torch.cat([self.suspect, flag.to(torch.int8)])
        all_proven = torch.cat([self.proven, zeros])
        uniq, inverse = torch.unique(all_keys, return_inverse=True)
        state = torch.zeros(uniq.shape[0], dtype=torch.int8, device=device)
        state.scatter_reduce_(0, inverse, all_state, "amax")
        sus = torch.zeros(uniq.shape[0], dtype=torch.int8, device=device)
        sus.scatter_reduce_(0, inverse, all_flag, "amax")
        proven = torch.zeros(uniq.shape[0], dtype=torch.int8, device=device)
        proven.scatter_reduce_(0, inverse, all_proven, "amax")
        self.proven = proven
        self.ep = uniq // (n_count * n_count)
        rest = uniq % (n_count * n_count)
        self.eu, self.ev = rest // n_count, rest % n_count
        self.state, self.suspect = state, sus
        self.cost = self.space.distance(self.milestones[self.eu], self.milestones[self.ev])
        x = self.neighbours.points
        self.embed_length = (x[self.eu] - x[self.ev]).square().sum(-1).sqrt()

    def _suspects(self, nbr: torch.Tensor, nbr_dist: torch.Tensor, slots: int = 4) -> torch.Tensor:
        """(N, kc) bool: candidate edges with one of the ``slots`` nearest witnesses of their
        milestone inside their ellipse."""
        x = self.neighbours.points
        wx = self.space.embed(self.witnesses)
        slots = min(slots, wx.shape[0])
        near = _Neighbours(wx, self.method, self.config.lsh).query(x, slots, with_dists=True)
        n_count, kc = nbr.shape
        safe = nbr.clamp(min=0)
        suspect = torch.zeros(n_count, kc, dtype=torch.bool, device=nbr.device)
        step = max(1, (1 << 24) // max(1, kc * x.shape[1]))
        for a in range(0, n_count, step):  # row chunks bound the (rows, kc, E) block
            rows = slice(a, min(a + step, n_count))
            xv = x[safe[rows]]  # (rows, kc, E)
            for j in range(slots):
                w = near.idx[rows, j]
                xw = wx[w.clamp(min=0)]  # (rows, E)
                d_wv = (xv - xw[:, None, :]).square().sum(-1).sqrt()
                inside = near.dists[rows, j, None] + d_wv <= 1.25 * nbr_dist[rows]
                suspect[rows] |= inside & (w >= 0)[:, None]
        return suspect & (nbr >= 0)

    def _penalty(self, edges: torch.Tensor) -> torch.Tensor:
        """Search-weight factor of edges: (1 + witness_penalty) per witness near them (at most
        three), 1 once they are known valid."""
        count = self.suspect[edges].to(self.cost.dtype).clamp(max=3)
        count = torch.where(self.state[edges] == _VALID, torch.zeros_like(count), count)
        return (1.0 + self.config.witness_penalty) ** count

    def add_witnesses(self, states: torch.Tensor) -> torch.Tensor | None:
        """Configurations found invalid while checking: every unchecked edge with one of them
        inside its ellipse gets dearer. Returns the graph entries whose weight rose."""
        cfg = self.config
        if not cfg.learn_witnesses or cfg.witness_penalty == 0 or states.shape[0] == 0:
            return None
        if self.graph is None:
            return None
        x = self.neighbours.points
        xw = self.space.embed(states[:64])
        d = torch.cdist(x, xw)  # (U, W)
        # only edges with an endpoint within 1.25 x the longest edge can hold a witness
        reach = 1.25 * float(self.embed_length.max()) if self.embed_length.numel() else 0.0
        near = (d < reach).any(1)
        cand = ((near[self.eu] | near[self.ev]) & (self.state == _UNKNOWN)).nonzero().squeeze(1)
        if cand.numel() == 0:
            return None
        eu, ev = self.eu[cand], self.ev[cand]
        inside = ((d[eu] + d[ev]) <= 1.25 * self.embed_length[cand, None]).sum(1)
        hit = (inside > 0) & (self.suspect[cand] < 3)
        edges, inside = cand[hit], inside[hit]
        if edges.numel() == 0:
            return None
        self.suspect[edges] = (self.suspect[edges] + inside.clamp(max=3).to(torch.int8)).clamp(
            max=3
        )
        entries = self.entry_of[edges].reshape(-1)
        ok = entries >= 0
        entries = entries[ok]
        factor = self._penalty(edges).repeat_interleave(2)[ok]
        self.graph.weight[entries] = torch.where(
            torch.isinf(self.graph.weight[entries]),
            self.graph.weight[entries],
            self.cost[edges].repeat_interleave(2)[ok].clamp(min=1e-12) * factor,
        )
        return entries

    def _build_graph(self) -> None:
        """CSR over all problems' vertices, from every edge not known to be blocked."""
        u_count = self.num_milestones
        keep = (self.state != _INVALID).nonzero().squeeze(1)
        base = self.ep[keep] * u_count
        weight = self.cost[keep].clamp(min=1e-12)
        weight = weight * self._penalty(keep)
        graph = graph_from_edges(
            self.num_problems * u_count, base + self.eu[keep], base + self.ev[keep], weight
        )
        graph = graph._replace(edge_id=keep[graph.edge_id])
        entry_of = torch.full((self.state.shape[0], 2), -1, dtype=torch.int64, device=keep.device)
        order = torch.argsort(graph.edge_id, stable=True)
        entry_of[graph.edge_id[order].view(-1, 2)[:, 0]] = order.view(-1, 2)
        self.graph, self.entry_of = graph, entry_of

    def check_edges(self, edges: torch.Tensor, resolution: float, deadline) -> torch.Tensor:
        """(E,) bool: roadmap edges ``edges`` valid at states ``resolution`` apart."""
        return check_motions(
            self.space,
            self.validity,
            self.milestones[self.eu[edges]],
            self.milestones[self.ev[edges]],
            resolution,
            problem=self.ep[edges] if self.validity.stacked else None,
            batch_size=self.config.batch_size,
            deadline=deadline,
            stats=self.stats,
        )

    def check_unknown_edges(self, timer: _Timer, deadline: float | None) -> None:
        todo = (self.state == _UNKNOWN).nonzero().squeeze(1)
        if todo.numel() == 0:
            return
        with timer("local_planning"):
            ok = self.check_edges(todo, self.resolution, deadline)
            self.set_edge_states(todo, ok)  # valid at the resolution; certified when used

    def unproven(self, edges: torch.Tensor) -> torch.Tensor:
        """(n,) bool: valid edges still to be certified (none without a certifier)."""
        if self.certify is None:
            return torch.zeros_like(edges, dtype=torch.bool)
        return (self.state[edges] == _VALID) & ((self.proven[edges] & _PROVEN) == 0)

    def set_edge_states(
        self, edges: torch.Tensor, ok: torch.Tensor, proven: bool = False
    ) -> torch.Tensor | None:
        """Record check results (``proven``: the valid ones are certified); block the graph
        entries of invalid edges and return them."""
        self.state[edges] = torch.where(ok, _VALID, _INVALID).to(torch.int8)
        if proven:
            self.proven[edges[ok]] = _PROVEN
        if self.graph is None:
            return None
        blocked = self.entry_of[edges[~ok]].reshape(-1)
        blocked = blocked[blocked >= 0]
        self.graph.weight[blocked] = float("inf")
        return blocked

    # -- persistence --

    def state_dict(self) -> dict:
        return {
            "samples_drawn": self.samples_drawn,
            "focus_drawn": self.focus_drawn,
            "rounds": self.rounds,
            "milestones": self.milestones,
            "member": self.member,
            "edges": torch.stack([self.ep, self.eu, self.ev]),
            "cost": self.cost,
            "state": self.state,
            "proven": self.proven,
            "suspect": self.suspect,
            "witnesses": self.witnesses,
        }

    def load_state_dict(self, state: dict) -> None:
        device = self.space.device
        self.samples_drawn = int(state["samples_drawn"])
        self.focus_drawn = int(state.get("focus_drawn", 0))
        self.rounds = int(state["rounds"])
        self.milestones = state["milestones"].to(device=device, dtype=self.space.dtype)
        self.member = state["member"].to(device)
        self.ep, self.eu, self.ev = state["edges"].to(device).unbind(0)
        self.cost = state["cost"].to(device=device, dtype=self.space.dtype)
        self.state = state["state"].to(device)
        proven = state.get("proven")
        self.proven = (
            torch.zeros_like(self.state) if proven is None else proven.to(device, torch.int8)
        )
        self.suspect = state["suspect"].to(device)
        self.witnesses = state["witnesses"].to(device=device, dtype=self.space.dtype)
        self.neighbours = _Neighbours(
            self.space.embed(self.milestones), self.method, self.config.lsh
        )
        x = self.neighbours.points
        self.embed_length = (x[self.eu] - x[self.ev]).square().sum(-1).sqrt()
        self._build_graph()


# --- answering queries ----------------------------------------------------------------------


class _Queries:
    """The state of Q = P x B queries while they are answered: connections, status, paths."""

    def __init__(self, maps: _Roadmaps, starts: torch.Tensor, goals: torch.Tensor):
        # starts, goals: (P, B, dof), normalised
        self.maps = maps
        self.starts, self.goals = starts, goals
        p_count, b_count, _ = starts.shape
        device = starts.device
        self.p_count, self.b_count = p_count, b_count
        self.status = torch.full((p_count, b_count), -1, dtype=torch.int64, device=device)
        self.solved_paths: list[tuple[torch.Tensor, torch.Tensor, torch.Tensor]] = []
        self.direct_cost = maps.space.distance(starts, goals)
        self.direct_state = torch.zeros(p_count, b_count, dtype=torch.int8, device=device)
        self.lazy_iterations = 0

    def open(self) -> torch.Tensor:
        return self.status < 0

    def focus(self) -> torch.Tensor:
        """(F, dof) starts and goals of the open queries."""
        open_ = self.open()
        return torch.cat([self.starts[open_], self.goals[open_]])

    def trees(self) -> tuple[torch.Tensor, torch.Tensor] | None:
        """The configurations likely connected to each row of :meth:`focus`: (nodes (N, dof),
        tree (N,) int64 row), the row itself first, then the milestones of the components (of
        edges known valid or passed by the coarse screen) that its links not known blocked
        reach. None before the first connection."""
        maps = self.maps
        focus = self.focus()
        f_count, u_count = focus.shape[0], maps.num_milestones
        if f_count == 0 or u_count == 0 or not hasattr(self, "conn"):
            return None
        device = focus.device
        pp, bb = self.open().nonzero(as_tuple=True)
        rp, rs = torch.cat([pp, pp]), torch.cat([bb, self.b_count + bb])
        links, ok = self.conn[rp, rs], self.conn_state[rp, rs] != _INVALID  # (F, k)
        label = maps.components(screened=True)
        root = label[rp[:, None] * u_count + links.clamp(min=0)]
        owner = torch.full_like(label, -1)
        row = torch.arange(f_count, device=device)[:, None].expand_as(root)
        owner[root[ok]] = row[ok]
        tree = owner[label]
        w = (tree >= 0).nonzero().squeeze(1)
        nodes = torch.cat([focus, maps.milestones[w % u_count]])
        return nodes, torch.cat([torch.arange(f_count, device=device), tree[w]])

    def connect(self, timer: _Timer) -> None:
        """Link every start and goal to k milestones valid in its problem (kNN on the roadmap)."""
        maps, cfg = self.maps, self.maps.config
        p_count, b_count = self.p_count, self.b_count
        k, kc = cfg.k, maps._candidate_k()
        space = maps.space
        with timer("knn"):
            qs = torch.cat([self.starts, self.goals], 1).reshape(-1, space.dof)
            idx = maps.neighbours.query(space.embed(qs), kc)  # (P * 2B, kc)
            idx = idx.reshape(p_count, 2 * b_count, kc)
            if kc > k or not bool(maps.member.all()):  # keep the first k valid in the problem
                ok = (idx >= 0) & maps.member.gather(
                    1, idx.clamp(min=0).reshape(p_count, -1)
                ).reshape(idx.shape)
                ok &= torch.cumsum(ok, -1) <= k
                rank = torch.where(ok, torch.cumsum(ok, -1) - 1, k)  # kept ones first, in order
                slot = torch.full(
                    (p_count, 2 * b_count, k + 1), -1, dtype=torch.int64, device=idx.device
                )
                slot.scatter_(2, rank, torch.where(ok, idx, -1))
                idx = slot[..., :k]
            elif idx.shape[-1] < k:
                pad = torch.full(
                    (*idx.shape[:-1], k - idx.shape[-1]), -1, dtype=torch.int64, device=idx.device
                )
                idx = torch.cat([idx, pad], -1)
        q_all = torch.cat([self.starts, self.goals], 1)
        if maps.num_milestones > 0:
            cost = space.distance(q_all[:, :, None, :], maps.milestones[idx.clamp(min=0)])
            cost = cost.masked_fill(idx < 0, float("inf"))
        else:
            cost = torch.full(idx.shape, float("inf"), dtype=space.dtype, device=idx.device)
        self.conn = idx  # (P, 2B, k) milestone index, -1 none
        self.conn_cost = cost
        self.conn_state = torch.zeros(idx.shape, dtype=torch.int8, device=idx.device)
        self.conn_state[idx < 0] = _INVALID

    def screen_connections(self, timer: _Timer, deadline, coarse: float = 8.0) -> None:
        """Lazy: look at every start/goal link at ``coarse`` x the resolution, drop the blocked.

        A configuration found invalid blocks its link at any resolution, so this only removes
        links that are certainly blocked, at an eighth of the cost of checking them; the links
        that pass stay unknown until a path uses them. It saves the lazy loop from discovering
        a cluttered start's blocked links one search at a time.
        """
        maps = self.maps
        need = (self.conn_state == _UNKNOWN) & self.open().repeat(1, 2)[..., None]
        pp, qq, jj = need.nonzero(as_tuple=True)
        if pp.numel() == 0:
            return
        q_all = torch.cat([self.starts, self.goals], 1)
        with timer("local_planning"):
            ok = check_motions(
                maps.space,
                maps.validity,
                q_all[pp, qq],
                maps.milestones[self.conn[pp, qq, jj]],
                coarse * maps.resolution,
                problem=pp if maps.validity.stacked else None,
                batch_size=maps.config.batch_size,
                deadline=deadline,
                stats=maps.stats,
            )
        self.conn_state[pp[~ok], qq[~ok], jj[~ok]] = _INVALID

    def check_connections(self, timer: _Timer, deadline) -> None:
        """Non-lazy: check every start/goal connection and the direct motions of open queries."""
        maps, space = self.maps, self.maps.space
        open_ = self.open()
        need = (self.conn_state == _UNKNOWN) & open_.repeat(1, 2)[..., None]
        pp, qq, jj = need.nonzero(as_tuple=True)
        q_all = torch.cat([self.starts, self.goals], 1)
        dp, db = ((self.direct_state == _UNKNOWN) & open_).nonzero(as_tuple=True)
        q0 = torch.cat([q_all[pp, qq], self.starts[dp, db]])
        q1 = torch.cat([maps.milestones[self.conn[pp, qq, jj]], self.goals[dp, db]])
        problem = torch.cat([pp, dp])
        with timer("local_planning"):
            ok = check_motions(
                space,
                maps.validity,
                q0,
                q1,
                maps.resolution,
                problem=problem if maps.validity.stacked else None,
                batch_size=maps.config.batch_size,
                deadline=deadline,
                stats=maps.stats,
                certify=maps.certify,
            )
        n = pp.shape[0]
        self.conn_state[pp, qq, jj] = torch.where(ok[:n], _VALID, _INVALID).to(torch.int8)
        self.direct_state[dp, db] = torch.where(ok[n:], _VALID, _INVALID).to(torch.int8)

    def search_round(self, timer: _Timer, deadline, cap: int | None = None) -> torch.Tensor:
        """Lazy iterations on the current roadmap until every open query is solved or cut off,
        or ``cap`` iterations have run.

        Returns the (P, B) mask of open queries that have no path on this roadmap.
        """
        maps, space, cfg = self.maps, self.maps.space, self.maps.config
        p_count, b_count = self.p_count, self.b_count
        u_count = maps.num_milestones
        device = self.starts.device
        inf = float("inf")
        k = self.conn.shape[-1]
        v_count = p_count * u_count
        cut_off = torch.zeros(p_count, b_count, dtype=torch.bool, device=device)
        group = torch.arange(p_count, device=device).repeat_interleave(u_count)
        heuristic = None
        with timer("search"):
            if b_count * v_count <= (1 << 24) and u_count > 0:
                heuristic = space.distance(maps.milestones[None, None], self.goals[:, :, None, :])
                heuristic = heuristic.permute(1, 0, 2).reshape(b_count, v_count)
        vertex = torch.arange(p_count, device=device)[:, None, None] * u_count + self.conn
        vertex = vertex.masked_fill(self.conn < 0, -1)  # (P, 2B, k) graph vertex of each link
        mode = (
            cfg.search
            if cfg.search != "auto"
            else ("dense" if device.type == "cuda" else "frontier")
        )
        search, blocked, raised = None, None, None
        iterations = 0
        while True:
            active = self.open() & ~cut_off  # (P, B)
            if not bool(active.any()):
                break
            if cap is not None and iterations >= cap:
                break  # grow the roadmap before searching on
            iterations += 1
            if deadline is not None and time.perf_counter() > deadline:
                raise BudgetExceeded
            self.lazy_iterations += 1
            with timer("search"):
                usable = self.conn_state != _INVALID
                c = self.conn_cost.masked_fill(~usable, inf)
                sc = c[:, :b_count].masked_fill(~active[..., None], inf)  # (P, B, k)
                tc = c[:, b_count:].masked_fill(~active[..., None], inf)
                direct = self.direct_cost.masked_fill(
                    (self.direct_state == _INVALID) | ~active, inf
                )
                sources = vertex[:, :b_count].permute(1, 0, 2).reshape(b_count, p_count * k)
                source_cost = sc.permute(1, 0, 2).reshape(b_count, p_count * k)
                targets = vertex[:, b_count:].permute(1, 0, 2)  # (B, P, k)
                target_cost = tc.permute(1, 0, 2)
                if v_count > 0 and mode == "dense":
                    res = shortest_paths(
                        maps.graph,
                        sources,
                        source_cost,
                        targets=targets,
                        target_cost=target_cost,
                        direct_cost=direct.T,
                        vertex_group=group,
                        heuristic=heuristic,
                        mode="dense",
                    )
                elif v_count > 0 and search is None:
                    delta = None
                    if cfg.search_delta is not None and maps.cost.numel() > 0:
                        delta = cfg.search_delta * float(maps.cost.mean())
                    search = GraphSearch(
                        maps.graph,
                        sources,
                        source_cost,
                        targets=targets,
                        target_cost=target_cost,
                        direct_cost=direct.T,
                        vertex_group=group,
                        heuristic=heuristic,
                        delta=delta,
                    )
                    res = search.run()
                elif v_count > 0:  # repair the last search: blocked edges, dearer links
                    search.update(
                        blocked,
                        raised=raised,
                        source_cost=source_cost,
                        target_cost=target_cost,
                        direct_cost=direct.T,
                    )
                    res = search.run()
                if v_count > 0:
                    goal_cost, goal_slot = res.goal_cost.T, res.goal_slot.T  # (P, B)
                else:
                    goal_cost = direct
                    goal_slot = torch.full((p_count, b_count), -1, dtype=torch.int64, device=device)
                found = active & torch.isfinite(goal_cost)
                cut_off |= active & ~found
                fp, fb = found.nonzero(as_tuple=True)
                if fp.numel() == 0:
                    continue
                slot = goal_slot[fp, fb]
                via_graph = slot >= 0
                end = torch.where(via_graph, targets[fb, fp, slot.clamp(min=0)], -1)
                if v_count > 0:
                    verts, entries, nv = extract_paths(maps.graph, res.pred, fb, end)
                else:
                    verts = torch.full((fp.numel(), 1), -1, dtype=torch.int64, device=device)
                    entries = verts[:, :0]
                    nv = torch.zeros(fp.numel(), dtype=torch.int64, device=device)
                root = verts[:, 0]
                # which start link leads to the root vertex, and which goal link leaves the end
                s_slot = (vertex[fp, fb] == root[:, None]).to(torch.int64).argmax(-1)
                g_slot = slot.clamp(min=0)
                edge_ids = (
                    torch.where(entries >= 0, maps.graph.edge_id[entries.clamp(min=0)], -1)
                    if v_count > 0
                    else entries
                )
                extra = self._around(verts, edge_ids) if v_count > 0 else None
            with timer("local_planning"):
                blocked, raised = self._check_path(
                    fp, fb, via_graph, s_slot, g_slot, edge_ids, deadline
                )
                near = self._check_around(extra, deadline)
                if near is not None:
                    blocked = near if blocked is None else torch.cat([blocked, near])
            # a path is done when every piece of it is known valid
            g_ok = torch.where(
                via_graph,
                self.conn_state[fp, fb, s_slot] == _VALID,
                self.direct_state[fp, fb] == _VALID,
            )
            g_ok &= torch.where(
                via_graph, self.conn_state[fp, b_count + fb, g_slot] == _VALID, True
            )
            e_ids = edge_ids.clamp(min=0)
            e_ok = (maps.state[e_ids] == _VALID) & ~maps.unproven(e_ids)
            g_ok &= (e_ok | (edge_ids < 0)).all(1)
            if bool(g_ok.any()):
                sel = g_ok.nonzero().squeeze(1)
                self._record(fp[sel], fb[sel], via_graph[sel], verts[sel], nv[sel])
        return cut_off & self.open()

    def _around(self, verts: torch.Tensor, edge_ids: torch.Tensor) -> torch.Tensor | None:
        """Unknown roadmap edges leaving the vertices of found paths (F, W), not on a path;
        at most ``config.lazy_neighbourhood``, those nearest the path starts first."""
        maps = self.maps
        budget = maps.config.lazy_neighbourhood
        if budget <= 0 or verts.numel() == 0:
            return None
        graph = maps.graph
        # path order: column by column, so every path gets its first vertices' edges
        v = verts.T.reshape(-1)
        v = v[v >= 0]
        _, entry = out_entries(graph, v)
        if entry.numel() == 0:
            return None
        eid = graph.edge_id[entry]
        keep = (maps.state[eid] == _UNKNOWN) & ((maps.proven[eid] & _SCREENED) == 0)
        keep &= torch.isfinite(graph.weight[entry])
        eid = eid[keep]
        on_path = edge_ids[edge_ids >= 0]
        if on_path.numel() > 0:
            eid = eid[~torch.isin(eid, on_path)]
        # first occurrence of each edge, in path order
        uniq, inverse = torch.unique(eid, return_inverse=True)
        first = torch.full_like(uniq, eid.numel()).scatter_reduce_(
            0, inverse, torch.arange(eid.numel(), device=eid.device), "amin"
        )
        return uniq[torch.argsort(first)][:budget]

    def _check_around(
        self, extra: torch.Tensor | None, deadline, coarse: float = 8.0
    ) -> torch.Tensor | None:
        """Screen the roadmap edges ``extra`` at ``coarse`` x the resolution: the blocked ones
        are blocked at any resolution; the others stay unknown (checked in full when a path
        uses them) and are not screened again. Returns the graph entries now blocked."""
        maps = self.maps
        if extra is None or extra.numel() == 0:
            return None
        ok = maps.check_edges(extra, coarse * maps.resolution, deadline)
        maps.proven[extra[ok]] |= _SCREENED
        bad = extra[~ok]
        return maps.set_edge_states(bad, torch.zeros_like(bad, dtype=torch.bool))

    def _check_path(
        self, fp, fb, via_graph, s_slot, g_slot, edge_ids, deadline
    ) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        """Check the unknown pieces of the found paths; returns the graph entries now blocked
        and those made dearer by the collisions found."""
        maps, b_count = self.maps, self.b_count
        stacked = maps.validity.stacked
        # start link, goal link (graph paths) or the direct motion, and the roadmap edges
        s_need = via_graph & (self.conn_state[fp, fb, s_slot] == _UNKNOWN)
        g_need = via_graph & (self.conn_state[fp, b_count + fb, g_slot] == _UNKNOWN)
        d_need = ~via_graph & (self.direct_state[fp, fb] == _UNKNOWN)
        # roadmap edges to check, each in the group of the first path that uses it
        owner = torch.arange(edge_ids.shape[0], device=edge_ids.device)[:, None].expand_as(edge_ids)
        used = edge_ids >= 0
        e_all, e_owner = edge_ids[used], owner[used]
        e_uniq, inverse = torch.unique(e_all, return_inverse=True)
        e_group = torch.full_like(e_uniq, edge_ids.shape[0])
        e_group.scatter_reduce_(0, inverse, e_owner, "amin")
        need = (maps.state[e_uniq] == _UNKNOWN) | maps.unproven(e_uniq)
        e_need, e_group = e_uniq[need], e_group[need]
        si, gi, di = (
            s_need.nonzero().squeeze(1),
            g_need.nonzero().squeeze(1),
            d_need.nonzero().squeeze(1),
        )
        m = maps.milestones
        q0 = torch.cat(
            [
                self.starts[fp[si], fb[si]],
                m[self.conn[fp[gi], b_count + fb[gi], g_slot[gi]]],
                self.starts[fp[di], fb[di]],
                m[maps.eu[e_need]],
            ]
        )
        q1 = torch.cat(
            [
                m[self.conn[fp[si], fb[si], s_slot[si]]],
                self.goals[fp[gi], fb[gi]],
                self.goals[fp[di], fb[di]],
                m[maps.ev[e_need]],
            ]
        )
        problem = torch.cat([fp[si], fp[gi], fp[di], maps.ep[e_need]]) if stacked else None
        if q0.shape[0] == 0:
            return None, None
        # a path is given up at its first blocked motion: the rest stays unknown
        group = torch.cat([si, gi, di, e_group])
        if maps.config.learn_witnesses:
            maps.stats["blocked_states"] = []
        ok, decided = check_motion_groups(
            maps.space,
            maps.validity,
            q0,
            q1,
            maps.resolution,
            group,
            problem=problem,
            batch_size=maps.config.batch_size,
            deadline=deadline,
            stats=maps.stats,
            certify=maps.certify,
        )
        state = torch.where(ok, _VALID, _INVALID).to(torch.int8)
        state = torch.where(decided, state, torch.full_like(state, _UNKNOWN))
        ns, ng, nd = si.numel(), gi.numel(), di.numel()
        self.conn_state[fp[si], fb[si], s_slot[si]] = state[:ns]
        self.conn_state[fp[gi], b_count + fb[gi], g_slot[gi]] = state[ns : ns + ng]
        self.direct_state[fp[di], fb[di]] = state[ns + ng : ns + ng + nd]
        rest = slice(ns + ng + nd, None)
        blocked = maps.set_edge_states(
            e_need[decided[rest]], ok[rest][decided[rest]], proven=maps.certify is not None
        )
        found = maps.stats.pop("blocked_states", None)
        raised = maps.add_witnesses(torch.cat(found)) if found else None
        return blocked, raised

    def _record(self, fp, fb, via_graph, verts, nv) -> None:
        """Store the waypoints of solved queries: start, milestones..., goal."""
        m, u_count = self.maps.milestones, self.maps.num_milestones
        nv = torch.where(via_graph, nv, 0)
        length = nv + 2
        width = int(length.max())
        j = torch.arange(width, device=m.device)[None, :]
        mid = verts.clamp(min=0)
        mid = mid % max(u_count, 1)
        states_mid = (
            m[mid] if u_count > 0 else self.starts[fp, fb][:, None, :].expand(-1, mid.shape[1], -1)
        )
        path = self.goals[fp, fb][:, None, :].expand(-1, width, -1).clone()
        path[:, 0] = self.starts[fp, fb]
        take = (j >= 1) & (j <= nv[:, None])
        src = (j - 1).clamp(min=0, max=mid.shape[1] - 1).expand(fp.shape[0], -1)
        gathered = states_mid.gather(1, src[..., None].expand(-1, -1, m.shape[1]))
        path = torch.where(take[..., None], gathered, path)
        self.status[fp, fb] = PlanStatus.SOLVED
        self.solved_paths.append((fp, fb, path, length))

    def finish(self, failure: PlanStatus) -> None:
        self.status[self.open()] = int(failure)


def _broadcast_queries(
    start, goal, space: ConfigSpace, name: str, lead: int
) -> tuple[torch.Tensor, torch.Tensor, tuple]:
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
    return start.expand(shape), goal.expand(shape), tuple(shape[:-1])


def _solve(maps: _Roadmaps, starts: torch.Tensor, goals: torch.Tensor, timings: dict) -> tuple:
    """Answer (P, B, dof) queries on the roadmaps, growing them as needed.

    Returns (status, path, lengths, cost, success, info) with (P, B) leading shapes.
    """
    cfg, space, device = maps.config, maps.space, maps.space.device
    timer = _Timer(timings, device)
    t0 = time.perf_counter()
    deadline = None if cfg.time_limit is None else t0 + cfg.time_limit
    starts, goals = space.normalize(starts.to(space.dtype)), space.normalize(goals.to(space.dtype))
    queries = _Queries(maps, starts, goals)
    p_count, b_count = queries.p_count, queries.b_count
    checked_before = maps.stats["states"]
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
    failure = PlanStatus.NOT_CONNECTED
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
            # the last roadmap (no samples left, or no time to grow again) is searched until
            # no path is left on it
            count = min(maps.samples_drawn, budget)
            last = budget <= 0 or maps.fitting_count(deadline, count) < count
            queries.search_round(timer, deadline, None if last else cfg.round_iterations)
            if not bool(queries.open().any()):
                break
            if budget <= 0:
                break
            if deadline is not None and time.perf_counter() > deadline:
                raise BudgetExceeded
            fit = maps.fitting_count(deadline, count)
            if fit < min(count, 256):
                raise BudgetExceeded  # too little time left to grow the roadmap usefully
            maps.grow(
                fit,
                timer,
                deadline,
                focus=queries.focus(),
                trees=queries.trees(),
            )
    except BudgetExceeded:
        failure = PlanStatus.TIME_LIMIT
        if maps.graph is None or maps.graph.num_vertices != maps.num_problems * maps.num_milestones:
            maps._build_graph()  # a growth step was cut short: keep the roadmap consistent
    queries.finish(failure)

    # assemble the solved paths, shortcut and densify them
    dof = space.dof
    out_len = torch.zeros(p_count, b_count, dtype=torch.int64, device=device)
    if queries.solved_paths:
        width = max(p.shape[1] for _, _, p, _ in queries.solved_paths)
        fp = torch.cat([x[0] for x in queries.solved_paths])
        fb = torch.cat([x[1] for x in queries.solved_paths])
        path = torch.cat([_pad_rows(x[2], x[3], width) for x in queries.solved_paths])
        length = torch.cat([x[3] for x in queries.solved_paths])
        with timer("smoothing"):
            try:
                if cfg.shortcut_rounds > 0:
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
                        deadline=deadline,
                        stats=maps.stats,
                        certify=maps.certify,
                    )
            except BudgetExceeded:
                pass  # the unshortened paths stay valid
            if cfg.path_resolution is not None:
                path, length = interpolate_path(space, path, length, cfg.path_resolution)
        width = path.shape[1]
        out_path = starts[:, :, None, :].expand(p_count, b_count, width, dof).clone()
        out_path[fp, fb] = path
        out_len[fp, fb] = length
    else:
        out_path = starts[:, :, None, :].clone()
    cost = path_cost(space, out_path.reshape(-1, out_path.shape[2], dof), out_len.reshape(-1))
    cost = cost.reshape(p_count, b_count)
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
        "knn": maps.method,
        "certified": maps.certify is not None,
    }
    timings["total"] = timings.get("total", 0.0) + time.perf_counter() - t0
    return queries.status, out_path, out_len, cost, success, info


def _pad_rows(path: torch.Tensor, length: torch.Tensor, width: int) -> torch.Tensor:
    if path.shape[1] == width:
        return path
    j = torch.arange(width, device=path.device)[None, :]
    src = torch.minimum(j, (length[:, None] - 1)).clamp(max=path.shape[1] - 1)
    return path.gather(1, src[..., None].expand(-1, -1, path.shape[2]))


def _timings() -> dict:
    return {key: 0.0 for key in TIMING_KEYS}


def _result(status, path, lengths, cost, success, timings, info, batch, dtype) -> PlanResult:
    """Reshape (P, B, ...) outputs to the caller's batch shape and dtype."""
    return PlanResult(
        success=success.reshape(batch),
        path=path.reshape(*batch, *path.shape[-2:]).to(dtype),
        cost=cost.reshape(batch).to(dtype),
        timings=timings,
        status=status.reshape(batch),
        lengths=lengths.reshape(batch),
        info=info,
    )


# --- public entry points --------------------------------------------------------------------


def _certifier(checker_or_validity, space: ConfigSpace, config: PRMConfig, name: str):
    """The planner's MotionCertifier per ``config.certify``, or None (resolution checks)."""
    if config.certify is False:
        return None
    certifier = None
    checker = checker_or_validity
    owner = getattr(checker, "__self__", None)  # a checker's own bound is_valid counts as it
    if _is_checker(owner) and getattr(checker, "__name__", "") == "is_valid":
        checker = owner
    if _is_checker(checker):
        certifier = MotionCertifier.for_checker(checker, space)
    if certifier is None and config.certify is True:
        raise InputError(
            f"{name}: PRMConfig(certify=True) needs a CollisionChecker whose robot and space "
            f"admit a motion bound (a tp.Robot in its joint box or a free flyer in an SE3Space); "
            f"got {describe(checker_or_validity)} in {space!r}"
        )
    return certifier


def _resolve(checker_or_validity, space: ConfigSpace | None, name: str):
    """(validity function, space) from a CollisionChecker or a function plus a space."""
    if _is_checker(checker_or_validity):
        robot = checker_or_validity.robot
        if space is None:
            space = space_from_robot(robot)
        elif space.dof != robot.dof:
            raise InputError(f"{name}(space): dof {space.dof} differs from the robot's {robot.dof}")
        return checker_or_validity.is_valid, space
    if callable(checker_or_validity):
        if space is None:
            raise InputError(
                f"{name}: a validity function needs a configuration space: pass "
                "space=BoxSpace(...) or SE3Space(...)"
            )
        return checker_or_validity, space
    raise InputError(
        f"{name}: expected a CollisionChecker or a validity function (B, dof) -> (B,) bool, got "
        f"{describe(checker_or_validity)}"
    )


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
        fn, space = _resolve(checker_or_validity, space, "PRM")
        self.config, self.space = config, space
        self._source = checker_or_validity
        self._maps = _Roadmaps(
            space, _Validity(fn, 1, False, space.device, config.batch_size), config
        )
        self._maps.certify = _certifier(checker_or_validity, space, config, "PRM")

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
        certified, see ``PRMConfig.certify``), ``graph`` (CSR :class:`Graph`)."""
        m = self._maps
        return {
            "milestones": m.milestones,
            "edges": torch.stack([m.eu, m.ev], 1),
            "cost": m.cost,
            "state": m.state,
            "proven": (m.proven & _PROVEN).bool(),
            "graph": m.graph,
        }

    def build(self, num_samples: int | None = None) -> dict[str, float]:
        """Draw ``num_samples`` (default ``config.num_samples``) more samples into the roadmap.

        Non-lazy roadmaps check all their new edges here. Returns the timings of the build.
        """
        count = self.config.num_samples if num_samples is None else num_samples
        check_positive_int(count, "PRM.build(num_samples)")
        timings = _timings()
        t0 = time.perf_counter()
        self._maps.grow(count, _Timer(timings, self.device), None)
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
        timings = _timings()
        out = _solve(self._maps, s, g, timings)
        return _result(*out[:5], timings, out[5], batch, dtype)

    def to(self, device=None, dtype=None) -> PRM:
        """A copy of the planner (and its roadmap) on another device / dtype.

        The validity function is shared: it must accept configurations on the new device (move
        a checker with its own ``.to`` and build the planner on it, or pass one that does).
        """
        state = self.state_dict()
        space = self.space.to(device=device, dtype=dtype)
        return PRM.from_state_dict(state, self._source, space=space)

    def state_dict(self) -> dict:
        """The roadmap, the space and the config as tensors and plain values (``torch.save``)."""
        return {
            "format": "torchplan.PRM",
            "version": 1,
            "config": self.config.to_dict(),
            "space": self.space.state_dict(),
            "roadmap": self._maps.state_dict(),
        }

    @classmethod
    def from_state_dict(
        cls,
        state: dict,
        checker_or_validity,
        *,
        config: PRMConfig | None = None,
        space: ConfigSpace | None = None,
    ) -> PRM:
        """Rebuild a planner saved by :meth:`state_dict`, for the same world's validity.

        ``config`` (default: the saved one) may change query settings; ``space`` (default: the
        saved one) may move the planner to another device.
        """
        if not isinstance(state, dict) or state.get("format") != "torchplan.PRM":
            raise InputError("PRM.from_state_dict: not a state saved by PRM.state_dict")
        config = PRMConfig.from_dict(state["config"]) if config is None else config
        space = ConfigSpace.from_state_dict(state["space"]) if space is None else space
        prm = cls(checker_or_validity, config, space=space)
        prm._maps.load_state_dict(state["roadmap"])
        return prm

    def save(self, path) -> None:
        """``torch.save`` the :meth:`state_dict`."""
        torch.save(self.state_dict(), path)

    @classmethod
    def load(cls, path, checker_or_validity, *, config=None, map_location=None) -> PRM:
        """Load a planner saved by :meth:`save` (read with ``weights_only=True``)."""
        state = torch.load(path, map_location=map_location, weights_only=True)
        space = None
        if map_location is not None:
            space = ConfigSpace.from_state_dict(state["space"]).to(device=map_location)
        return cls.from_state_dict(state, checker_or_validity, config=config, space=space)

    def __repr__(self) -> str:
        m = self._maps
        return (
            f"PRM({self.space!r}, milestones={m.num_milestones}, edges={m.state.shape[0]}, "
            f"lazy={self.config.lazy}, knn={m.method})"
        )


def _stacked_checker(problems: Sequence):
    """One ``tp.CollisionChecker`` on the stacked worlds of problems with .robot and .world."""
    import torchplan as tp

    robots = [getattr(p, "robot", None) for p in problems]
    worlds = [getattr(p, "world", None) for p in problems]
    if any(r is None for r in robots) or any(w is None for w in worlds):
        raise InputError(
            "plan_batch(problems): every problem needs a robot and a world; for problems given "
            "by validity functions pass one stacked validity q (P, M, dof) -> (P, M) bool with "
            "starts, goals and space"
        )
    if any(r.dof != robots[0].dof for r in robots):
        raise InputError(
            f"plan_batch(problems): the robots differ in dof: {[r.dof for r in robots]}"
        )
    if not hasattr(tp.World, "stack"):
        raise InputError("plan_batch(problems): tp.World.stack is not available")
    return tp.CollisionChecker(robots[0], tp.World.stack(worlds))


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
    if isinstance(problems, Sequence) and not isinstance(problems, (str, bytes)):
        if len(problems) == 0:
            raise InputError("plan_batch(problems): expected at least one problem, got none")
        if starts is None:
            starts = torch.stack([torch.as_tensor(p.start) for p in problems])
        if goals is None:
            goals = torch.stack([torch.as_tensor(p.goal) for p in problems])
        if space is None:
            space = getattr(problems[0], "space", None)
        problems = _stacked_checker(problems)
    fn, space = _resolve(problems, space, "plan_batch")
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
    validity = _Validity(fn, p_count, True, space.device, config.batch_size)
    maps = _Roadmaps(space, validity, config)
    maps.certify = _certifier(problems, space, config, "plan_batch")
    timings = _timings()
    out = _solve(maps, s, g, timings)
    return _result(*out[:5], timings, out[5], batch, dtype)
