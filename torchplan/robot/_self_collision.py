"""Which sphere pairs to test for self-collision.

A pair of links is tested unless it is

* **rigid**: both links are on the same rigid body (joined by fixed joints); their relative pose
  never changes, so a collision between them is meaningless (always skipped);
* disabled by the **SRDF** (``<disable_collisions>``), when one is given; otherwise, following
  the MoveIt setup assistant's rule,
* **adjacent**: the tree path between the links passes through no other link with geometry;
* **never**: no sphere of one touches a sphere of the other over ``num_samples`` random
  configurations (uniform within the joint limits, seeded, so the result is deterministic);
* **always**: they touch in at least ``always_fraction`` of those configurations (a pair that
  always collides would make every configuration invalid).

Every sphere pair of a tested link pair is then listed, once, as ``(i, j)`` with ``i < j``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

__all__ = ["SelfCollisionPairs", "compute_self_collision_pairs"]


class SelfCollisionPairs:
    """Result: sphere pairs ``(P, 2)`` int64 and the reason each skipped link pair was skipped.

    Attributes:
        pairs: (P, 2) int64 sphere indices, ``pairs[:, 0] < pairs[:, 1]``.
        link_pairs: the tested link pairs as (name, name), in link order.
        skipped: {(name, name): reason} with reason in "rigid", "srdf", "adjacent", "never",
            "always".
    """

    def __init__(self, pairs, link_pairs, skipped):
        self.pairs = pairs
        self.link_pairs = link_pairs
        self.skipped = skipped


def _adjacent(parents: list[int], has_geometry: list[bool]) -> set[tuple[int, int]]:
    """Link pairs (i < j, both with geometry) joined by a tree path through geometry-less links."""
    L = len(parents)
    neighbours: list[list[int]] = [[] for _ in range(L)]
    for i, p in enumerate(parents):
        if p >= 0:
            neighbours[i].append(p)
            neighbours[p].append(i)
    out = set()
    for start in range(L):
        if not has_geometry[start]:
            continue
        seen, stack = {start}, list(neighbours[start])
        while stack:
            k = stack.pop()
            if k in seen:
                continue
            seen.add(k)
            if has_geometry[k]:
                out.add((min(start, k), max(start, k)))
            else:
                stack.extend(neighbours[k])
    return out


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

    ``pose_spheres(q)`` returns (B, S, 4) world spheres and ``sample(n, generator)`` n uniform
    configurations; both on the cpu. Runs once, when a robot is built.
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
        srdf = {tuple(sorted((index[a], index[b]))) for a, b in srdf_disabled}
    adjacent = _adjacent(parents, list(has_spheres)) if srdf is None else set()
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

    def sphere_pairs(link_pairs):
        rows, owner = [], []
        for k, (a, b) in enumerate(link_pairs):
            ia, ib = np.nonzero(sphere_links == a)[0], np.nonzero(sphere_links == b)[0]
            grid = np.stack(np.meshgrid(ia, ib, indexing="ij"), axis=-1).reshape(-1, 2)
            rows.append(np.sort(grid, axis=1))
            owner.append(np.full(len(grid), k))
        if not rows:
            return np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
        return np.concatenate(rows).astype(np.int64), np.concatenate(owner).astype(np.int64)

    if srdf is None and candidates and num_samples > 0:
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
        kept = []
        for k, (i, j) in enumerate(candidates):
            count = int(hits[k])
            if count == 0:
                skipped[(i, j)] = "never"
            elif count >= always_fraction * num_samples:
                skipped[(i, j)] = "always"
            else:
                kept.append((i, j))
        candidates = kept

    pairs, _ = sphere_pairs(candidates)
    return SelfCollisionPairs(
        pairs=pairs,
        link_pairs=[(link_names[i], link_names[j]) for i, j in candidates],
        skipped={(link_names[i], link_names[j]): why for (i, j), why in sorted(skipped.items())},
    )
