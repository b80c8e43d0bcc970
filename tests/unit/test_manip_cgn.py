"""The Contact-GraspNet baseline: the pure-torch stand-ins for torch_geometric's ops against brute
force, the frame conversion, and (when cgn-pytorch is installed) one run on a crafted scene."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import torch

from baselines import contact_graspnet as cgn


def test_fps_spreads_points_and_respects_ratio():
    rng = np.random.default_rng(0)
    pts = torch.as_tensor(rng.uniform(0, 1, (500, 3)), dtype=torch.float32)
    idx = cgn._fps(pts, torch.zeros(500, dtype=torch.long), 0.1)
    assert len(idx) == 50 and len(set(idx.tolist())) == 50 and int(idx[0]) == 0
    chosen = pts[idx]
    # farthest-point sampling: each chosen point is the farthest from the ones before it
    for k in range(1, 10):
        d_prev = torch.cdist(pts, chosen[:k]).min(dim=1).values
        assert torch.isclose(d_prev[idx[k]], d_prev.max())


def test_radius_matches_brute_force_with_neighbour_cap():
    rng = np.random.default_rng(1)
    x = torch.as_tensor(rng.uniform(0, 1, (300, 3)), dtype=torch.float32)
    y = x[:40]
    row, col = cgn._radius(x, y, 0.2, max_num_neighbors=500)
    d = torch.cdist(y, x)
    expected = {(int(i), int(j)) for i, j in torch.nonzero(d <= 0.2)}
    assert set(zip(row.tolist(), col.tolist(), strict=True)) == expected
    row, col = cgn._radius(x, y, 0.5, max_num_neighbors=8)
    counts = torch.bincount(row, minlength=40)
    assert int(counts.max()) <= 8
    for i, j in zip(row.tolist(), col.tolist(), strict=True):  # the nearest ones are kept
        assert d[i, j] <= torch.sort(d[i]).values[7] + 1e-6


def test_knn_interpolate_and_global_max_pool():
    pos_x = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0, 1.0, 0], [5.0, 5, 5]])
    x = torch.tensor([[1.0], [2.0], [3.0], [100.0]])
    out = cgn._knn_interpolate(x, pos_x, pos_x[:3], k=3)
    assert torch.allclose(out, x[:3], atol=1e-4)  # at a source point its own value dominates
    mid = cgn._knn_interpolate(x, pos_x, torch.tensor([[0.5, 0.0, 0.0]]), k=2)
    assert torch.allclose(mid, torch.tensor([[1.5]]))
    pooled = cgn._global_max_pool(x, torch.tensor([0, 0, 1, 1]))
    assert pooled.tolist() == [[2.0], [100.0]]


def test_point_net_conv_max_aggregation_with_pyg_self_loops():
    conv = cgn._point_net_conv_class()(local_nn=None)
    pos_src = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0, 2.0, 0]])
    pos_dst = pos_src[:2]
    x = torch.zeros((3, 0))
    edges = torch.tensor([[1, 2], [0, 0]])  # src 1 -> dst 0, src 2 -> dst 0
    out = conv(x, (pos_src, pos_dst), edges)
    # messages are pos_j - pos_i; dst 0 also gets its self loop (0), dst 1 only its self loop
    assert out.tolist() == [[1.0, 2.0, 0.0], [0.0, 0.0, 0.0]]


def test_to_gripper_frame():
    g = np.eye(4)
    g[:3, :3] = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])  # approach down, baseline +x
    g[:3, 3] = [0.5, 0.0, 0.3]
    pose = cgn.to_gripper_frame(g)
    np.testing.assert_allclose(pose[:3, 2], [0, 0, -1])
    np.testing.assert_allclose(pose[:3, 1], [1, 0, 0])  # our closing axis is CGN's baseline
    np.testing.assert_allclose(pose[:3, 3], [0.5, 0.0, 0.3 - cgn.CGN_GRIPPER_DEPTH_M])
    assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)


def test_stand_ins_only_while_importing():
    """The stand-ins for cgn-pytorch's missing imports are in sys.modules only inside the loader's block."""
    import sys

    missing = cgn.missing_dependencies()
    before = {name: sys.modules.get(name) for name in ("torch_geometric", "meshcat", "importlib_resources")}
    with cgn._stand_ins_while_importing() as notes:
        assert len(notes) == len(missing)
        for name in missing:
            assert sys.modules[name] is not None
        if "torch_geometric" in missing:
            from torch_geometric.nn import fps  # pyright: ignore[reportMissingImports]  -- the stand-in, not installed

            assert fps is cgn._fps
    assert {name: sys.modules.get(name) for name in before} == before


def test_planners_own_their_model():
    first, second = cgn.ContactGraspNetPlanner(), cgn.ContactGraspNetPlanner(cgn.CgnConfig(max_points=3000))
    assert first._model is None and second._model is None  # nothing loads before it is needed
    assert first.config.max_points == cgn.CgnConfig().max_points and second.config.max_points == 3000


@pytest.mark.slow
@pytest.mark.skipif(importlib.util.find_spec("cgn_pytorch") is None, reason="cgn-pytorch not installed (extra 'cgn')")
def test_cgn_plans_on_a_crafted_cube():
    import sys

    from tests.support.clouds import box_surface, table_points

    planner = cgn.ContactGraspNetPlanner(cgn.CgnConfig(max_points=3000))
    ok, why = planner.available()
    assert ok, why
    assert planner.load() is planner.load()  # loaded once, kept by the planner
    assert all(sys.modules.get(name) is None for name in cgn.missing_dependencies())  # no stand-in left behind
    cube = box_surface([0.5, 0.0, 0.025], 0.05, spacing=0.004)
    grasps = planner.plan(cube, table_points(half=0.15, spacing=0.006), object_id=3)
    assert grasps, "no grasp with its contact on the cube"
    assert all(g.object_id == 3 and g.valid and 0 <= g.score <= 1 for g in grasps)
    assert [g.score for g in grasps] == sorted((g.score for g in grasps), reverse=True)
    for g in grasps:
        np.testing.assert_allclose(g.pose[:3, :3].T @ g.pose[:3, :3], np.eye(3), atol=1e-5)
