"""Which sphere pairs to test for self-collision.

Links joined by fixed (or frozen) joints form one rigid **body**. A pair of links is tested
unless it is

* **rigid**: both links are on the same body; their relative pose never changes, so a
  collision between them is meaningless (always skipped);
* disabled by the **SRDF** (``<disable_collisions>``), when one is given; otherwise, following
  the MoveIt setup assistant's rule,
* **adjacent**: their bodies are joined by one moving joint, or by a chain of them through
  bodies without geometry (so a gripper fixed to the last arm link is adjacent to the link
  before it, as that arm link is);
* **never**: no sphere of one touches a sphere of the other over ``num_samples`` random
  configurations (uniform within the joint limits, seeded, so the result is deterministic);
* **always**: they touch in at least ``always_fraction`` of those configurations. A pair that
  always collides would make every configuration invalid, so it is skipped with an SRDF too
  (an SRDF that forgot such a pair is a modelling slip, not a robot that cannot move), and
  reported: a warning and a ``torchplan`` log line name every such pair.

Every sphere pair of a tested link pair is then listed, once, as ``(i, j)`` with ``i < j``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from torchplan.errors import InputError
from torchplan.robot._warn import warn_user

__all__ = ["SelfCollisionPairs", "compute_self_collision_pairs"]

REASONS = ("rigid", "srdf", "adjacent", "never", "always")


class SelfCollisionPairs:
    """Result: sphere pairs ``(P, 2)`` int64 and the reason each skipped link pair was skipped.

    Attributes:
        pairs: (P, 2) int64 sphere indices, ``pairs[:, 0] < pairs[:, 1]``.
        link_pairs: the tested link pairs as (name, name), in link order.
        skipped: {(name, name): reason} with reason in "rigid", "srdf", "adjacent", "never",
            "always".
        contact_fraction: {(name, name): fraction of the random configurations in which the
            two links' spheres touch}, for every link pair the sampling rule looked at
            (empty when no sampling ran).
    """

    def __init__(self, pairs, link_pairs, skipped, contact_fraction=None):
        self.pairs = pairs
        self.link_pairs = link_pairs
        self.skipped = skipped
        self.contact_fraction = dict(contact_fraction or {})

    def skipped_for(self, reason: str) -> list[tuple[str, str]]:
        """The link pairs skipped for ``reason`` (one of "rigid", "srdf", "adjacent", "never",
        "always"), in link order."""
        if reason not in REASONS:
            raise InputError(
                f"SelfCollisionPairs.skipped_for(reason): expected one of {', '.join(REASONS)}, "
                f"got {reason!r}"
            )
        return [pair for pair, why in self.skipped.items() if why == reason]


def _adjacent(
    parents: list[int], link_body: list[int], has_geometry: list[bool]
) -> set[tuple[int, int]]:
    """Link pairs (i < j, both with geometry, on different bodies) whose bodies are joined by a
    tree path through bodies without geometry."""
    L = len(parents)
    bodies = sorted(set(link_body))
    body_geometry = {b: False for b in bodies}
    members: dict[int, list[int]] = {b: [] for b in bodies}
    for i in range(L):
        members[link_body[i]].append(i)
        body_geometry[link_body[i]] |= bool(has_geometry[i])
    neighbours: dict[int, set[int]] = {b: set() for b in bodies}
    for i, p in enumerate(parents):
        if p >= 0 and link_body[i] != link_body[p]:
            neighbours[link_body[i]].add(link_body[p])
            neighbours[link_body[p]].add(link_body[i])
    body_pairs = set()
    for start in bodies:
        if not body_geometry[start]:
            continue
        seen, stack = {start}, list(neighbours[start])
        while stack:
            b = stack.pop()
            if b in seen:
                continue
            seen.add(b)
            if body_geometry[b]:
                body_pairs.add((start, b))
            else:
                stack.extend(neighbours[b])
    out = set()
    for a, b in body_pairs:
        for i in members[a]:
            for j in members[b]:
                if i != j and has_geometry[i] and has_geometry[j]:
                    out.add((min(i, j), max(i, j)))
    return out


def _sphere_pairs(link_pairs, sphere_links: np.ndarray) -> np.ndarray:
    """Every sphere pair (i < j) of the given link pairs, (P, 2) int64."""
    rows = []
    for a, b in link_pairs:
        ia, ib = np.nonzero(sphere_links == a)[0], np.nonzero(sphere_links == b)[0]
        grid = np.stack(np.meshgrid(ia, ib, indexing="ij"), axis=-1).reshape(-1, 2)
        rows.append(np.sort(grid, axis=1))
    if not rows:
        return np.zeros((0, 2), dtype=np.int64)
    return np.concatenate(rows).astype(np.int64)


def _contact_counts(candidates, sphere_links, pose_spheres, sample, num_samples, seed, chunk):
    """(C,) int64: in how many of ``num_samples`` random configurations each link pair's
    spheres touch."""
    gen = torch.Generator().manual_seed(seed)
    hits = torch.zeros(len(candidates), dtype=torch.int64)
    groups = [
        (
            torch.as_tensor(np.nonzero(sphere_links == a)[0]),
            torch.as_tensor(np.nonzero(sphere_links == b)[0]),
        )
        for a, b in candidates
    ]  # once per link pair (tens), each tested for all samples at once
    done = 0
    while done < num_samples:
        n = min(chunk, num_samples - done)
        spheres = pose_spheres(sample(n, gen))
        for k, (ia, ib) in enumerate(groups):
            a, b = spheres[:, ia], spheres[:, ib]
            gap = torch.cdist(a[..., :3], b[..., :3]) - (a[..., 3, None] + b[:, None, :, 3])
            hits[k] += (gap < 0).flatten(1).any(1).sum()
        done += n
    return hits


def _report_always(names: list[tuple[str, str]], fractions: list[float], num_samples: int):
    listed = ", ".join(f"{a}-{b} ({100 * f:.0f}%)" for (a, b), f in zip(names, fractions))
    message = (
        f"Robot: the spheres of link pair(s) {listed} touch in nearly all of {num_samples} "
        "random configurations; these pairs are not checked for self-collision (reason "
        "'always' in robot.self_collision.skipped). Disable them in the SRDF, or fix the "
        "sphere model, to silence this."
    )
    warn_user(message)


def compute_self_collision_pairs(
    *,
    link_names: list[str],
    parents: list[int],
    link_body: list[int],
    sphere_links: np.ndarray,
    srdf_disabled: list[tuple[str, str]] | None,
    pose_spheres: Callable[[torch.Tensor], torch.Tensor],
    sample: Callable[[int, torch.Generator], torch.Tensor],
    num_samples: int = 10_000,
    seed: int = 0,
    always_fraction: float = 0.95,
    chunk: int = 1000,
) -> SelfCollisionPairs:
    """Self-collision sphere pairs of a robot (rules in the module docstring).

    ``link_body[i]`` is the rigid body of link i (links joined by fixed or frozen joints share
    one). ``pose_spheres(q)`` returns (B, S, 4) world spheres and ``sample(n, generator)`` n
    uniform configurations; both on the cpu. SRDF pairs naming links the robot lacks are
    ignored (the caller warns). Runs once, when a robot is built.
    """
    L = len(link_names)
    sphere_links = np.asarray(sphere_links, dtype=np.int64)
    has_spheres = np.zeros(L, dtype=bool)
    has_spheres[sphere_links] = True
    index = {name: i for i, name in enumerate(link_names)}
    skipped: dict[tuple[int, int], str] = {}
    candidates = []
    srdf = None
    if srdf_disabled is not None:
        srdf = {
            tuple(sorted((index[a], index[b])))
            for a, b in srdf_disabled
            if a in index and b in index
        }
    adjacent = _adjacent(parents, link_body, list(has_spheres)) if srdf is None else set()
    for i in range(L):
        for j in range(i + 1, L):
            if not (has_spheres[i] and has_spheres[j]):
                continue
            if link_body[i] == link_body[j]:
                skipped[(i, j)] = "rigid"
            elif srdf is not None and (i, j) in srdf:
                skipped[(i, j)] = "srdf"
            elif (i, j) in adjacent:
                skipped[(i, j)] = "adjacent"
            else:
                candidates.append((i, j))

    fractions: dict[tuple[int, int], float] = {}
    if candidates and num_samples > 0:
        hits = _contact_counts(
            candidates, sphere_links, pose_spheres, sample, num_samples, seed, chunk
        )
        kept, always = [], []
        for k, (i, j) in enumerate(candidates):
            count = int(hits[k])
            fractions[(i, j)] = count / num_samples
            if count == 0 and srdf is None:  # with an SRDF, its list replaces this rule
                skipped[(i, j)] = "never"
            elif count >= always_fraction * num_samples:
                skipped[(i, j)] = "always"
                always.append((i, j))
            else:
                kept.append((i, j))
        candidates = kept
        if always:
            _report_always(
                [(link_names[i], link_names[j]) for i, j in always],
                [fractions[p] for p in always],
                num_samples,
            )

    def named(pair):
        return (link_names[pair[0]], link_names[pair[1]])

    return SelfCollisionPairs(
        pairs=_sphere_pairs(candidates, sphere_links),
        link_pairs=[named(p) for p in candidates],
        skipped={named(p): why for p, why in sorted(skipped.items())},
        contact_fraction={named(p): f for p, f in sorted(fractions.items())},
    )
