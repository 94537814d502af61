"""Fixed-seed cases whose outputs are pinned in ``expected.pt``: kNN, a planned path, a batched
environment rollout, a sphere fit and a collision check.

``python -m tests.golden.cases`` rewrites ``expected.pt``; do that only for a change that is
meant to alter these outputs, and say so in the commit.
"""

from __future__ import annotations

from pathlib import Path

import torch

EXPECTED = Path(__file__).with_name("expected.pt")


def _uniform(n: int, dim: int, seed: int) -> torch.Tensor:
    return torch.rand(n, dim, generator=torch.Generator().manual_seed(seed))


def knn_cases() -> dict[str, torch.Tensor]:
    from torchplan.knn import LSHConfig, LSHIndex, knn_brute

    out = {}
    sets = {"u7": (4000, 7, 1), "u14": (3000, 14, 2), "u3": (2000, 3, 3)}
    for name, (n, dim, seed) in sets.items():
        pts = _uniform(n, dim, seed)
        # float32 ranking only, so the pinned outputs do not depend on the CPU's bfloat16 units
        res = LSHIndex(pts, LSHConfig(seed=0, bf16_scan=False)).all_knn(10)
        out[f"knn_{name}_idx"], out[f"knn_{name}_dists"] = res.idx, res.dists
        q = _uniform(300, dim, seed + 100)
        res = LSHIndex(pts, LSHConfig(seed=0, num_tables=2, bf16_scan=False)).query(q, 5)
        out[f"knnq_{name}_idx"], out[f"knnq_{name}_dists"] = res.idx, res.dists
        ex = knn_brute(pts, 5, queries=q)
        out[f"brute_{name}_idx"], out[f"brute_{name}_dists"] = ex.idx, ex.dists
    return out


def prm_cases() -> dict[str, torch.Tensor]:
    from torchplan.planners import PRM, BoxSpace, PRMConfig

    def wall(q: torch.Tensor) -> torch.Tensor:
        x, y = q[..., 0], q[..., 1]
        return ~(((x - 0.5).abs() < 0.05) & ((y - 0.5).abs() >= 0.03))

    space = BoxSpace(torch.zeros(2), torch.ones(2), resolution=0.005)
    out = {}
    start, goal = torch.tensor([[0.1, 0.5], [0.2, 0.2]]), torch.tensor([[0.9, 0.55], [0.8, 0.9]])
    for lazy, knn in ((False, "exact"), (True, "lsh")):
        cfg = PRMConfig(
            knn=knn, num_samples=2000, lazy=lazy, seed=0, time_limit=None, shortcut_rounds=4
        )
        r = PRM(wall, cfg, space=space).plan(start, goal)
        out[f"prm_lazy{int(lazy)}_path"] = r.path
        out[f"prm_lazy{int(lazy)}_lengths"] = r.lengths
        out[f"prm_lazy{int(lazy)}_status"] = r.status
    return out


def env_cases() -> dict[str, torch.Tensor]:
    import gymnasium as gym

    import torchplan.envs  # noqa: F401  (registers the environments)

    out = {}
    for env_id in ("torchplan/Maze2D-v0", "torchplan/PandaReach-v0", "torchplan/PianoMover-v0"):
        venv = gym.make_vec(env_id, num_envs=6)
        obs, _ = venv.reset(seed=3)
        g = torch.Generator().manual_seed(4)
        rows = [obs["observation"]]
        for _ in range(12):
            a = torch.rand(6, *venv.single_action_space.shape, generator=g) * 2 - 1
            obs, reward, term, trunc, _ = venv.step(a.to(obs["observation"]))
            rows += [obs["observation"], reward[:, None], term[:, None], trunc[:, None]]
        key = env_id.split("/")[1].split("-")[0]
        out[f"env_{key}"] = torch.cat([torch.as_tensor(r, dtype=torch.float64) for r in rows], 1)
        venv.close()
    return out


def fit_cases() -> dict[str, torch.Tensor]:
    import trimesh

    from torchplan.robot import SphereFitConfig, fit_spheres

    out = {}
    meshes = {
        "box": trimesh.creation.box(extents=(0.3, 0.1, 0.05)),
        "cyl": trimesh.creation.cylinder(radius=0.04, height=0.25, sections=24),
    }
    for name, mesh in meshes.items():
        fit = fit_spheres(mesh, SphereFitConfig(tolerance=0.002, cache=False))
        out[f"fit_{name}"] = torch.as_tensor(fit.spheres, dtype=torch.float64)
    return out


def collision_cases() -> dict[str, torch.Tensor]:
    import torchplan as tp

    robot = tp.Robot.builtin("panda")
    world = tp.World(
        cuboids=[
            [0.5, 0.0, 0.3, 0, 0, 0, 1, 0.2, 0.6, 0.05],
            [0.0, 0.6, 0.5, 0, 0, 0, 1, 0.3, 0.1, 0.8],
        ],
        spheres=[[0.4, -0.3, 0.6, 0.12]],
    )
    checker = tp.CollisionChecker(robot, world)
    g = torch.Generator().manual_seed(5)
    q = robot.lower + (robot.upper - robot.lower) * torch.rand(500, robot.dof, generator=g)
    return {
        "col_valid": checker.is_valid(q),
        "col_dist": checker.distance(q).detach(),
        "col_motion": checker.is_motion_valid(q[:250], q[250:]),
        "col_spheres": robot.spheres(q[:20]),
    }


CASES = {
    "knn": knn_cases,
    "prm": prm_cases,
    "env": env_cases,
    "fit": fit_cases,
    "collision": collision_cases,
}


def compute() -> dict[str, torch.Tensor]:
    out = {}
    for fn in CASES.values():
        out.update(fn())
    return out


if __name__ == "__main__":
    torch.save(compute(), EXPECTED)
    print(f"wrote {EXPECTED}")
