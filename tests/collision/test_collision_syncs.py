"""Host syncs of the collision checks, counted on the CPU, and the bounded compaction (the
CUDA path, taken here by ``CheckerConfig(compaction="bounded")``) against the staged one."""

from __future__ import annotations

import pytest
import torch
from collision_helpers import FakeArm, arm_world

import torchplan as tp
from torchplan._sync import count_syncs
from torchplan.collision import CheckerConfig


def _q(robot, n, seed, lo=0.0, hi=1.0):
    """n configurations drawn in the [lo, hi] part of each joint's range."""
    g = torch.Generator().manual_seed(seed)
    u = lo + (hi - lo) * torch.rand(n, robot.dof, generator=g, dtype=robot.dtype)
    return robot.lower + u * (robot.upper - robot.lower)


def _pair(robot, world, margin=0.0, **config):
    staged, bounded = (
        tp.CollisionChecker(robot, world, margin, config=CheckerConfig(compaction=c, **config))
        for c in ("staged", "bounded")
    )
    assert bounded.bounded and not staged.bounded
    return staged, bounded


@pytest.mark.parametrize("margin", [0.0, -0.01])
def test_bounded_equals_staged_over_calls_that_overflow(margin):
    arm = FakeArm()
    staged, bounded = _pair(arm, arm_world(), margin, chunk_size=4096, broadphase_min_spheres=1)
    # no sphere near obstacles (the smallest buffer is learnt), then a few percent: the buffer
    # overflows and those chunks are redone; then a buffer sized by them; a call of one chunk
    batches = [
        _q(arm, 200, 1, 0.45, 0.55),
        _q(arm, 8192, 2, 0.3, 0.7),
        _q(arm, 5000, 3, 0.3, 0.7),
        _q(arm, 1, 4),
    ]
    redone = []
    for q in batches:
        with count_syncs() as counts:
            got = bounded.is_valid(q)
        assert torch.equal(got, staged.is_valid(q))
        redone.append(counts.by_op.get("nonzero", 0))
    assert redone[1] >= 1 and redone[2] == 0 and redone[3] == 1, redone
    q1 = _q(arm, 200, 5)
    q0 = _q(arm, 200, 6)
    assert torch.equal(bounded.is_motion_valid(q0, q1), staged.is_motion_valid(q0, q1))
    a, b = bounded.check_motion(q0, q1), staged.check_motion(q0, q1)
    assert torch.equal(a.valid, b.valid) and torch.equal(a.free_fraction, b.free_fraction)


def test_bounded_stacked_worlds_and_empty_world():
    arm = FakeArm()
    worlds = [arm_world(), tp.World(spheres=[[0.5, 0.0, 0.3, 0.05]], dtype=torch.float64)]
    staged, bounded = _pair(arm, tp.World.stack(worlds), chunk_size=300, broadphase_min_spheres=1)
    q = torch.stack([_q(arm, 1000, 7), _q(arm, 1000, 8)])
    for _ in range(2):
        assert torch.equal(bounded.is_valid(q), staged.is_valid(q))
    staged, bounded = _pair(arm, tp.World(dtype=torch.float64))
    q = _q(arm, 500, 9)
    assert torch.equal(bounded.is_valid(q), staged.is_valid(q))
    assert bounded.is_valid(q[:0]).shape == (0,)


class _NaNArm(FakeArm):
    """The fake arm whose spheres are NaN where q[0] > 1."""

    def spheres(self, q):
        s = super().spheres(q)
        return torch.where((q[:, :1] > 1.0)[:, :, None], torch.nan, s)


def test_bounded_nan_spheres_collide():
    arm = _NaNArm()
    world = tp.World(cuboids=[[5.0, 0, 0, 0, 0, 0, 1, 0.1, 0.1, 0.1]], dtype=torch.float64)
    for kwargs in ({"broadphase_min_spheres": 1, "chunk_size": 64}, {"broadphase": False}):
        staged, bounded = _pair(arm, world, **kwargs)
        q = _q(arm, 300, 10, 0.0, 0.45)
        q[::3, 0] = 2.0
        for _ in range(2):
            got = bounded.is_valid(q)
            assert torch.equal(got, staged.is_valid(q))
            assert not got[::3].any()


def _bounded_syncs(n: int, chunk_size: int):
    arm = FakeArm(dtype=torch.float32)
    config = CheckerConfig(compaction="bounded", chunk_size=chunk_size)
    checker = tp.CollisionChecker(arm, arm_world(dtype=torch.float32), config=config)
    q = _q(arm, n, 11)
    checker.is_valid(q)  # builds the grid, learns the buffer size
    with count_syncs() as counts:
        checker.is_valid(q)
    return counts


@pytest.mark.parametrize(("n", "chunk_size"), [(1000, 32_768), (40_000, 2048)])
def test_is_valid_syncs_do_not_grow_with_chunks(n, chunk_size):
    """At most 2 host syncs per call (the finiteness check, one read of the chunks' counts):
    the bounded compaction needs none per chunk once a call has sized its buffers."""
    counts = _bounded_syncs(n, chunk_size)
    assert counts.syncs <= 2, f"{n} configurations in chunks of {chunk_size}: {counts}"


def test_is_valid_syncs_same_at_1k_and_100k():
    """At most 2 syncs for 1k configurations (one chunk, no grid: the finiteness check only)
    and for 100k in four chunks, the same as for 40k in two: none per chunk."""
    small = _bounded_syncs(1000, 32_768)
    two, four = _bounded_syncs(40_000, 32_768), _bounded_syncs(100_000, 32_768)
    assert small.syncs <= 2 and four.syncs == two.syncs <= 2, f"{small}; {two}; {four}"


@pytest.mark.slow
def test_is_valid_syncs_at_1m():
    counts = _bounded_syncs(1_000_000, CheckerConfig().chunk_size)
    assert counts.syncs <= 2, str(counts)


def test_panda_is_valid_syncs_and_verdicts(shared):
    robot = tp.Robot.builtin("panda").to(dtype=torch.float32)
    g = torch.Generator().manual_seed(0)
    for scenario in ("bookshelf_thin", "table_pick"):
        scene = shared / f"data/mbm/panda/{scenario}_panda/scene0001.yaml"
        world = tp.World.from_moveit_scene(scene)
        staged, bounded = _pair(robot, world, chunk_size=4096)
        for n in (1000, 8192):
            q = robot.sample(n, generator=g)
            expected = staged.is_valid(q)
            assert torch.equal(bounded.is_valid(q), expected)
            with count_syncs() as counts:
                got = bounded.is_valid(q)
            assert torch.equal(got, expected)
            assert counts.syncs <= 2, f"{scenario}, {n}: {counts}"
            # the self pairs in one flat block: launches do not grow with the link pairs
            per_chunk = counts.launches / -(-n // 4096)
            assert per_chunk < 250, f"{scenario}, {n}: {counts}"


def test_compiled_chunks_equal_eager():
    arm = FakeArm(dtype=torch.float32)
    world = arm_world(dtype=torch.float32)
    config = {"compaction": "bounded", "chunk_size": 512, "broadphase_min_spheres": 1}
    eager = tp.CollisionChecker(arm, world, config=CheckerConfig(**config))
    compiled = tp.CollisionChecker(arm, world, config=CheckerConfig(compile=True, **config))
    for seed in (13, 14):
        q = _q(arm, 1024, seed)
        assert torch.equal(compiled.is_valid(q), eager.is_valid(q))


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_cuda_is_valid_syncs_and_equals_cpu():
    arm, world = FakeArm(dtype=torch.float32), arm_world(dtype=torch.float32)
    cpu = tp.CollisionChecker(arm, world)
    gpu = tp.CollisionChecker(arm.to("cuda"), world.to("cuda"))
    assert gpu.bounded
    for n in (1000, 1_000_000):
        q = _q(arm, n, 15)
        qd = q.to("cuda")
        expected = cpu.is_valid(q)
        gpu.is_valid(qd)
        with count_syncs() as counts:
            got = gpu.is_valid(qd)
        assert torch.equal(got.cpu(), expected)
        assert counts.syncs <= 2, str(counts)
