"""Roadmap files are data, not proof: a tampered, truncated or mismatched file is refused with
an InputError naming the file and the fault, or loads into a planner that still never returns
a path through an obstacle."""

from __future__ import annotations

import logging

import pytest
import torch

import torchplan as tp
from torchplan.errors import InputError
from torchplan.planners import PRM, BoxSpace, PlanStatus, PRMConfig, interpolate_path

START, GOAL = torch.tensor([0.1, 0.5]), torch.tensor([0.9, 0.5])


def closed_wall(q: torch.Tensor) -> torch.Tensor:
    """The unit square cut in two by a wall at x = 0.5: START and GOAL are not connected."""
    return (q[..., 0] - 0.5).abs() > 0.05


def free(q: torch.Tensor) -> torch.Tensor:
    return torch.ones(q.shape[:-1], dtype=torch.bool, device=q.device)


def _space() -> BoxSpace:
    return BoxSpace([0.0, 0.0], [1.0, 1.0], resolution=0.005)


def _config(**kw) -> PRMConfig:
    base = {"knn": "exact", "num_samples": 400, "max_samples": 400, "seed": 0, "time_limit": None}
    return PRMConfig(**{**base, **kw})


def _crosses(result, world) -> bool:
    """Whether a solved path of ``result`` leaves ``world``'s free space (densified)."""
    space = _space()
    for path, ok in zip(result.paths(), result.success.reshape(-1).tolist()):
        if ok:
            dense, n = interpolate_path(space, path[None], torch.tensor([path.shape[0]]), 5e-4)
            if not bool(world(dense[0, : int(n[0])]).all()):
                return True
    return False


@pytest.fixture
def saved(tmp_path):
    """A non-lazy roadmap of the walled world (every edge checked), saved, and its path."""
    prm = PRM(closed_wall, _config(lazy=False), space=_space())
    prm.build()
    assert bool((prm.roadmap["state"] == 2).any())  # edges through the wall are marked blocked
    path = tmp_path / "roadmap.pt"
    prm.save(path)
    return path


@pytest.mark.parametrize("lazy", [False, True])
def test_flipped_edge_states_never_give_a_path_through_the_wall(saved, lazy):
    state = torch.load(saved, weights_only=True)
    state["roadmap"]["state"].fill_(1)  # every edge claimed valid, the blocked ones too
    torch.save(state, saved)
    prm = PRM.load(saved, closed_wall, config=_config(lazy=lazy))
    r = prm.plan(START, GOAL)
    assert r.status.item() == PlanStatus.NOT_CONNECTED and not _crosses(r, closed_wall)
    # the claims a path used were checked again, and the blocked ones recorded
    assert bool((prm.roadmap["state"] == 2).any())


def test_a_roadmap_of_a_free_world_loaded_against_a_wall(tmp_path):
    prm = PRM(free, _config(lazy=False), space=_space())
    prm.build()
    assert bool((prm.roadmap["state"] == 1).all())
    path = tmp_path / "free.pt"
    prm.save(path)
    loaded = PRM.load(path, closed_wall)
    assert bool((loaded.roadmap["milestones"][:, 0] - 0.5).abs().gt(0.05).all())  # re-checked
    r = loaded.plan(START, GOAL)
    assert not bool(r.success) and not _crosses(r, closed_wall)
    assert loaded.verify() == 0  # the edges into the wall left with their milestones


def test_verify_checks_every_claim_at_once(saved):
    state = torch.load(saved, weights_only=True)
    blocked = state["roadmap"]["state"] == 2
    state["roadmap"]["state"].fill_(1)
    prm = PRM.from_state_dict(state, closed_wall)
    assert not bool(prm.roadmap["confirmed"][prm.roadmap["state"] == 1].any())
    assert prm.verify() == int(blocked.sum())
    assert torch.equal(prm.roadmap["state"] == 2, blocked)
    assert bool(prm.roadmap["confirmed"].all())


def _edit(path, change):
    state = torch.load(path, weights_only=True)
    change(state, state["roadmap"])
    torch.save(state, path)


def _set(key, value):
    def change(state, roadmap):
        roadmap[key] = value(roadmap[key]) if callable(value) else value

    return change


ATTACKS = {
    "index past the end": (
        _set("edges", lambda e: e.index_fill(1, torch.tensor([0]), 10**6)),
        "edges",
    ),
    "negative index": (_set("edges", lambda e: e.index_fill(1, torch.tensor([3]), -1)), "edges"),
    "u > v": (_set("edges", lambda e: e[[0, 2, 1]]), "u < v"),
    "another problem": (_set("edges", lambda e: e.index_fill(0, torch.tensor([0]), 1)), "problem"),
    "duplicate edges": (_set("edges", lambda e: torch.cat([e, e[:, :1]], 1)), "edges"),
    "float edges": (_set("edges", lambda e: e.double()), "edges"),
    "float states": (_set("state", lambda s: s.float()), "state"),
    "state out of range": (_set("state", lambda s: s.index_fill(0, torch.tensor([0]), 9)), "state"),
    "short states": (_set("state", lambda s: s[1:]), "state"),
    "int milestones": (_set("milestones", lambda m: m.long()), "milestones"),
    "nan milestone": (
        _set("milestones", lambda m: m.index_fill(0, torch.tensor([2]), float("nan"))),
        "NaN",
    ),
    "3-column milestones": (_set("milestones", lambda m: torch.cat([m, m[:, :1]], 1)), "columns"),
    "member int": (_set("member", lambda m: m.long()), "member"),
    "member shape": (_set("member", lambda m: m.repeat(2, 1)), "member"),
    "no edges key": (lambda s, r: r.pop("edges"), "lacks"),
    "counter a string": (_set("samples_drawn", "many"), "samples_drawn"),
    "negative counter": (_set("rounds", -3), "rounds"),
    "roadmap a list": (lambda s, r: s.update(roadmap=[1, 2]), "roadmap"),
    "newer version": (lambda s, r: s.update(version=99), "version"),
    "bad space": (lambda s, r: s["space"].pop("upper"), "space"),
    "inf space bound": (
        lambda s, r: s["space"].update(upper=torch.tensor([1.0, float("inf")])),
        "space",
    ),
    "bad config": (lambda s, r: s["config"].update(k=-2), "config"),
    "unknown config key": (lambda s, r: s["config"].update(frobnicate=1), "config"),
    "bad fingerprint": (lambda s, r: s.update(fingerprint="abc"), "fingerprint"),
    "other format": (lambda s, r: s.update(format="numpy"), "PRM.save"),
}


@pytest.mark.parametrize("attack", sorted(ATTACKS))
def test_malformed_files_are_refused_naming_the_file(saved, attack):
    change, fault = ATTACKS[attack]
    _edit(saved, change)
    with pytest.raises(InputError, match=fault) as info:
        PRM.load(saved, closed_wall)
    assert str(saved) in str(info.value)


@pytest.mark.parametrize(
    ("content", "fault"),
    [(b"", "empty or truncated"), (None, "not a readable"), (b"not a torch file" * 8, "readable")],
    ids=["empty", "truncated", "garbage"],
)
def test_unreadable_files_are_an_input_error(saved, content, fault):
    data = saved.read_bytes()
    saved.write_bytes(data[: len(data) // 2] if content is None else content)
    with pytest.raises(InputError, match=fault) as info:
        PRM.load(saved, closed_wall)
    assert str(saved) in str(info.value)


def test_missing_files_and_objects_that_are_not_roadmaps(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        PRM.load(tmp_path / "nothing.pt", closed_wall)
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(InputError, match="not a roadmap"):
        PRM.load(tmp_path / "list.pt", closed_wall)


def test_files_of_the_previous_format_still_load(saved):
    state = torch.load(saved, weights_only=True)
    assert state["version"] == 2 and state["fingerprint"]["kind"] == "function"
    del state["fingerprint"]
    state["version"] = 1
    prm = PRM.from_state_dict(state, closed_wall)
    ref = PRM(closed_wall, _config(lazy=False), space=_space())
    ref.build()
    assert torch.equal(prm.roadmap["state"], ref.roadmap["state"])
    assert torch.equal(prm.roadmap["milestones"], ref.roadmap["milestones"])


# --- a checker: fingerprints ---------------------------------------------------------------


def _bar_checker(walls):
    body = torch.tensor([[-0.1, 0.0, 0.0, 0.05], [0.1, 0.0, 0.0, 0.05]])
    robot = tp.Robot.free_flyer(body, [[0.0, 0.0, 0.0], [2.0, 2.0, 1.0]])
    world = tp.World(cuboids=torch.tensor(walls)) if walls else tp.World()
    return tp.CollisionChecker(robot, world)


WALL = [[1.0, 1.0, 0.5, 0, 0, 0, 1, 0.1, 2.0, 1.0]]  # splits the box at x = 1
BAR_START = torch.tensor([0.4, 1.0, 0.5, 0.0, 0.0, 0.0])
BAR_GOAL = torch.tensor([1.6, 1.0, 0.5, 0.0, 0.0, 0.0])


def test_a_checker_roadmap_refuses_or_rechecks_another_world(tmp_path, caplog):
    open_checker, walled = _bar_checker([]), _bar_checker(WALL)
    config = PRMConfig(knn="exact", num_samples=300, max_samples=300, seed=0, time_limit=None)
    prm = PRM(open_checker, config)
    assert bool(prm.plan(BAR_START, BAR_GOAL).success)
    path = tmp_path / "open.pt"
    prm.save(path)
    fp = torch.load(path, weights_only=True)["fingerprint"]
    assert fp["kind"] == "checker" and len(fp["digest"]) == 64
    again = PRM.load(path, _bar_checker([]))  # an equal checker, built anew: no warning
    assert not caplog.records
    assert again.roadmap["state"].shape == prm.roadmap["state"].shape
    with pytest.raises(InputError, match="fingerprints differ"):
        PRM.load(path, walled, strict=True)
    with caplog.at_level(logging.WARNING, logger="torchplan"):
        loaded = PRM.load(path, walled)
    assert "fingerprints differ" in caplog.text
    r = loaded.plan(BAR_START, BAR_GOAL)
    assert not bool(r.success)


def test_a_tampered_checker_roadmap_with_its_fingerprint_is_still_safe(tmp_path):
    walled = _bar_checker(WALL)
    config = PRMConfig(
        knn="exact", num_samples=300, max_samples=300, seed=0, time_limit=None, lazy=False
    )
    prm = PRM(walled, config)
    prm.build()
    path = tmp_path / "walled.pt"
    prm.save(path)
    _edit(path, _set("state", lambda s: torch.ones_like(s)))
    _edit(path, _set("proven", lambda s: torch.ones_like(s)))  # claimed certified, too
    loaded = PRM.load(path, walled)
    r = loaded.plan(BAR_START, BAR_GOAL)
    assert not bool(r.success)


def test_randomly_tampered_roadmaps_are_refused_or_safe(tmp_path):
    """Random edits of a roadmap's tensors: each is refused, or the loaded planner's paths
    stay out of the wall."""
    hypothesis = pytest.importorskip("hypothesis")
    from hypothesis import strategies as st

    prm = PRM(closed_wall, _config(lazy=False), space=_space())
    prm.build()
    base = prm.state_dict()
    n, e = prm.num_milestones, int(prm.roadmap["state"].shape[0])

    edits = st.one_of(
        st.tuples(st.just("state"), st.integers(0, e - 1), st.integers(-1, 3)),
        st.tuples(st.just("proven"), st.integers(0, e - 1), st.integers(-1, 8)),
        st.tuples(st.just("edges"), st.integers(0, 3 * e - 1), st.integers(-2, n + 1)),
        st.tuples(st.just("milestones"), st.integers(0, 2 * n - 1), st.floats(-0.5, 1.5)),
        st.tuples(st.just("member"), st.integers(0, n - 1), st.integers(0, 1)),
    )

    @hypothesis.settings(max_examples=30, deadline=None, derandomize=True)
    @hypothesis.given(st.lists(edits, min_size=1, max_size=6), st.booleans())
    def check(changes, lazy):
        state = {
            **base,
            "roadmap": {
                k: v.clone() if isinstance(v, torch.Tensor) else v
                for k, v in base["roadmap"].items()
            },
        }
        road = state["roadmap"]
        for key, at, value in changes:
            flat = road[key].view(-1)
            flat[at] = value
        path = tmp_path / "edited.pt"
        torch.save(state, path)
        try:
            loaded = PRM.load(path, closed_wall, config=_config(lazy=lazy))
        except InputError as exc:
            assert str(path) in str(exc)
            return
        r = loaded.plan(START, GOAL)
        assert not bool(r.success) and not _crosses(r, closed_wall)

    check()


def test_a_roadmap_of_another_space_names_the_file(saved):
    """A 2-D roadmap loaded for a 6-dof checker: the file is named, not a bare error."""
    with pytest.raises(InputError, match="dof") as info:
        PRM.load(saved, _bar_checker(WALL))
    assert str(saved) in str(info.value)


def test_planners_made_from_one_state_do_not_share_their_marks():
    """A planner rebuilt from another's state (another world) records its checks in its own
    tensors: the first planner's edge marks do not change."""
    a = PRM(closed_wall, _config(lazy=True), space=_space())
    a.build()
    before = a.roadmap["state"].clone()
    b = PRM.from_state_dict(a.state_dict(), free)
    assert bool(b.plan(START, GOAL).success)
    b.verify()
    assert torch.equal(a.roadmap["state"], before)
    c = a.to()
    c.plan(START, GOAL)
    assert torch.equal(a.roadmap["state"], before)
