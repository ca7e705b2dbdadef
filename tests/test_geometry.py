import math

import numpy as np
import pytest

from planner_service.geometry import boxes_overlap, from_frame, to_frame


def box(x, y, yaw=0.0, length=4.0, width=2.0):
    return np.array([x, y, yaw, length, width])


def test_touching_boxes_overlap():
    assert boxes_overlap(box(0, 0), box(4.0, 0))  # end to end, touching
    assert boxes_overlap(box(0, 0), box(0, 2.0))  # side by side, touching


def test_separate_boxes_do_not_overlap():
    assert not boxes_overlap(box(0, 0), box(4.2, 0))
    assert not boxes_overlap(box(0, 0), box(0, 2.2))
    # back to back 10 m apart: the reference's one-sided test reported this as a collision
    assert not boxes_overlap(box(0, 0, length=4.5, width=1.8), box(10, 0, length=4.5, width=1.8))


def test_rotated_cases():
    # a box rotated 45 deg whose corner pokes into the other box
    d = 2.0 + math.sqrt(2) * 1.0 - 0.1  # corner reach of a 2x2 square rotated 45 deg is sqrt(2)
    assert boxes_overlap(box(0, 0), box(d, 0, math.pi / 4, 2.0, 2.0))
    assert not boxes_overlap(box(0, 0), box(d + 0.3, 0, math.pi / 4, 2.0, 2.0))
    # diagonal neighbours: axis-aligned bounding boxes would overlap, the true boxes do not
    assert not boxes_overlap(box(0, 0, math.pi / 4, 6.0, 1.0), box(2.0, -2.0, math.pi / 4, 6.0, 1.0))


def test_symmetric_and_broadcast():
    rng = np.random.default_rng(0)
    a = np.concatenate([rng.uniform(-5, 5, (200, 2)), rng.uniform(-3, 3, (200, 1)), rng.uniform(2, 5, (200, 2))], 1)
    b = np.concatenate([rng.uniform(-5, 5, (200, 2)), rng.uniform(-3, 3, (200, 1)), rng.uniform(2, 5, (200, 2))], 1)
    assert (boxes_overlap(a, b) == boxes_overlap(b, a)).all()
    assert boxes_overlap(a[:, None], b[None]).shape == (200, 200)


def test_frame_round_trip():
    rng = np.random.default_rng(1)
    xy = rng.normal(size=(10, 2)) * 20
    yaw = rng.uniform(-3, 3, 10)
    o, oyaw = np.array([3.0, -7.0]), 1.1
    lxy, lyaw = to_frame(xy, yaw, o, oyaw)
    back, byaw = from_frame(lxy, lyaw, o, oyaw)
    assert np.allclose(back, xy)
    assert np.allclose(np.cos(byaw - yaw), 1.0)
    # a point straight ahead of the origin lands on +x
    ahead, _ = to_frame(o + 5 * np.array([[math.cos(oyaw), math.sin(oyaw)]]), np.zeros(1), o, oyaw)
    assert np.allclose(ahead, [[5.0, 0.0]])


def test_the_torch_pair_equals_the_numpy_pair_and_broadcasts_over_origins():
    torch = pytest.importorskip("torch")
    from planner_service.model import geometry as tg

    rng = np.random.default_rng(2)
    xy, yaw = rng.normal(size=(6, 2)) * 30, rng.uniform(-3, 3, 6)
    origins, oyaws = rng.normal(size=(4, 2)) * 10, rng.uniform(-3, 3, 4)
    t = lambda a: torch.tensor(a, dtype=torch.float64)  # noqa: E731
    lxy, lyaw = tg.to_frame(t(xy)[None], t(yaw)[None], t(origins)[:, None], t(oyaws)[:, None])  # [4, 6, 2], [4, 6]
    assert lxy.shape == (4, 6, 2) and lyaw.shape == (4, 6)
    for i in range(4):
        nxy, nyaw = to_frame(xy, yaw, origins[i], oyaws[i])
        np.testing.assert_allclose(lxy[i].numpy(), nxy, atol=1e-12)
        np.testing.assert_allclose(lyaw[i].numpy(), nyaw, atol=1e-12)
    back, byaw = tg.from_frame(lxy, lyaw, t(origins)[:, None], t(oyaws)[:, None])
    np.testing.assert_allclose(back.numpy(), np.broadcast_to(xy, (4, 6, 2)), atol=1e-9)
    np.testing.assert_allclose(np.cos(byaw.numpy() - yaw), 1.0, atol=1e-12)
    assert (lyaw.abs() <= math.pi).all()
    _, raw = tg.to_frame(t(xy), t(yaw + 10.0), t(origins[0]), t(oyaws[0]), wrap=False)
    np.testing.assert_allclose(raw.numpy(), yaw + 10.0 - oyaws[0])
