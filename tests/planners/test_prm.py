"""PRM and lazy PRM end to end: validity of paths, determinism, batches, persistence, bad input."""

from __future__ import annotations

import math
import time

import pytest
import torch

from torchplan.errors import InputError, NonFiniteError, ShapeError
from torchplan.planners import (
    PRM,
    BoxSpace,
    PlanStatus,
    PRMConfig,
    interpolate_path,
    plan_batch,
    space_from_robot,
)

from .problems import (
    ROD_GOAL,
    ROD_SPEED,
    ROD_START,
    discs_validity,
    random_discs,
    rod_space,
    rod_validity,
    rooms_boxes,
    unit_square,
    wall_validity,
    walled_off_validity,
)

RES = 0.005  # unit_square()'s resolution; planning worlds are inflated by RES / 2


def assert_paths_valid(result, space, valid, fine: float):
    """Every solved path starts and ends right and is valid, densified at ``fine``."""
    for path, ok in zip(result.paths(), result.success.reshape(-1).tolist()):
        if not ok:
            assert path.shape[0] == 0
            continue
        dense, n = interpolate_path(space, path[None], torch.tensor([path.shape[0]]), fine)
        states = dense[0, : int(n[0])]
        assert bool(valid(states).all()), "a returned path leaves the free space"


def test_lazy_and_non_lazy_solve_a_narrow_passage():
    space = unit_square()
    plan_world, true_world = wall_validity(gap=0.04, margin=RES / 2), wall_validity(gap=0.04)
    start, goal = torch.tensor([0.1, 0.5]), torch.tensor([0.9, 0.55])
    results = {}
    for lazy in (True, False):
        prm = PRM(
            plan_world, PRMConfig(knn="exact", num_samples=3000, lazy=lazy, seed=0), space=space
        )
        r = prm.plan(start, goal)
        assert bool(r.success) and r.status.item() == PlanStatus.SOLVED
        assert r.path.shape == (int(r.lengths), 2)
        assert torch.equal(r.path[0], start) and torch.allclose(r.path[-1], goal)
        assert_paths_valid(r, space, true_world, RES / 10)
        assert math.isfinite(float(r.cost)) and float(r.cost) >= float((goal - start).norm()) - 1e-6
        assert set(r.timings) >= {
            "sampling",
            "collision",
            "knn",
            "local_planning",
            "search",
            "total",
        }
        results[lazy] = r
    # lazy checks far fewer states than checking every edge
    assert results[True].info["checked_states"] < results[False].info["checked_states"] / 2
    assert results[True].info["lazy_iterations"] >= 1


def test_determinism_for_a_seed():
    centres, radii = random_discs(25, seed=4)
    valid = discs_validity(centres, radii, margin=RES / 2)
    space = unit_square()
    start, goal = torch.tensor([0.05, 0.05]), torch.tensor([0.95, 0.95])
    cfg = PRMConfig(knn="exact", num_samples=800, seed=3)
    a = PRM(valid, cfg, space=space)
    r1 = a.plan(start, goal)
    r2 = PRM(valid, cfg, space=space).plan(start, goal)
    assert bool(r1.success)
    assert torch.equal(r1.path, r2.path) and torch.equal(r1.cost, r2.cost)
    other = PRM(valid, PRMConfig(knn="exact", num_samples=800, seed=4), space=space)
    other.build()
    a_map = a.roadmap["milestones"]
    assert not torch.equal(other.roadmap["milestones"][:100], a_map[:100])


def test_a_time_limit_that_is_not_reached_leaves_the_answer_unchanged():
    # rounds are sized by the sample budget, smoothing runs in full: the limit only cuts short
    centres, radii = random_discs(25, seed=4)
    valid = discs_validity(centres, radii, margin=RES / 2)
    space = unit_square()
    start = torch.tensor([[0.05, 0.05], [0.05, 0.95]])
    goal = torch.tensor([[0.95, 0.95], [0.95, 0.05]])
    base = {"knn": "exact", "num_samples": 300, "max_samples": 1200, "seed": 3}
    free = PRM(valid, PRMConfig(**base, time_limit=None), space=space).plan(start, goal)
    limited = PRM(valid, PRMConfig(**base, time_limit=600.0), space=space).plan(start, goal)
    assert bool(free.success.all())
    assert torch.equal(free.path, limited.path) and torch.equal(free.cost, limited.cost)
    assert free.info["samples"] == limited.info["samples"]


def test_knn_auto_is_exact_on_small_roadmaps():
    centres, radii = random_discs(20, seed=8)
    valid = discs_validity(centres, radii, margin=RES / 2)
    space = unit_square()
    start, goal = torch.tensor([0.05, 0.05]), torch.tensor([0.95, 0.95])
    runs = {}
    for knn in ("auto", "exact"):
        cfg = PRMConfig(knn=knn, num_samples=600, max_samples=600, seed=1, time_limit=None)
        prm = PRM(valid, cfg, space=space)
        runs[knn] = (prm.plan(start, goal), prm.roadmap)
    (ra, ma), (re, me) = runs["auto"], runs["exact"]
    assert ra.info["knn"] == "exact"
    assert torch.equal(ma["edges"], me["edges"])
    assert torch.equal(ra.path, re.path)


def test_batched_queries_share_one_roadmap():
    centres, radii = random_discs(25, seed=5)
    plan_world, true_world = (
        discs_validity(centres, radii, margin=RES / 2),
        discs_validity(centres, radii),
    )
    space = unit_square()
    g = torch.Generator().manual_seed(1)
    pts = torch.rand(400, 2, generator=g)
    free = pts[plan_world(pts)]
    starts, goals = free[:6], free[6:12]
    prm = PRM(plan_world, PRMConfig(knn="exact", num_samples=1500, seed=0), space=space)
    prm.build()
    milestones = prm.num_milestones
    r = prm.plan(starts, goals)
    assert r.success.shape == (6,) and r.path.dim() == 3 and r.path.shape[-1] == 2
    assert bool(r.success.all()), r.messages
    assert prm.num_milestones == milestones  # answered on the built roadmap
    assert_paths_valid(r, space, true_world, RES / 10)
    for i in range(6):
        n = int(r.lengths[i])
        assert torch.equal(r.path[i, 0], starts[i]) and torch.allclose(r.path[i, n - 1], goals[i])
        assert torch.allclose(r.path[i, n:], goals[i].expand(r.path.shape[1] - n, 2))
    # one query alone on a copy of the same roadmap: solved too, at a comparable cost
    alone = PRM.from_state_dict(prm.state_dict(), plan_world).plan(starts[2], goals[2])
    assert bool(alone.success) and float(alone.cost) < 1.5 * float(r.cost[2])


def test_free_flyer_rod_through_two_doors():
    space = rod_space(resolution=0.04)
    boxes = rooms_boxes()
    plan_world = rod_validity(boxes, margin=ROD_SPEED * 0.04 / 2)
    true_world = rod_validity(boxes)
    prm = PRM(plan_world, PRMConfig(knn="exact", num_samples=6000, seed=0), space=space)
    r = prm.plan(ROD_START, ROD_GOAL)
    assert bool(r.success), r.messages
    assert_paths_valid(r, space, true_world, 0.005)
    # the rod has to turn: its yaw is not constant along the path
    assert float(r.paths()[0][:, 3].std()) > 0.05 or float(r.paths()[0][:, 4].std()) > 0.05


def test_save_load_round_trip(tmp_path):
    centres, radii = random_discs(25, seed=6)
    valid = discs_validity(centres, radii, margin=RES / 2)
    space = unit_square()
    prm = PRM(valid, PRMConfig(knn="exact", num_samples=1000, seed=2), space=space)
    prm.build()
    path = tmp_path / "roadmap.pt"
    prm.save(path)
    loaded = PRM.load(path, valid)
    for key in ("milestones", "edges", "cost", "state"):
        assert torch.equal(loaded.roadmap[key], prm.roadmap[key])
    assert loaded.config == prm.config
    start, goal = torch.tensor([0.05, 0.05]), torch.tensor([0.95, 0.95])
    a, b = prm.plan(start, goal), loaded.plan(start, goal)
    assert bool(a.success) and torch.equal(a.path, b.path)
    # what the lazy queries learnt about edges is kept too
    loaded.save(path)
    again = PRM.load(path, valid)
    assert torch.equal(again.roadmap["state"], loaded.roadmap["state"])
    assert int((again.roadmap["state"] > 0).sum()) > 0
    with pytest.raises(InputError, match="state_dict"):
        PRM.from_state_dict({"format": "other"}, valid)


def test_bad_starts_and_goals_get_a_status():
    space = unit_square()
    valid = discs_validity(torch.tensor([[0.5, 0.5]]), torch.tensor([0.1]))
    prm = PRM(valid, PRMConfig(knn="exact", num_samples=500), space=space)
    starts = torch.tensor([[1.5, 0.2], [0.2, 0.2], [0.5, 0.5], [0.2, 0.2], [0.1, 0.1]])
    goals = torch.tensor([[0.8, 0.8], [0.8, -0.1], [0.8, 0.8], [0.52, 0.5], [0.9, 0.9]])
    r = prm.plan(starts, goals)
    assert r.status.tolist() == [
        PlanStatus.START_OUT_OF_BOUNDS,
        PlanStatus.GOAL_OUT_OF_BOUNDS,
        PlanStatus.START_IN_COLLISION,
        PlanStatus.GOAL_IN_COLLISION,
        PlanStatus.SOLVED,
    ]
    assert r.success.tolist() == [False, False, False, False, True]
    assert r.lengths[:4].tolist() == [0, 0, 0, 0] and bool(torch.isinf(r.cost[:4]).all())
    assert "outside" in r.messages[0] and "collision" in r.messages[2] and r.messages[4] == "solved"


def test_bad_input_raises_clear_errors():
    space = unit_square()
    valid = wall_validity()
    prm = PRM(valid, PRMConfig(knn="exact", num_samples=200), space=space)
    with pytest.raises(ShapeError, match=r"PRM.plan\(start\).*dof = 2"):
        prm.plan(torch.zeros(3), torch.zeros(2))
    with pytest.raises(ShapeError, match="goal"):
        prm.plan(torch.zeros(4, 2), torch.zeros(1, 2, 2))
    with pytest.raises(InputError, match="floating"):
        prm.plan(torch.zeros(2, dtype=torch.int64), torch.zeros(2))
    with pytest.raises(NonFiniteError):
        prm.plan(torch.tensor([float("nan"), 0.0]), torch.zeros(2))
    with pytest.raises(ShapeError, match=r"start .* and goal .* differ"):
        prm.plan(torch.zeros(3, 2), torch.zeros(4, 2))
    with pytest.raises(InputError, match="tensor"):
        prm.plan([0.1, 0.1], torch.zeros(2))
    for field, value in [
        ("num_samples", 0),
        ("k", 0),
        ("time_limit", 0.0),
        ("resolution", -1.0),
        ("max_samples", 10),
        ("knn", "kd"),
        ("search", "bfs"),
        ("shortcut_rounds", -1),
        ("batch_size", 0),
        ("tree_samples", -1),
        ("lazy_neighbourhood", 1.5),
        ("round_iterations", 0),
        ("lazy", "no"),
        ("lazy", 1),
        ("learn_witnesses", None),
    ]:
        with pytest.raises(InputError, match=field):
            PRMConfig(**{field: value})
    with pytest.raises(InputError, match="space"):
        PRM(valid)
    with pytest.raises(InputError, match="CollisionChecker or a validity function"):
        PRM(42, space=space)
    with pytest.raises(InputError, match="PRMConfig"):
        PRM(valid, {"k": 3}, space=space)
    bad = PRM(lambda q: torch.ones(q.shape[0]), PRMConfig(knn="exact", num_samples=50), space=space)
    with pytest.raises(InputError, match="bool tensor of shape"):
        bad.plan(torch.tensor([0.1, 0.1]), torch.tensor([0.9, 0.9]))
    with pytest.raises(InputError, match="num_samples"):
        prm.build(0)


def test_unsolvable_problems_fail_within_their_budget():
    space = unit_square()
    wall = walled_off_validity()
    start, goal = torch.tensor([0.1, 0.5]), torch.tensor([0.9, 0.5])
    prm = PRM(wall, PRMConfig(knn="exact", num_samples=300, max_samples=1200), space=space)
    r = prm.plan(start, goal)
    assert not bool(r.success) and r.status.item() == PlanStatus.NOT_CONNECTED
    assert r.info["samples"] == 1200 and r.info["rounds"] == 3  # 300, +300, +600
    assert "sample budget" in r.messages[0]

    def slow(q):
        time.sleep(0.02)
        return wall(q)

    t0 = time.perf_counter()
    slow_prm = PRM(
        slow,
        PRMConfig(knn="exact", num_samples=300, max_samples=10**7, time_limit=0.5),
        space=space,
    )
    r = slow_prm.plan(start, goal)
    elapsed = time.perf_counter() - t0
    assert r.status.item() == PlanStatus.TIME_LIMIT and not bool(r.success)
    assert elapsed < 3.0


def test_plan_batch_with_a_different_world_per_problem():
    space = unit_square()
    worlds = [random_discs(20, seed=s) for s in (10, 11, 12)]
    centres = torch.nn.utils.rnn.pad_sequence([c for c, _ in worlds], batch_first=True)
    radii = torch.nn.utils.rnn.pad_sequence(
        [r for _, r in worlds], batch_first=True, padding_value=-1.0
    )

    def stacked(q, margin=RES / 2):  # q (P, M, 2) -> (P, M): row p in world p
        d = (q[:, :, None, :] - centres[:, None]).norm(dim=-1)
        return ((d > radii[:, None] + margin) | (radii[:, None] < 0)).all(-1)

    starts = torch.tensor([[0.05, 0.05], [0.05, 0.95], [0.05, 0.05]])
    goals = torch.tensor([[0.95, 0.95], [0.95, 0.05], [0.95, 0.5]])
    free = stacked(torch.stack([starts, goals], 1))
    starts[~free[:, 0]] += 0.0  # the corners are free by construction
    r = plan_batch(
        stacked, starts, goals, space=space, config=PRMConfig(knn="exact", num_samples=1500, seed=0)
    )
    assert r.success.shape == (3,) and bool(r.success.all()), r.messages
    for p in range(3):
        true_world = discs_validity(*worlds[p])
        path = r.paths()[p]
        dense, n = interpolate_path(space, path[None], torch.tensor([path.shape[0]]), RES / 10)
        assert bool(true_world(dense[0, : int(n[0])]).all())
        assert torch.equal(path[0], starts[p]) and torch.allclose(path[-1], goals[p])
    # several queries per problem, and a problem whose start is blocked
    centres_b = centres.clone()
    many_s = torch.stack([starts, starts.flip(0)], 1)  # (P, B=2, dof)
    many_g = torch.stack([goals, goals.flip(0)], 1)
    r2 = plan_batch(
        stacked,
        many_s,
        many_g,
        space=space,
        config=PRMConfig(knn="exact", num_samples=1500, seed=0),
    )
    assert r2.success.shape == (3, 2)
    assert bool(r2.success[:, 0].all())
    del centres_b


def test_plan_batch_bad_input():
    space = unit_square()
    fn = lambda q: torch.ones(q.shape[:-1], dtype=torch.bool)  # noqa: E731
    with pytest.raises(ShapeError):
        plan_batch(fn, torch.zeros(2), torch.zeros(2), space=space)
    with pytest.raises(InputError, match="starts and goals"):
        plan_batch(fn, space=space)
    with pytest.raises(InputError, match="at least one problem"):
        plan_batch([], space=space)


class _Arm:
    """A planar 2-link arm; its checker keeps the far sphere out of a disc."""

    dof = 2
    is_free_flyer = False
    lower = torch.tensor([-math.pi, -2.5])
    upper = torch.tensor([math.pi, 2.5])
    continuous = torch.tensor([True, False])

    def spheres(self, q):
        a, b = q[:, 0], q[:, 0] + q[:, 1]
        p1 = torch.stack([torch.cos(a), torch.sin(a), torch.zeros_like(a)], -1)
        p2 = p1 + 0.5 * torch.stack([torch.cos(b), torch.sin(b), torch.zeros_like(b)], -1)
        return torch.cat([torch.stack([p1, p2], 1), torch.full((q.shape[0], 2, 1), 0.05)], -1)


class _Checker:
    def __init__(self):
        self.robot = _Arm()

    def is_valid(self, q):
        s = self.robot.spheres(q)
        obstacle = torch.tensor([0.0, 1.2, 0.0])
        return ((s[:, :, :3] - obstacle).norm(dim=-1) > 0.2 + s[:, :, 3]).all(1)


def test_a_checker_gives_the_space():
    checker = _Checker()
    prm = PRM(checker, PRMConfig(knn="exact", num_samples=800, seed=0))
    assert isinstance(prm.space, BoxSpace) and bool(prm.space.continuous[0])
    start, goal = torch.tensor([0.0, 0.0]), torch.tensor([3.0, 0.5])
    r = prm.plan(start, goal)
    assert bool(r.success)
    assert bool(checker.is_valid(r.paths()[0]).all())


def test_planner_on_every_device(device):
    space = BoxSpace(torch.zeros(2, device=device), torch.ones(2, device=device), resolution=RES)
    centres, radii = random_discs(20, seed=7)
    plan_world = discs_validity(centres.to(device), radii.to(device), margin=RES / 2)
    true_world = discs_validity(centres.to(device), radii.to(device))
    start = torch.tensor([[0.05, 0.05], [0.95, 0.05]], device=device)
    goal = torch.tensor([[0.95, 0.95], [0.05, 0.95]], device=device)
    for search in ("frontier", "dense"):
        prm = PRM(
            plan_world, PRMConfig(knn="exact", num_samples=800, seed=1, search=search), space=space
        )
        r = prm.plan(start, goal)
        assert r.path.device == device and r.success.device == device
        assert bool(r.success.all())
        assert_paths_valid(r, space, true_world, RES / 10)
    moved = prm.to("cpu")
    assert moved.device == torch.device("cpu") and moved.num_milestones == prm.num_milestones
    with pytest.raises(InputError, match="like the planner"):
        prm.plan(start.to("meta"), goal)


def _door_problems(door_ys, door_width):
    """A free-flying bar of 3 spheres crossing a wall at x = 1 through a door at each door_y."""
    from types import SimpleNamespace

    import torchplan as tp

    body = torch.tensor([[-0.2, 0.0, 0.0, 0.06], [0.0, 0.0, 0.0, 0.06], [0.2, 0.0, 0.0, 0.06]])
    robot = tp.Robot.free_flyer(body, [[0.0, 0.0, 0.0], [2.0, 2.0, 1.0]])
    problems = []
    for door_y in door_ys:
        lo, hi = door_y - door_width / 2, door_y + door_width / 2
        walls = [
            [1.0, lo / 2, 0.5, 0, 0, 0, 1, 0.1, lo, 1.0],
            [1.0, (hi + 2.0) / 2, 0.5, 0, 0, 0, 1, 0.1, 2.0 - hi, 1.0],
        ]
        problems.append(
            SimpleNamespace(
                robot=robot,
                world=tp.World(cuboids=torch.tensor(walls)),
                start=torch.tensor([0.3, 1.0, 0.5, 0.0, 0.0, 0.0]),
                goal=torch.tensor([1.7, 1.0, 0.5, 0.0, 0.0, 0.0]),
            )
        )
    return problems


def test_plan_batch_of_problems_with_stacked_worlds():
    tp = pytest.importorskip("torchplan")
    if not hasattr(tp.World, "stack"):
        pytest.skip("tp.World.stack is not available")

    problems = _door_problems((0.5, 1.0, 1.5), 0.5)
    robot = problems[0].robot
    r = plan_batch(problems, config=PRMConfig(knn="exact", num_samples=1500, seed=0))
    assert r.success.shape == (3,) and bool(r.success.all()), r.messages
    space = space_from_robot(robot)
    # between two checked poses a sphere of radius r moves at most s = √2 x resolution, so it
    # can dip into an obstacle by at most r - sqrt(r² - (s/2)²): check with that much slack
    radius, step = 0.06, math.sqrt(2.0) * space.resolution
    slack = radius - math.sqrt(max(radius**2 - (step / 2) ** 2, 0.0)) + 1e-4
    for p, prob in enumerate(problems):
        checker = tp.CollisionChecker(robot, prob.world, margin=-slack)
        path = r.paths()[p]
        # segments follow the SE(3) geodesic (slerp), so densify with the space, then check
        dense, n = interpolate_path(space, path[None], torch.tensor([path.shape[0]]), 0.005)
        dense = dense[0, : int(n[0])]
        assert bool(checker.is_valid(dense).all())
        crossing = dense[(dense[:, 0] - 1.0).abs() < 0.06]  # each path uses its own door
        assert crossing.shape[0] > 0
        assert float((crossing[:, 1] - (0.5, 1.0, 1.5)[p]).abs().max()) < 0.25


def test_lsh_neighbours_when_available():
    knn = pytest.importorskip("torchplan.knn")
    if not hasattr(knn, "LSHIndex"):
        pytest.skip("torchplan.knn.LSHIndex is not available")
    space = unit_square()
    centres, radii = random_discs(20, seed=8)
    plan_world, true_world = (
        discs_validity(centres, radii, margin=RES / 2),
        discs_validity(centres, radii),
    )
    prm = PRM(plan_world, PRMConfig(knn="lsh", num_samples=1500, seed=0), space=space)
    r = prm.plan(torch.tensor([0.05, 0.05]), torch.tensor([0.95, 0.95]))
    assert r.info["knn"] == "lsh" and bool(r.success)
    assert_paths_valid(r, space, true_world, RES / 10)


def test_knn_takes_an_lsh_config_and_the_old_lsh_keyword_warns():
    import dataclasses
    import warnings

    from torchplan.knn import LSHConfig

    lsh = LSHConfig(num_tables=2, tile_size=32, bucket_budget=64, seed=3)
    cfg = PRMConfig(knn=lsh, num_samples=600, seed=0, time_limit=None)
    assert cfg.knn_method == "lsh" and cfg.lsh_config == lsh
    assert PRMConfig.from_dict(cfg.to_dict()) == cfg
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert dataclasses.replace(cfg, k=7).knn == lsh  # replace keeps the one knn field
    # reading the old attribute gives the config it means, with a warning
    with pytest.warns(DeprecationWarning, match="lsh_config"):
        assert cfg.lsh == lsh
    with pytest.warns(DeprecationWarning):
        assert PRMConfig(knn="exact").lsh is None
    with pytest.warns(DeprecationWarning, match="knn"):
        old = PRMConfig(num_samples=600, seed=0, time_limit=None, lsh=lsh)
    assert old == cfg
    with pytest.warns(DeprecationWarning):
        assert PRMConfig(knn="exact", lsh=lsh).knn == "exact"  # exact never used LSH settings
    with pytest.warns(DeprecationWarning), pytest.raises(InputError, match="knn only"):
        PRMConfig(knn=lsh, lsh=lsh)
    with pytest.warns(DeprecationWarning), pytest.raises(InputError, match="lsh"):
        PRMConfig(lsh={"num_tables": 2})
    with pytest.warns(DeprecationWarning), pytest.raises(InputError, match="knn"):
        PRMConfig(knn="kd", lsh=lsh)  # a bad knn is still named
    # dicts saved before knn took an LSHConfig read back without a warning
    saved = {**cfg.to_dict(), "knn": "auto", "lsh": dataclasses.asdict(lsh)}
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert PRMConfig.from_dict(saved) == cfg
        assert PRMConfig.from_dict({**saved, "lsh": None}).knn == "auto"
        assert PRMConfig.from_dict({**saved, "knn": "exact"}).knn == "exact"
    space = unit_square()
    plan_world = wall_validity(gap=0.06, margin=RES / 2)
    prm = PRM(plan_world, cfg, space=space)
    r = prm.plan(torch.tensor([0.1, 0.5]), torch.tensor([0.9, 0.5]))
    assert bool(r.success) and r.info["knn"] == "lsh"
    assert prm._maps.neighbours.index.config.num_tables == 2  # the given config is used
    # a roadmap saved with the old config layout loads and answers alike
    state = prm.state_dict()
    state["config"] = saved
    again = PRM.from_state_dict(state, plan_world)
    assert again.config == cfg
    r2 = again.plan(torch.tensor([0.1, 0.5]), torch.tensor([0.9, 0.5]))
    assert torch.equal(r2.path, prm.plan(torch.tensor([0.1, 0.5]), torch.tensor([0.9, 0.5])).path)


@pytest.mark.parametrize(
    "settings",
    [
        {"witness_penalty": 0.0},
        {"witness_penalty": 3.0},
        {"witness_penalty": 3.0, "learn_witnesses": True},
    ],
)
def test_witness_pricing_keeps_paths_valid(settings):
    space = unit_square()
    centres, radii = random_discs(30, seed=9)
    plan_world, true_world = (
        discs_validity(centres, radii, margin=RES / 2),
        discs_validity(centres, radii),
    )
    prm = PRM(plan_world, PRMConfig(knn="exact", num_samples=1500, seed=0, **settings), space=space)
    r = prm.plan(
        torch.tensor([[0.05, 0.05], [0.95, 0.05]]), torch.tensor([[0.95, 0.95], [0.05, 0.95]])
    )
    assert bool(r.success.all())
    assert_paths_valid(r, space, true_world, RES / 10)
    maps = prm._maps
    if settings["witness_penalty"] == 0:
        assert maps.witnesses.shape[0] == 0 and int(maps.suspect.sum()) == 0
    else:  # witnesses are kept (about a quarter as many as milestones) and flag some edges
        assert 0 < maps.witnesses.shape[0] <= 0.3 * maps.num_milestones  # a lottery of ~0.25
        assert bool(plan_world(maps.witnesses).logical_not().all())
        assert int((maps.suspect > 0).sum()) > 0


def test_plan_batch_rejects_problems_without_worlds():
    from types import SimpleNamespace

    space = unit_square()
    problems = [SimpleNamespace(robot=None, world=None, start=torch.zeros(2), goal=torch.ones(2))]
    with pytest.raises(InputError, match="stacked validity"):
        plan_batch(problems, space=space)


def test_certify_setting():
    with pytest.raises(InputError, match="certify"):
        PRMConfig(certify="yes")
    with pytest.raises(InputError, match="certify"):
        PRMConfig(certify=1)
    space = unit_square()
    fn = wall_validity()
    with pytest.raises(InputError, match="certify=True"):
        PRM(fn, PRMConfig(certify=True), space=space)
    # a plain validity function falls back to the resolution check
    r = PRM(fn, PRMConfig(knn="exact", num_samples=600, seed=0), space=space).plan(
        torch.tensor([0.1, 0.5]), torch.tensor([0.9, 0.5])
    )
    assert r.info["certified"] is False


def test_certified_paths_of_stacked_free_flyers_clear_every_point():
    """With a checker, returned paths are certified: valid with no slack at any resolution."""
    tp = pytest.importorskip("torchplan")

    from torchplan.planners.certify import MotionCertifier

    problems = _door_problems((0.6, 1.4), 0.4)
    robot = problems[0].robot
    config = PRMConfig(knn="exact", num_samples=1500, seed=0, certify=True)
    r = plan_batch(problems, config=config)
    assert bool(r.success.all()) and r.info["certified"] is True, r.messages
    space = space_from_robot(robot)
    for p, prob in enumerate(problems):
        checker = tp.CollisionChecker(robot, prob.world)  # no slack
        path = r.paths()[p]
        valid, _ = MotionCertifier.for_checker(checker, space, tolerance=1e-4)(path[:-1], path[1:])
        assert bool(valid.all())
        dense, n = interpolate_path(space, path[None], torch.tensor([path.shape[0]]), 0.002)
        assert bool(checker.is_valid(dense[0, : int(n[0])]).all())


def test_non_lazy_roadmaps_certify_the_edges_of_returned_paths():
    """Non-lazy roadmaps check every edge at the resolution and certify only the path's."""
    tp = pytest.importorskip("torchplan")
    body = torch.tensor([[-0.2, 0.0, 0.0, 0.06], [0.0, 0.0, 0.0, 0.06], [0.2, 0.0, 0.0, 0.06]])
    robot = tp.Robot.free_flyer(body, [[0.0, 0.0, 0.0], [2.0, 2.0, 1.0]])
    walls = [[1.0, 0.4, 0.5, 0, 0, 0, 1, 0.1, 0.8, 1.0], [1.0, 1.6, 0.5, 0, 0, 0, 1, 0.1, 0.8, 1.0]]
    checker = tp.CollisionChecker(robot, tp.World(cuboids=torch.tensor(walls)))
    start = torch.tensor([0.3, 0.3, 0.5, 0.0, 0.0, 0.0])  # the straight motion hits the wall
    goal = torch.tensor([1.7, 0.3, 0.5, 0.0, 0.0, 0.0])
    prm = PRM(checker, PRMConfig(knn="exact", num_samples=800, seed=0, lazy=False))
    r = prm.plan(start, goal)
    assert bool(r.success) and r.info["certified"], r.messages
    roadmap = prm.roadmap
    valid = roadmap["state"] == 1
    # most valid edges were only checked at the resolution, a few (the path's) certified
    assert 0 < int(roadmap["proven"].sum()) < int(valid.sum())
    assert not bool((roadmap["proven"] & ~valid).any())
    from torchplan.planners.certify import MotionCertifier

    path = r.paths()[0]
    proof = MotionCertifier.for_checker(checker, prm.space, tolerance=1e-4)
    ok, _ = proof(path[:-1], path[1:])
    assert bool(ok.all())
    # the proven marks survive a save / load round trip
    again = PRM.from_state_dict(prm.state_dict(), checker)
    assert torch.equal(again.roadmap["proven"], roadmap["proven"])


def test_components_match_scipy_and_trees_hold_only_connected_milestones():
    """The roadmap's known-valid components against scipy; tree samples step from them."""
    sp = pytest.importorskip("scipy.sparse")
    from scipy.sparse.csgraph import connected_components

    from torchplan.planners.roadmap import SCREENED, VALID

    space = unit_square()
    valid = discs_validity(*random_discs(12, seed=4))
    prm = PRM(valid, PRMConfig(knn="exact", num_samples=1200, seed=0), space=space)
    prm.build()
    maps = prm._maps
    g = torch.Generator().manual_seed(0)
    maps.state[torch.rand(maps.state.shape, generator=g) < 0.3] = VALID
    label = maps.components()
    ok = (maps.state == VALID).numpy()
    n = maps.num_milestones
    adj = sp.coo_matrix(
        (ok[ok].astype(float), (maps.eu.numpy()[ok], maps.ev.numpy()[ok])), shape=(n, n)
    )
    count, ref = connected_components(adj, directed=False)
    assert len(torch.unique(label)) == count
    # same partition: the label is the smallest vertex of its scipy component
    ref = torch.from_numpy(ref).long()
    smallest = torch.full((count,), n, dtype=torch.long).scatter_reduce(
        0, ref, torch.arange(n), "amin"
    )
    assert torch.equal(label, smallest[ref])
    # screened unknown edges join components only when asked for
    unknown = (maps.state == 0).nonzero().squeeze(1)[:50]
    maps.proven[unknown] |= SCREENED
    assert len(torch.unique(maps.components(screened=True))) <= count
    assert torch.equal(maps.components(), label)

    nodes = torch.tensor([[0.1, 0.1], [0.12, 0.1], [0.9, 0.9]])
    tree = torch.tensor([0, 0, 1])
    q, index = maps._tree_samples(nodes, tree, 2, 64)
    q2, _ = maps._tree_samples(nodes, tree, 2, 64)
    assert q.shape == (128, 2) and index.shape == (128,)
    assert not torch.equal(q, q2)  # a counter moves on: new samples
    own = torch.cdist(q, nodes).masked_fill(
        tree[None] != torch.arange(2).repeat_interleave(64)[:, None], 9
    )
    hi = math.exp(maps._step_range()[1])
    assert bool((own.amin(1) <= hi * (1 + 1e-5)).all())  # a step from a node of its own tree


@pytest.mark.parametrize(
    "extras",
    [
        {},  # the defaults: screening around paths, tree samples, capped lazy rounds
        {"lazy_neighbourhood": 0, "tree_samples": 0, "round_iterations": None},  # plain lazy PRM
        {"round_iterations": 1, "num_samples": 200},  # grows after every search
    ],
)
def test_narrow_passage_options_keep_paths_valid_and_screening_apart(extras):
    space = unit_square()
    plan_world, true_world = wall_validity(gap=0.03, margin=RES / 2), wall_validity(gap=0.03)
    start, goal = torch.tensor([0.1, 0.5]), torch.tensor([0.9, 0.45])
    cfg = PRMConfig(**{"knn": "exact", "num_samples": 1500, "seed": 2, **extras})
    prm = PRM(plan_world, cfg, space=space)
    r = prm.plan(start, goal)
    assert bool(r.success)
    assert_paths_valid(r, space, true_world, RES / 10)
    road = prm.roadmap
    # "proven" speaks of checked edges only: screened unknown edges are not reported proven
    assert not bool((road["proven"] & (road["state"] != 1)).any())
    if extras.get("lazy_neighbourhood", 1) > 0:
        assert bool((prm._maps.proven & 2).any())  # some edges around paths were screened


def test_dense_rounds_solve_what_frontier_rounds_solve():
    centres, radii = random_discs(30, seed=7)
    plan_world, true_world = (
        discs_validity(centres, radii, margin=RES / 2),
        discs_validity(centres, radii),
    )
    space = unit_square()
    pts = torch.rand(400, 2, generator=torch.Generator().manual_seed(2))
    free = pts[plan_world(pts)]
    starts, goals = free[:5], free[5:10]
    results = {}
    for search in ("frontier", "dense"):
        cfg = PRMConfig(knn="exact", num_samples=1500, seed=0, search=search, time_limit=None)
        results[search] = r = PRM(plan_world, cfg, space=space).plan(starts, goals)
        assert bool(r.success.all()), r.messages
        assert_paths_valid(r, space, true_world, RES / 10)
    # the same roadmap, searched exactly either way: comparable costs after smoothing
    frontier, dense = results["frontier"].cost, results["dense"].cost
    assert bool((dense < 1.25 * frontier).all()) and bool((frontier < 1.25 * dense).all())
    assert results["dense"].info["lazy_iterations"] >= 2
