"""World construction, stacking, devices and dtypes, and bad input."""

from __future__ import annotations

import pytest
import torch

import torchplan as tp
from torchplan.errors import DeviceError, DTypeError, InputError, NonFiniteError, ShapeError

BOX = [0.3, 0.0, 0.0, 0, 0, 0, 1, 0.2, 0.2, 0.2]


def test_device_and_dtype_follow(device):
    for dtype in (torch.float32, torch.float64):
        world = tp.World(cuboids=[BOX], spheres=[[0, 0, 1, 0.1]]).to(device, dtype)
        pts = torch.tensor([[0.3, 0.0, 0.3], [0.0, 0.0, 1.0]], device=device, dtype=dtype)
        d = world.distance(pts)
        assert d.device == pts.device and d.dtype == dtype
        torch.testing.assert_close(d, torch.tensor([0.2, -0.1], device=device, dtype=dtype))


def test_stack_pads_with_inert_entries_and_matches_each_world():
    w1 = tp.World(cuboids=[BOX, [0, 0.5, 0, 0, 0, 0, 1, 0.1, 0.1, 0.1]])
    w2 = tp.World(
        cylinders=[[0, 0, 0.5, 0, 0, 0, 1, 0.2, 0.05]], capsules=[[0, 0, 0, 1, 0, 0, 0.02]]
    )
    w3 = tp.World()
    stacked = tp.World.stack([w1, w2, w3])
    assert stacked.batch_size == 3 and stacked.cuboids.shape == (3, 2, 10)
    assert stacked.counts["cuboids"].tolist() == [2, 0, 0]
    pts = torch.rand(3, 50, 3) - 0.5
    d = stacked.distance(pts)
    torch.testing.assert_close(d[0], w1.distance(pts[0]))
    torch.testing.assert_close(d[1], w2.distance(pts[1]))
    assert (d[2] > 1e3).all()  # only inert padding, far away
    again = tp.World.stack([stacked, w1])
    assert again.batch_size == 4
    torch.testing.assert_close(again.distance(pts[[0, 1, 2, 0]])[3], d[0])
    # bounds ignore the padding
    b = stacked.bounds()
    assert torch.isinf(b[2]).all() and b[0, 1, 0].item() == pytest.approx(0.4)


def test_stacked_distance_needs_the_batch_dimension():
    stacked = tp.World.stack([tp.World(cuboids=[BOX])] * 2)
    with pytest.raises(ShapeError, match="stacked world holds 2"):
        stacked.distance(torch.zeros(5, 3))


@pytest.mark.parametrize(
    ("kwargs", "error", "match"),
    [
        ({"cuboids": [[0, 0, 0, 0, 0, 0, 1, 1, 1]]}, ShapeError, r"\(K, 10\)"),
        ({"spheres": [[0, 0, float("nan"), 1]]}, NonFiniteError, "NaN"),
        ({"spheres": [[0, 0, 0, -1]]}, InputError, ">= 0"),
        ({"cylinders": [[0, 0, 0, 0, 0, 0, 0, 1, 1]]}, InputError, "non-zero"),
        ({"capsules": "abc"}, InputError, "capsules"),
        ({"grid_resolution": 0}, InputError, "grid_resolution"),
        ({"dtype": torch.int32}, DTypeError, "floating"),
        ({"points": torch.zeros(4, 2)}, ShapeError, r"\(N, 3\)"),
    ],
)
def test_bad_construction(kwargs, error, match):
    with pytest.raises(error, match=match):
        tp.World(**kwargs)


def test_bad_distance_queries():
    world = tp.World(cuboids=[BOX])
    with pytest.raises(ShapeError, match=r"\(\.\.\., 3\)"):
        world.distance(torch.zeros(4, 2))
    with pytest.raises(DTypeError):
        world.distance(torch.zeros(4, 3, dtype=torch.int64))
    with pytest.raises(DTypeError, match="float32"):
        world.distance(torch.zeros(4, 3, dtype=torch.float64))
    with pytest.raises(NonFiniteError):
        world.distance(torch.tensor([[0.0, float("nan"), 0.0]]))
    with pytest.raises(DeviceError):
        world.distance(torch.zeros(4, 3, device="meta"))
    with pytest.raises(InputError, match="World"):
        world.distance([[0.0, 0.0, 0.0]])


def test_bad_stacks():
    with pytest.raises(InputError, match="non-empty"):
        tp.World.stack([])
    with pytest.raises(DTypeError):
        tp.World.stack([tp.World(), tp.World(dtype=torch.float64)])
    with pytest.raises(DeviceError):
        tp.World.stack([tp.World(), tp.World(device="meta")])


def test_repr_names_the_contents():
    text = repr(tp.World(cuboids=[BOX], spheres=[[0, 0, 0, 1]]))
    assert "cuboids=1" in text and "spheres=1" in text and "float32" in text


@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_distances_keep_full_precision_when_tf32_is_allowed():
    world = tp.World(cuboids=[BOX], cylinders=[[0, 0, 0.5, 0, 0, 0.38, 0.92, 0.2, 0.05]])
    world = world.to("cuda")
    pts = torch.rand(10_000, 3, device="cuda") - 0.5
    exact = world.distance(pts)
    before = torch.get_float32_matmul_precision()
    try:
        torch.set_float32_matmul_precision("high")
        torch.testing.assert_close(world.distance(pts), exact, rtol=0, atol=1e-6)
    finally:
        torch.set_float32_matmul_precision(before)
