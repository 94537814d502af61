"""Settings and results of :class:`~torchplan.planners.PRM` and :func:`plan_batch`.

:class:`PRMConfig` holds every setting (frozen, validated on construction, saved with a roadmap
by ``to_dict`` / ``from_dict``); :class:`PlanResult` holds the answers to a batch of queries and
:class:`PlanStatus` why each ended as it did. :class:`PhaseTimer` adds the seconds of each phase
of a call to the result's ``timings``.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import math
import time
import warnings
from dataclasses import dataclass, field

import torch

from torchplan.errors import InputError, check_positive_int
from torchplan.knn import LSHConfig

__all__ = ["TIMING_KEYS", "PRMConfig", "PhaseTimer", "PlanResult", "PlanStatus", "new_timings"]

# PlanResult.timings keys: the paper's Table I phases in its order, then ours, then the total
TIMING_KEYS = (
    "sampling",
    "collision",
    "knn",
    "local_planning",
    "search",
    "graph",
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


STATUS_TEXT = {
    PlanStatus.SOLVED: "solved",
    PlanStatus.START_OUT_OF_BOUNDS: "start is outside the configuration space's bounds",
    PlanStatus.GOAL_OUT_OF_BOUNDS: "goal is outside the configuration space's bounds",
    PlanStatus.START_IN_COLLISION: "start is invalid (in collision)",
    PlanStatus.GOAL_IN_COLLISION: "goal is invalid (in collision)",
    PlanStatus.NOT_CONNECTED: "start and goal not connected within the sample budget",
    PlanStatus.TIME_LIMIT: "time limit reached before start and goal were connected",
}

_KNN_METHODS = ("auto", "lsh", "exact")


@dataclass(frozen=True)
class PRMConfig:
    """Settings of :class:`PRM` and :func:`plan_batch`. The defaults solve typical problems.

    Every setting is validated on construction (an InputError naming it): counts are ints
    within bounds that keep per-call tensors sane (``k`` <= 4096, shortcut rounds and
    attempts <= 4096, sample counts < 2**40), lengths and times positive finite numbers.

    Attributes:
        num_samples: samples drawn in the first round (>= 1). The paper's piano uses 50,000.
        k: neighbours per milestone (>= 1); also how many milestones a start or goal links to.
        lazy: bool; lazy PRM (check edges only when a path uses them) instead of checking all
            edges.
        seed: seed of the sampling (samples are a pure function of seed and sample number).
        max_samples: total sample budget over all rounds; None = 32 x num_samples.
        time_limit: seconds per ``plan`` / ``plan_batch`` call (> 0), None for no limit. It
            only cuts a call short: checked between batches of work (a call may overrun by one
            batch, or by one growth round's sampling, collision and kNN work), it ends the call
            with ``TIME_LIMIT`` (paths found by then are kept, their smoothing may be cut).
            Rounds are sized by ``num_samples`` and ``max_samples`` alone, so a call that ends
            in time gives the same answer for a seed with or without a limit.
        knn: how milestones find their neighbours: "exact" (``knn_brute``), "lsh"
            (``torchplan.knn.LSHIndex`` with one table, tiles of 32 queries and windows of 64
            points: a roadmap needs near neighbours, not exactly the nearest), "auto" (an
            exact blocked search up to 6,000 milestones, where it is cheaper than building an
            index, and "lsh" beyond), or an ``LSHConfig``: LSH with that config. The old ``lsh=``
            keyword (an ``LSHConfig``) still works for one release and warns, and reading
            ``config.lsh`` gives :attr:`lsh_config`, with a warning.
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
            one search each, which matters where passages are narrow.
        round_iterations: lazy iterations (searches) per roadmap before it grows again (None:
            until no path is left on it). Proving that a roadmap has no passage takes one
            search per blocked edge; growing sooner lets new samples (``tree_samples``) fill
            the passage.
        witness_penalty: if > 0, samples invalid everywhere (about a quarter as many as the
            valid ones) are kept as witnesses of blocked space, and an unchecked edge with one
            of its milestone's 4 nearest witnesses inside its ellipse costs
            ``1 + witness_penalty`` times its length in the search, so lazy PRM tries
            likely-free edges first. The roadmap itself is unchanged. Off by default: it costs
            a kNN query of every milestone among the witnesses.
        learn_witnesses: with ``witness_penalty > 0``, also make the configurations found in
            collision during lazy checks witnesses. Off by default: in a narrow passage every
            edge passes near collisions, so learnt witnesses price up the passage itself.
        shortcut_rounds: rounds of batched shortcutting of found paths (0 disables).
        shortcut_attempts: shortcuts tried per path and round.
        path_resolution: if set, returned paths are densified so that consecutive states are at
            most this far apart (the metric's units); None returns waypoints.
        batch_size: most configurations per call of the validity function (memory bound).
        search: graph search sweeps: "auto" (dense on CUDA, frontier elsewhere), "frontier" or
            "dense". Dense lazy rounds read the device once per lazy iteration and a few times
            per round (no per-path or per-sweep reads): the choice for a GPU; frontier
            searches do less work, reading the frontier every sweep: the choice for a CPU.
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
    knn: str | LSHConfig = "auto"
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
        for name, upper in _INT_LIMITS.items():
            check_positive_int(getattr(self, name), f"PRMConfig({name})", upper=upper)
        if self.max_samples is not None:
            check_positive_int(self.max_samples, "PRMConfig(max_samples)", upper=_MAX_COUNT)
            if self.max_samples < self.num_samples:
                raise InputError(
                    f"PRMConfig(max_samples): expected >= num_samples = {self.num_samples}, got "
                    f"{self.max_samples}"
                )
        wp = self.witness_penalty
        if not _is_real(wp) or not 0 <= wp <= 1e6:
            raise InputError(
                f"PRMConfig(witness_penalty): expected a number in [0, 1e6], got {wp!r}"
            )
        if self.round_iterations is not None:
            check_positive_int(
                self.round_iterations, "PRMConfig(round_iterations)", upper=_MAX_COUNT
            )
        for name in ("time_limit", "resolution", "path_resolution", "search_delta"):
            value = getattr(self, name)
            if value is None:
                continue
            if not _is_real(value) or not (math.isfinite(value) and value > 0):
                raise InputError(
                    f"PRMConfig({name}): expected a positive finite number or None, got {value!r}"
                )
        for name, upper in _COUNT_LIMITS.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= upper:
                raise InputError(
                    f"PRMConfig({name}): expected an int in [0, {upper}], got {value!r}"
                )
        if not isinstance(self.knn, LSHConfig) and not (
            isinstance(self.knn, str) and self.knn in _KNN_METHODS
        ):
            raise InputError(
                f"PRMConfig(knn): expected 'auto', 'lsh', 'exact' or an LSHConfig, got {self.knn!r}"
            )
        if not isinstance(self.search, str) or self.search not in ("auto", "frontier", "dense"):
            raise InputError(
                f"PRMConfig(search): expected 'auto', 'frontier' or 'dense', got {self.search!r}"
            )
        for name in ("lazy", "learn_witnesses"):
            if not isinstance(getattr(self, name), bool):
                raise InputError(f"PRMConfig({name}): expected a bool, got {getattr(self, name)!r}")
        if not (self.certify is True or self.certify is False or self.certify == "auto"):
            raise InputError(
                f"PRMConfig(certify): expected True, False or 'auto', got {self.certify!r}"
            )
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise InputError(f"PRMConfig(seed): expected an int, got {self.seed!r}")

    @property
    def sample_budget(self) -> int:
        return self.max_samples if self.max_samples is not None else 32 * self.num_samples

    @property
    def knn_method(self) -> str:
        """ "auto", "lsh" or "exact": how the roadmap finds neighbours (an ``LSHConfig``
        means LSH)."""
        if isinstance(self.knn, LSHConfig):
            return "lsh"
        return self.knn

    @property
    def lsh_config(self) -> LSHConfig | None:
        """The ``LSHConfig`` given in ``knn``, or None (the roadmap's default LSH settings)."""
        return self.knn if isinstance(self.knn, LSHConfig) else None

    @property
    def lsh(self) -> LSHConfig | None:
        """Deprecated: the ``LSHConfig`` given in ``knn`` (see :attr:`lsh_config`), or None."""
        warnings.warn(
            "PRMConfig.lsh is deprecated: read PRMConfig.lsh_config (the LSHConfig in knn)",
            DeprecationWarning,
            stacklevel=2,
        )
        return self.lsh_config

    def to_dict(self) -> dict:
        """Plain values (an ``LSHConfig`` in ``knn`` as a dict), for saving."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        if isinstance(out["knn"], LSHConfig):
            out["knn"] = dataclasses.asdict(out["knn"])
        return out

    @staticmethod
    def from_dict(values: dict) -> PRMConfig:
        """The config saved by :meth:`to_dict`; also reads dicts saved with the old ``lsh``."""
        values = dict(values)
        if isinstance(values.get("knn"), dict):
            values["knn"] = LSHConfig(**values["knn"])
        lsh = values.pop("lsh", None)
        if isinstance(lsh, dict):
            lsh = LSHConfig(**lsh)
        if lsh is not None and values.get("knn", "auto") != "exact":
            values["knn"] = lsh  # the saved config's LSH settings, without a warning
        return PRMConfig(**values)


def _is_real(value: object) -> bool:
    """A plain real number (int or float, not bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


_MAX_COUNT = 1 << 40  # sample numbers and counts stay far inside int64 arithmetic
# upper bounds of the positive int settings: sizes of per-call tensors grow with them
_INT_LIMITS = {"num_samples": _MAX_COUNT, "k": 1 << 12, "batch_size": 1 << 31}
_COUNT_LIMITS = {
    "focus_samples": 1 << 24,
    "tree_samples": 1 << 24,
    "lazy_neighbourhood": 1 << 24,
    "shortcut_rounds": 1 << 12,
    "shortcut_attempts": 1 << 12,
}
_DATACLASS_INIT = PRMConfig.__init__
_KNN_POSITION = [f.name for f in dataclasses.fields(PRMConfig)].index("knn")


@functools.wraps(_DATACLASS_INIT)
def _init_with_lsh(self, *args, lsh: LSHConfig | None = None, **kwargs) -> None:
    """The dataclass's ``__init__``, also taking the deprecated ``lsh=`` keyword (folded into
    ``knn``); ``lsh`` is no field, so ``dataclasses.replace`` never passes it on."""
    if lsh is not None:
        if len(args) > _KNN_POSITION:
            args = (
                *args[:_KNN_POSITION],
                _fold_lsh(args[_KNN_POSITION], lsh),
                *args[_KNN_POSITION + 1 :],
            )
        else:
            kwargs["knn"] = _fold_lsh(kwargs.get("knn", "auto"), lsh)
    _DATACLASS_INIT(self, *args, **kwargs)


PRMConfig.__init__ = _init_with_lsh


def _fold_lsh(knn: object, lsh: object) -> object:
    """``knn`` given the deprecated ``lsh=`` keyword: an LSHConfig means LSH with it."""
    warnings.warn(
        "PRMConfig(lsh=...) is deprecated: pass the LSHConfig as PRMConfig(knn=...)",
        DeprecationWarning,
        stacklevel=3,
    )
    if not isinstance(lsh, LSHConfig):
        raise InputError(f"PRMConfig(lsh): expected an LSHConfig or None, got {lsh!r}")
    if isinstance(knn, LSHConfig):
        raise InputError("PRMConfig: pass the LSHConfig as knn only, not also as lsh")
    # "exact" never used the LSH settings; a bad knn is left for the check that names it
    return lsh if knn in ("auto", "lsh") else knn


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
        return [STATUS_TEXT[PlanStatus(int(s))] for s in self.status.reshape(-1).tolist()]

    def __repr__(self) -> str:
        solved = int(self.success.sum())
        total = self.success.numel()
        t = ", ".join(f"{k}={v * 1e3:.1f}ms" for k, v in self.timings.items())
        return f"PlanResult(solved {solved}/{total}, batch {tuple(self.success.shape)}, {t})"


def new_timings() -> dict[str, float]:
    """Zero seconds for every phase of :data:`TIMING_KEYS`."""
    return {key: 0.0 for key in TIMING_KEYS}


class PhaseTimer:
    """``with timer("knn"): ...`` adds the block's seconds to ``timings["knn"]``.

    On CUDA the block ends with a synchronize, so its seconds include the kernels it queued.
    """

    def __init__(self, timings: dict, device: torch.device):
        self.timings, self.device = timings, device

    def __call__(self, key: str) -> _Phase:
        return _Phase(self.timings, key, self.device)


class _Phase:
    def __init__(self, timings: dict, key: str, device: torch.device):
        self.timings, self.key, self.device = timings, key, device

    def __enter__(self) -> _Phase:
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc) -> bool:
        if self.device.type == "cuda":
            torch.cuda.synchronize(self.device)
        self.timings[self.key] = self.timings.get(self.key, 0.0) + time.perf_counter() - self.t0
        return False
