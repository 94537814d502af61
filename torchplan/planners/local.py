"""Local planning: checking many motions at once, shortcutting paths, densifying them.

A *motion* is the space's geodesic from ``q0`` to ``q1``; it is valid when the configurations on
it, spaced at most ``resolution`` apart in the space's metric, all are (the endpoints are checked
by the caller). :func:`check_motions` flattens the (motion, step) pairs of many motions and checks
them coarse to fine: first the steps whose index is a multiple of 8, then of 2, then the rest,
dropping the motions already found blocked before each validity call, so a blocked motion costs a
fraction of its steps (a batch of at most 1024 states is checked in one call instead: there the
call's fixed cost dominates). Validity calls see at most ``batch_size`` configurations.

A *validity* here is ``validate(q (M, dof), problem (M,) int64 or None) -> (M,) bool``: the
planners wrap the user's function (or a checker over stacked worlds) into that form.

A *certifier* (``torchplan.planners.certify.MotionCertifier``), when given, replaces the
resolution check: it proves each accepted motion collision-free at every point (clearances and
bounds on how fast the robot's spheres move), so nothing can hide between checked states.

A motion whose length is not finite, or that would need more than :data:`MAX_STEPS` states at
the resolution, is blocked: what cannot be checked is never called free. The public functions
validate their arguments (``check=False`` skips that, for callers that did already).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Callable
from typing import NamedTuple

import torch

from torchplan._segments import segments
from torchplan.errors import (
    BudgetExceeded,
    InputError,
    check_finite,
    check_positive_int,
    check_tensor,
    describe,
)
from torchplan.planners.sampling import hash_uniform
from torchplan.planners.space import ConfigSpace

__all__ = [
    "MAX_STEPS",
    "BudgetExceeded",
    "check_motion_groups",
    "check_motion_steps",
    "check_motions",
    "interpolate_path",
    "motion_steps",
    "path_cost",
    "shortcut_paths",
]

Validate = Callable[[torch.Tensor, "torch.Tensor | None"], torch.Tensor]
# certify(q0, q1, *, problem, group, batch_size, deadline, stats) -> (valid, decided)
Certify = Callable[..., "tuple[torch.Tensor, torch.Tensor]"]


_ONE_CALL = 1024  # up to this many states, a motion batch is checked in a single call
MAX_STEPS = 1 << 24
"""Most steps of one motion at the resolution; a longer motion is blocked, not checked."""
_MAX_DENSE = 1 << 24  # most states a densified batch of paths may hold


def _steps(space: ConfigSpace, q0, q1, resolution) -> tuple[torch.Tensor, torch.Tensor]:
    """Steps of each motion at the resolution (in [1, MAX_STEPS]) and whether it can be
    checked: a finite length of at most MAX_STEPS steps (NaN and inf lengths cannot)."""
    ratio = space.distance(q0, q1) / resolution
    ok = ratio <= MAX_STEPS  # False for NaN
    n = torch.ceil(ratio.masked_fill(~ok, 1.0)).clamp(min=1).to(torch.int64)
    return n, ok


def _real(value, name: str, *, positive: bool = True) -> float:
    """``value`` as a float if it is a finite real number (> 0 with ``positive``, else >= 0)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{name}: expected a finite number, got {value!r}")
    value = float(value)
    if not (math.isfinite(value) and (value > 0 if positive else value >= 0)):
        expected = "a positive finite number" if positive else "a finite number >= 0"
        raise InputError(f"{name}: expected {expected}, got {value!r}")
    return value


def _count(value, name: str, least: int = 0) -> int:
    """``value`` if it is an int >= ``least``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise InputError(f"{name}: expected an int >= {least}, got {value!r}")
    return value


def _check_states(space, q: object, name: str, lead: tuple) -> torch.Tensor:
    """``q``: a finite floating tensor of shape ``(*lead, dof)`` on the space's device."""
    if not isinstance(space, ConfigSpace):
        raise InputError(f"{name}: expected a ConfigSpace as space, got {describe(space)}")
    states = check_tensor(q, name, shape=(*lead, space.dof), floating=True)
    if states.device != space.device:
        raise InputError(f"{name}: expected a tensor on {space.device}, got {describe(states)}")
    return check_finite(states, name)


def _check_index(x: object, name: str, size: int, upper: int | None) -> torch.Tensor | None:
    """None, or an int64 (size,) tensor with values in [0, upper) (any >= 0 if upper is None)."""
    if x is None:
        return None
    index = check_tensor(x, name, shape=(size,), dtype=torch.int64)
    if index.numel() and (
        int(index.min()) < 0 or (upper is not None and int(index.max()) >= upper)
    ):
        top = "" if upper is None else f", < {upper}"
        got = f"[{int(index.min())}, {int(index.max())}]"
        raise InputError(f"{name}: expected values >= 0{top}, got {got}")
    return index


def _check_motion_args(space, validate, q0, q1, resolution, problem, group, batch_size, name):
    if not callable(validate):
        raise InputError(f"{name}(validate): expected a function, got {describe(validate)}")
    _check_states(space, q0, f"{name}(q0)", ("E",))
    _check_states(space, q1, f"{name}(q1)", (q0.shape[0],))
    _real(resolution, f"{name}(resolution)")
    check_positive_int(batch_size, f"{name}(batch_size)")
    _check_index(problem, f"{name}(problem)", q0.shape[0], None)
    _check_index(group, f"{name}(group)", q0.shape[0], None)


def _check_paths(space, path, lengths, name: str) -> None:
    """Padded paths (Q, L, dof), finite, with lengths (Q,) int64 in [0, L]."""
    _check_states(space, path, f"{name}(path)", ("Q", "L"))
    check_tensor(lengths, f"{name}(lengths)", shape=(path.shape[0],), dtype=torch.int64)
    if lengths.device != path.device:
        raise InputError(
            f"{name}(lengths): expected a tensor on {path.device}, got {describe(lengths)}"
        )
    if lengths.numel() and (int(lengths.min()) < 0 or int(lengths.max()) > path.shape[1]):
        raise InputError(
            f"{name}(lengths): expected values in [0, {path.shape[1]}] (the paths' width), got "
            f"[{int(lengths.min())}, {int(lengths.max())}]"
        )


def check_motions(
    space: ConfigSpace,
    validate: Validate,
    q0: torch.Tensor,
    q1: torch.Tensor,
    resolution: float,
    *,
    problem: torch.Tensor | None = None,
    batch_size: int = 32768,
    deadline: float | None = None,
    stats: dict | None = None,
    certify: Certify | None = None,
    check: bool = True,
) -> torch.Tensor:
    """Whether each motion q0[e] -> q1[e] is valid (endpoints excluded, they are not checked).

    Args:
        space: the configuration space (metric and interpolation).
        validate: ``(M, dof), (M,) or None -> (M,) bool``.
        q0, q1: (E, dof) motion endpoints.
        resolution: largest step between checked configurations, in the metric.
        problem: (E,) int64 problem of each motion (stacked worlds), or None.
        batch_size: most configurations per validity call.
        deadline: ``time.perf_counter()`` value after which :class:`BudgetExceeded` is raised.
        stats: if given, ``stats["states"]`` is increased by the configurations checked, and
            if it holds a list under ``"blocked_states"``, the invalid configurations found are
            appended to it.
        certify: a certifier; then a motion is valid when it is certified (``resolution`` is
            not used, and the endpoints' clearances are part of the certificate).
        check: validate the arguments (InputError naming the bad one); False skips that.

    Returns:
        (E,) bool.
    """
    if check:
        _check_motion_args(
            space, validate, q0, q1, resolution, problem, None, batch_size, "check_motions"
        )
    if certify is not None:
        kw = {"batch_size": batch_size, "deadline": deadline, "stats": stats}
        return certify(q0, q1, problem=problem, **kw)[0]
    valid, _ = _check(
        space, validate, q0, q1, resolution, problem, None, batch_size, deadline, stats
    )
    return valid


def check_motion_groups(
    space: ConfigSpace,
    validate: Validate,
    q0: torch.Tensor,
    q1: torch.Tensor,
    resolution: float,
    group: torch.Tensor,
    *,
    problem: torch.Tensor | None = None,
    batch_size: int = 32768,
    deadline: float | None = None,
    stats: dict | None = None,
    certify: Certify | None = None,
    check: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Like :func:`check_motions`, but a group of motions is given up at its first failure.

    The motions of a path form a group: once one of them is blocked the path is, and checking
    its other motions would only be worth it for later queries. Those are left undecided.

    Args:
        group: (E,) int64 group of each motion.

    Returns:
        valid (E,) bool (checked in full and valid) and decided (E,) bool (found blocked, or
        checked in full); ``decided & ~valid`` is blocked, ``~decided`` unknown.
    """
    if check:
        _check_motion_args(
            space, validate, q0, q1, resolution, problem, group, batch_size, "check_motion_groups"
        )
    if certify is not None:
        kw = {"batch_size": batch_size, "deadline": deadline, "stats": stats}
        return certify(q0, q1, problem=problem, group=group, **kw)
    valid, done = _check(
        space, validate, q0, q1, resolution, problem, group, batch_size, deadline, stats
    )
    return valid & done, done | ~valid


def _states_valid(space, validate, q0, q1, e_sel, step, steps, problem):
    """States ``step`` of ``steps[e]`` along the motions ``e_sel`` and whether each is valid
    (a non-finite state never is)."""
    t = step.to(q0.dtype) / steps[e_sel].to(q0.dtype)
    states = space.interpolate(q0[e_sel], q1[e_sel], t)
    ok = validate(states, None if problem is None else problem[e_sel])
    return states, ok & torch.isfinite(states).all(-1)


def _check(space, validate, q0, q1, resolution, problem, group, batch_size, deadline, stats):
    """Core of the motion checks: returns (no failure found, every step checked) per motion."""
    e_count = q0.shape[0]
    device = q0.device
    # one spare slot at the end of ``valid`` and ``alive`` takes the writes of valid states,
    # so the blocked ones need not be compacted first
    valid_slots = torch.ones(e_count + 1, dtype=torch.bool, device=device)
    valid = valid_slots[:e_count]
    if e_count == 0:
        return valid, valid.clone()
    n, checkable = _steps(space, q0, q1, resolution)
    valid &= checkable  # a motion that cannot be checked is blocked
    inner = torch.where(checkable, n - 1, 0)
    csum = torch.cumsum(inner, 0)
    total = int(csum[-1])
    if total == 0:
        return valid, valid | ~checkable
    seen = torch.zeros(e_count, dtype=torch.int64, device=device)
    alive = None
    if group is not None:
        g_count = int(group.max()) + 1
        alive = torch.ones(g_count + 1, dtype=torch.bool, device=device)
    first = csum - inner  # global offset of each motion's first inner step
    pair_budget = max(8 * batch_size, 1)
    if total <= pair_budget:
        cuts = [0, e_count]
    else:
        marks = torch.arange(pair_budget, total, pair_budget, device=device)
        cuts = sorted({0, *torch.searchsorted(csum, marks, right=True).tolist(), e_count})
    checked = 0
    for a, b in itertools.pairwise(cuts):
        if b <= a:
            continue
        cnt = inner[a:b]
        m = total if len(cuts) == 2 else int(cnt.sum())
        if m == 0:
            continue
        edge = torch.repeat_interleave(torch.arange(a, b, device=device), cnt, output_size=m)
        step = torch.arange(m, device=device) - (first[edge] - first[a]) + 1
        if m <= _ONE_CALL:  # few states: one validity call beats dropping motions early
            order, size = torch.arange(m, device=device), m
        else:
            low = step & (-step)  # lowest set bit: coarse steps first
            order = torch.cat(
                [(low >= 8).nonzero(), ((low == 2) | (low == 4)).nonzero(), (low == 1).nonzero()]
            ).squeeze(1)
            size = batch_size
        for s in range(0, m, size):
            sel = order[s : s + size]
            e_sel = edge[sel]
            keep = valid[e_sel] if alive is None else valid[e_sel] & alive[group[e_sel]]
            live = keep.nonzero().squeeze(1)
            e_sel, st = e_sel[live], step[sel][live]
            if e_sel.numel() == 0:
                continue
            if deadline is not None and time.perf_counter() > deadline:
                raise BudgetExceeded
            states, ok = _states_valid(space, validate, q0, q1, e_sel, st, n, problem)
            valid_slots[torch.where(ok, e_count, e_sel)] = False
            if stats is not None and "blocked_states" in stats:  # where collisions were found
                stats["blocked_states"].append(states[~ok])
            if alive is not None:
                alive[torch.where(ok, g_count, group[e_sel])] = False
            seen.index_add_(0, e_sel, torch.ones_like(e_sel))
            checked += e_sel.numel()
    if stats is not None:
        stats["states"] = stats.get("states", 0) + checked
    return valid, (seen == inner) | ~checkable


def motion_steps(space: ConfigSpace, q0, q1, resolution: float):
    """(E,) steps of each motion at ``resolution`` (in [1, MAX_STEPS]) and (E,) whether it can
    be checked (a finite length of at most MAX_STEPS steps)."""
    return _steps(space, q0, q1, resolution)


def check_motion_steps(
    space: ConfigSpace,
    validate: Validate,
    q0: torch.Tensor,
    q1: torch.Tensor,
    steps: torch.Tensor,
    inner: torch.Tensor,
    total: int,
    *,
    problem: torch.Tensor | None = None,
    batch_size: int = 32768,
    deadline: float | None = None,
    stats: dict | None = None,
) -> torch.Tensor:
    """(E,) bool: the states ``1 .. inner[e]`` of the ``steps[e]`` steps of each motion are valid.

    No host read: the caller gives ``total`` = ``inner.sum()``, which sizes the states, and
    every motion is checked in full (a motion with ``inner`` 0 is valid). Unchecked arguments.
    """
    e_count = q0.shape[0]
    # a spare slot at the end takes the writes of valid states: no mask to compact
    valid_slots = torch.ones(e_count + 1, dtype=torch.bool, device=q0.device)
    if total > 0:
        edge, within = segments(inner, total)
        for s in range(0, total, max(batch_size, 1)):
            if deadline is not None and time.perf_counter() > deadline:
                raise BudgetExceeded
            e_sel = edge[s : s + batch_size]
            step = within[s : s + batch_size] + 1
            _, ok = _states_valid(space, validate, q0, q1, e_sel, step, steps, problem)
            valid_slots[torch.where(ok, e_count, e_sel)] = False
    if stats is not None:
        stats["states"] = stats.get("states", 0) + total
    return valid_slots[:e_count]


def path_cost(
    space: ConfigSpace, path: torch.Tensor, lengths: torch.Tensor, *, check: bool = True
) -> torch.Tensor:
    """Length of padded paths: path (Q, L, dof), lengths (Q,) -> (Q,) (0 for fewer than 2)."""
    if check:
        _check_paths(space, path, lengths, "path_cost")
    if path.shape[1] < 2:
        return torch.zeros(path.shape[0], dtype=path.dtype, device=path.device)
    seg = space.distance(path[:, :-1], path[:, 1:])
    j = torch.arange(path.shape[1] - 1, device=path.device)[None, :]
    return (seg * (j < (lengths[:, None] - 1))).sum(1)


def _pad_to(path: torch.Tensor, lengths: torch.Tensor, width: int) -> torch.Tensor:
    """Repeat each row's last state so that the padded width is ``width``."""
    q, l, dof = path.shape
    j = torch.arange(width, device=path.device)[None, :]
    src = torch.minimum(j, (lengths[:, None] - 1).clamp(min=0)).clamp(max=l - 1)
    return path.gather(1, src[..., None].expand(q, width, dof))


def interpolate_path(
    space: ConfigSpace,
    path: torch.Tensor,
    lengths: torch.Tensor,
    resolution: float,
    *,
    check: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Insert states so that consecutive ones are at most ``resolution`` apart.

    Args:
        path: (Q, L, dof) waypoints, each row padded after ``lengths`` by its last state.
        lengths: (Q,) int64 waypoint counts.
        check: validate the arguments; False skips that.

    Returns:
        (Q, L', dof) densified paths (padded the same way) and their (Q,) lengths. An
        InputError when the result would hold more than 2**24 states (too fine a resolution).
    """
    if check:
        _check_paths(space, path, lengths, "interpolate_path")
        _real(resolution, "interpolate_path(resolution)")
    q, l, dof = path.shape
    if l < 2 or q == 0:
        return path, lengths
    a, b = path[:, :-1], path[:, 1:]
    n, fits = _steps(space, a, b, resolution)
    j = torch.arange(l - 1, device=path.device)[None, :]
    used = j < (lengths[:, None] - 1)
    n = torch.where(used, n, torch.zeros_like(n))  # (Q, L-1)
    # every output state: (row, segment, step within segment), plus each row's final waypoint
    flat_n = n.reshape(-1)
    total = int(torch.where(used & ~fits, _MAX_DENSE + 1, n).sum())
    if total > _MAX_DENSE:
        raise InputError(
            f"interpolate_path(resolution): {resolution!r} would make more than {_MAX_DENSE} "
            "states; pass a coarser resolution"
        )
    new_len = n.sum(1) + (lengths > 0).to(torch.int64)
    width = int(new_len.max())
    seg = torch.repeat_interleave(
        torch.arange(flat_n.numel(), device=path.device), flat_n, output_size=total
    )
    start = torch.cumsum(flat_n, 0) - flat_n
    k = torch.arange(total, device=path.device) - start[seg]
    row, s = seg // (l - 1), seg % (l - 1)
    t = k.to(path.dtype) / flat_n[seg].to(path.dtype)
    states = space.interpolate(a[row, s], b[row, s], t)
    per_row = n.sum(1)
    row_start = torch.cumsum(per_row, 0) - per_row
    pos = torch.arange(total, device=path.device) - row_start[row]
    out = torch.zeros(q, width, dof, dtype=path.dtype, device=path.device)
    out[row, pos] = states
    last = (lengths - 1).clamp(min=0)
    has = lengths > 0
    rows_all = torch.arange(q, device=path.device)
    out[rows_all[has], (new_len - 1)[has]] = path[rows_all[has], last[has]]
    return _pad_to(out, new_len, width), new_len


def _point_at(space, path, seg, i, t):
    """States at fraction t (Q, A) of segments i (Q, A) of padded paths (Q, L, dof)."""
    rows = torch.arange(path.shape[0], device=path.device)[:, None]
    return space.interpolate(path[rows, i], path[rows, i + 1], t)


def shortcut_paths(
    space: ConfigSpace,
    validate: Validate,
    path: torch.Tensor,
    lengths: torch.Tensor,
    resolution: float,
    *,
    problem: torch.Tensor | None = None,
    rounds: int = 24,
    attempts: int = 32,
    seed: int = 0,
    batch_size: int = 32768,
    deadline: float | None = None,
    stats: dict | None = None,
    patience: int = 2,
    min_gain: float = 1e-3,
    coarse: float = 8.0,
    finalists: int = 2,
    certify: Certify | None = None,
    check: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Shorten valid paths by random shortcuts, many attempts checked in one batch per round.

    Each round draws ``attempts`` shortcuts per path and checks all their motions at once; per
    path the valid one that saves the most length is applied. Half the attempts join two random
    waypoints (removing those between, so paths lose vertices), half join two points at random
    arc lengths (cutting corners: the points become new waypoints). Attempts are screened at
    ``coarse`` times the resolution; only the ``finalists`` best survivors per path are checked at
    the full resolution, so a round costs little more than checking two motions. A path stops
    being worked on after ``patience`` rounds in a row that saved less than ``min_gain`` of its
    length.

    Args:
        path: (Q, L, dof) valid paths padded by repeating the last state; lengths (Q,).
        problem: (Q,) int64 problem of each path (stacked worlds) or None.
        certify: a certifier, for certified input paths: the shortcuts are checked at the
            resolution, the shortened paths certified in one batch, and a path whose result is
            not certified falls back to its latest certified version (its input at worst), so
            certified paths stay certified at the cost of one or two certifier calls.
        check: validate the arguments; False skips that.

    Returns:
        The shortened (Q, L', dof) paths (padded the same way) and their (Q,) lengths.
    """
    if check:
        name = "shortcut_paths"
        if not callable(validate):
            raise InputError(f"{name}(validate): expected a function, got {describe(validate)}")
        _check_paths(space, path, lengths, name)
        _real(resolution, f"{name}(resolution)")
        _check_index(problem, f"{name}(problem)", path.shape[0], None)
        for label, value, least in (
            ("rounds", rounds, 0),
            ("attempts", attempts, 0),
            ("patience", patience, 0),
            ("finalists", finalists, 1),
        ):
            _count(value, f"{name}({label})", least)
        if rounds > 1 << 12 or attempts > 1 << 12:
            raise InputError(
                f"{name}: rounds and attempts are at most 4096, got {rounds}, {attempts}"
            )
        if isinstance(seed, bool) or not isinstance(seed, int):
            raise InputError(f"{name}(seed): expected an int, got {seed!r}")
        check_positive_int(batch_size, f"{name}(batch_size)")
        _real(min_gain, f"{name}(min_gain)", positive=False)
        _real(coarse, f"{name}(coarse)")
    q, l, _ = path.shape
    if q == 0 or rounds <= 0 or l < 3:
        return path, lengths
    kw = {"batch_size": batch_size, "deadline": deadline, "stats": stats}
    steps = {"patience": patience, "min_gain": min_gain, "coarse": coarse, "finalists": finalists}
    draw = (rounds, attempts, seed)
    # shortcuts are checked at the resolution; with a certifier the result is certified in
    # one batch, and a path it rejects falls back to its latest certified version
    out, out_len, history = _shortcut_rounds(
        space, validate, path, lengths, resolution, problem, draw, kw, steps, certify is not None
    )
    if certify is None:
        return out, out_len
    ok = _paths_certified(certify, out, out_len, problem, kw)
    if bool(ok.all()):
        return out, out_len
    bad = (~ok).nonzero().squeeze(1)
    versions = [(path, lengths), *history[:-1]]  # the input and every round's result but the last
    width = max(v[0].shape[1] for v in versions)
    v_path = torch.stack([_pad_to(v[0][bad], v[1][bad], width) for v in versions])  # (V, B, W, d)
    v_len = torch.stack([v[1][bad] for v in versions])  # (V, B)
    n_v, n_b = v_len.shape
    v_ok = _paths_certified(
        certify,
        v_path.reshape(n_v * n_b, width, -1),
        v_len.reshape(-1),
        None if problem is None else problem[bad].repeat(n_v),
        kw,
    ).view(n_v, n_b)
    v_ok[0] = True  # the input stands when no shortened version is certified
    latest = (torch.arange(n_v, device=path.device)[:, None] * v_ok).amax(0)  # (B,)
    cols = torch.arange(n_b, device=path.device)
    width = max(width, out.shape[1])
    out = _pad_to(out, out_len, width)
    out[bad] = _pad_to(v_path[latest, cols], v_len[latest, cols], width)
    out_len[bad] = v_len[latest, cols]
    return out[:, : int(out_len.max())], out_len


def _paths_certified(certify, path, lengths, problem, kw) -> torch.Tensor:
    """(Q,) bool: every segment of each padded path (Q, L, dof) is certified."""
    q, l = path.shape[:2]
    j = torch.arange(l - 1, device=path.device)[None, :]
    row, seg = (j < (lengths[:, None] - 1)).nonzero(as_tuple=True)
    ok = torch.ones(q, dtype=torch.bool, device=path.device)
    if row.numel() == 0:
        return ok
    valid = certify(
        path[row, seg], path[row, seg + 1], problem=None if problem is None else problem[row], **kw
    )[0]
    return ok.index_put_((row[~valid],), torch.zeros_like(row[~valid], dtype=torch.bool))


def _shortcut_rounds(
    space, validate, path, lengths, resolution, problem, draw, kw, steps, keep: bool
):
    """The rounds of :func:`shortcut_paths` (``draw``: rounds, attempts, seed), shortcuts
    checked at the resolution. Returns the paths, their lengths and, with ``keep``, the
    (paths, lengths) after each round that changed them."""
    rounds, attempts, seed = draw
    q, l, _ = path.shape
    device, dtype = path.device, path.dtype
    width = l + rounds  # a corner cut adds at most one waypoint
    path = _pad_to(path, lengths, width)
    counter = torch.arange(q * attempts, device=device)
    snapped = (torch.arange(attempts, device=device) % 2 == 0)[None, :]
    stale = torch.zeros(q, dtype=torch.int64, device=device)
    history = []
    for rnd in range(rounds):
        u = hash_uniform(seed, counter + rnd * q * attempts, 3, stream=7, dtype=dtype)
        tries = _draw_shortcuts(space, path, lengths, u.reshape(q, attempts, 3), snapped)
        cand = (tries.useful & (stale < steps["patience"])[:, None]).nonzero()
        if cand.shape[0] == 0:
            break
        best_gain, best = _best_valid_shortcuts(
            space,
            validate,
            tries,
            cand,
            resolution,
            problem=problem,
            coarse=steps["coarse"],
            finalists=steps["finalists"],
            certify=None,
            kw=kw,
        )
        apply = best_gain > 0
        small = best_gain <= steps["min_gain"] * tries.total[:, 0]
        stale = torch.where(small, stale + 1, torch.zeros_like(stale))
        if not bool(apply.any()):
            continue
        path, lengths = _apply_shortcuts(path, lengths, tries, best, apply)
        if keep:
            history.append((path, lengths))
    l_max = int(lengths.max())
    return path[:, :l_max], lengths, history


class _Shortcuts(NamedTuple):
    """Shortcut attempts (Q, A): from fraction ``t1`` of segment ``i1`` (state ``p1``) to
    fraction ``t2`` of segment ``i2`` (``p2``), the length each would save, whether it is worth
    checking, and each path's ``total`` (Q, 1) length."""

    i1: torch.Tensor
    i2: torch.Tensor
    t1: torch.Tensor
    t2: torch.Tensor
    p1: torch.Tensor
    p2: torch.Tensor
    saving: torch.Tensor
    useful: torch.Tensor
    total: torch.Tensor


def _draw_shortcuts(space, path, lengths, u, snapped) -> _Shortcuts:
    """Attempts from uniform numbers u (Q, A, 3): waypoint shortcuts where ``snapped`` (1, A),
    corner cuts elsewhere."""
    q, width = path.shape[:2]
    device, dtype = path.device, path.dtype
    pos = torch.arange(width, device=device)[None, :]
    seg = space.distance(path[:, :-1], path[:, 1:])  # (Q, W-1)
    seg = seg * (pos[:, :-1] < (lengths[:, None] - 1))
    cum = torch.cat([torch.zeros(q, 1, dtype=dtype, device=device), seg.cumsum(1)], 1)
    total = cum[:, -1:]
    n_seg = (lengths - 1).clamp(min=1)[:, None]  # (Q, 1)
    # waypoint shortcuts: segments a and b - 1 with a + 2 <= b (waypoint indices)
    a = (u[..., 0] * (n_seg - 1).clamp(min=1)).long().minimum(n_seg - 1)
    b = a + 2 + (u[..., 1] * (n_seg - a - 1).clamp(min=0)).long()
    # corner cuts: two arc lengths, their segments and fractions
    s1 = torch.minimum(u[..., 0], u[..., 2]) * total
    s2 = torch.maximum(u[..., 0], u[..., 2]) * total
    top = (lengths - 2).clamp(min=0)[:, None]
    c1 = (torch.searchsorted(cum, s1, right=True) - 1).clamp(min=0).minimum(top)
    c2 = (torch.searchsorted(cum, s2, right=True) - 1).clamp(min=0).minimum(top)
    f1 = ((s1 - cum.gather(1, c1)) / seg.gather(1, c1).clamp(min=1e-12)).clamp(0, 1)
    f2 = ((s2 - cum.gather(1, c2)) / seg.gather(1, c2).clamp(min=1e-12)).clamp(0, 1)
    i1 = torch.where(snapped, a, c1)
    i2 = torch.where(snapped, (b - 1).minimum(top), c2)
    t1 = torch.where(snapped, torch.zeros_like(f1), f1)
    t2 = torch.where(snapped, torch.ones_like(f2), f2)
    p1 = _point_at(space, path, seg, i1, t1)
    p2 = _point_at(space, path, seg, i2, t2)
    along = (cum.gather(1, i2) + t2 * seg.gather(1, i2)) - (
        cum.gather(1, i1) + t1 * seg.gather(1, i1)
    )
    saving = along - space.distance(p1, p2)
    useful = (i2 > i1) & (saving > 1e-6 * total.clamp(min=1e-12))
    useful &= ~snapped | (b <= n_seg)
    return _Shortcuts(i1, i2, t1, t2, p1, p2, saving, useful, total)


def _best_valid_shortcuts(
    space, validate, tries: _Shortcuts, cand, resolution, *, problem, coarse, finalists, certify, kw
) -> tuple[torch.Tensor, torch.Tensor]:
    """Screen the candidate attempts ``cand`` (N, 2) (path, attempt) at ``coarse`` x the
    resolution, check each path's ``finalists`` best survivors in full; returns per path the
    best valid saving (-1 if none) and its attempt."""
    q, attempts = tries.saving.shape
    p1, p2, saving = tries.p1, tries.p2, tries.saving
    cq, ca = cand[:, 0], cand[:, 1]
    ok = check_motions(
        space,
        validate,
        p1[cq, ca],
        p2[cq, ca],
        coarse * resolution,
        problem=None if problem is None else problem[cq],
        check=False,
        **kw,
    )
    gain = torch.full((q, attempts), -1.0, dtype=saving.dtype, device=saving.device)
    gain[cq[ok], ca[ok]] = saving[cq[ok], ca[ok]]
    top_gain, top = gain.topk(min(finalists, attempts), dim=1)
    fq, fj = (top_gain > 0).nonzero(as_tuple=True)
    fa = top[fq, fj]
    ok = check_motions(
        space,
        validate,
        p1[fq, fa],
        p2[fq, fa],
        resolution,
        problem=None if problem is None else problem[fq],
        certify=certify,
        check=False,
        **kw,
    )
    gain = torch.full((q, attempts), -1.0, dtype=saving.dtype, device=saving.device)
    gain[fq[ok], fa[ok]] = saving[fq[ok], fa[ok]]
    return gain.max(1)


def _apply_shortcuts(path, lengths, tries: _Shortcuts, best, apply):
    """Paths with attempt ``best`` (Q,) applied where ``apply`` (Q,): waypoints up to the
    first point, the points themselves (those inside a segment), the waypoints after the
    second."""
    q, width, dof = path.shape
    pos = torch.arange(width, device=path.device)[None, :]
    rows = torch.arange(q, device=path.device)
    pick = best[:, None]
    b1, b2 = tries.i1.gather(1, pick), tries.i2.gather(1, pick)  # (Q, 1)
    ins1 = (tries.t1.gather(1, pick) > 0).long()
    ins2 = (tries.t2.gather(1, pick) < 1).long()
    # new row: w[0..b1], p1 (if inside a segment), p2 (likewise), w[b2+1..]
    head = b1 + 1 + ins1 + ins2
    src = torch.where(pos <= b1, pos, pos - head + b2 + 1).clamp(0, width - 1)
    new = path.gather(1, src[..., None].expand(q, width, dof))
    q1, q2 = tries.p1[rows, best], tries.p2[rows, best]
    new = torch.where((pos == b1 + 1)[..., None] & (ins1 > 0)[..., None], q1[:, None], new)
    at2 = (pos == b1 + 1 + ins1) & (ins2 > 0)
    new = torch.where(at2[..., None], q2[:, None], new)
    new_len = (head + lengths[:, None] - b2 - 1)[:, 0]
    new = _pad_to(new, new_len, width)
    path = torch.where(apply[:, None, None], new, path)
    lengths = torch.where(apply, new_len, lengths)
    return path, lengths
