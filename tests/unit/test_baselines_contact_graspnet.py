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
    expected = {(int(i), int(j)) for i, j in torch.nonzero(d < 0.2)}
    assert set(zip(row.tolist(), col.tolist(), strict=True)) == expected


def test_radius_keeps_the_first_neighbours_by_index_as_torch_cluster_cuda():
    """The cap keeps the first ``max_num_neighbors`` points of x (index order) inside the ball, as
    torch_cluster's CUDA kernel (the checkpoint's training), not the nearest ones."""
    rng = np.random.default_rng(2)
    x = torch.as_tensor(rng.uniform(0, 1, (400, 3)), dtype=torch.float32)
    y = x[:30]
    row, col = cgn._radius(x, y, 0.5, max_num_neighbors=8)
    d = torch.cdist(y, x)
    for i in range(30):
        inside = torch.nonzero(d[i] < 0.5).flatten().tolist()
        assert col[row == i].tolist() == inside[:8]
    # the nearest 8 would be a different (much tighter) set for most centres
    nearest = {i: set(torch.topk(d[i], 8, largest=False).indices.tolist()) for i in range(30)}
    assert sum(set(col[row == i].tolist()) != nearest[i] for i in range(30)) > 20


def test_radius_respects_batches():
    x = torch.tensor([[0.0, 0, 0], [0.1, 0, 0], [0.0, 0.1, 0]])
    batch_x = torch.tensor([0, 1, 0])
    row, col = cgn._radius(x, x[:1], 0.5, batch_x, torch.tensor([0]), max_num_neighbors=8)
    assert row.tolist() == [0, 0] and col.tolist() == [0, 2]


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


def _cgn_grasp(contact, baseline, approach, w):
    """A grasp built as cgn-pytorch's ``CGN.build_6d_grasps`` builds it."""
    g = np.eye(4)
    g[:3, 0] = baseline
    g[:3, 2] = approach
    g[:3, 1] = np.cross(approach, baseline)
    g[:3, 3] = np.asarray(contact) - cgn.CGN_GRIPPER_DEPTH_M * np.asarray(approach) + w / 2.0 * np.asarray(baseline)
    return g


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_a_network_grasp_becomes_our_gripper_frame_between_the_fingers(sign):
    """A 4 cm side grasp of a box centred at (0.5, 0, 0.05), contact on its -y face, approach +x:
    in our frame the origin is the box centre (between the fingertips), +Z the approach, +Y the
    closing axis. The network sometimes predicts the baseline the other way with a negative width
    (``sign`` -1): the same grasp, and the same opening."""
    contact = np.array([0.5, -0.02, 0.05])
    approach = np.array([1.0, 0.0, 0.0])
    baseline = sign * np.array([0.0, 1.0, 0.0])
    g = _cgn_grasp(contact, baseline, approach, sign * 0.04)
    pose = cgn.to_gripper_frame(g)
    np.testing.assert_allclose(pose[:3, 3], [0.5, 0.0, 0.05], atol=1e-12)
    np.testing.assert_allclose(pose[:3, 2], approach)
    np.testing.assert_allclose(abs(pose[:3, 1] @ [0.0, 1.0, 0.0]), 1.0)
    np.testing.assert_allclose(pose[:3, :3].T @ pose[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(pose[:3, :3]) == pytest.approx(1.0)
    np.testing.assert_allclose(cgn.grasp_openings(g[None], contact[None]), [0.04])


def _planner_cloud():
    from tests.support.clouds import box_surface, table_points

    cube = box_surface([0.5, 0.0, 0.025], 0.05, spacing=0.004)
    table = table_points(half=0.6, spacing=0.006)
    return cube, table


def test_network_input_is_the_local_region_around_the_target():
    cube, table = _planner_cloud()
    planner = cgn.ContactGraspNetPlanner()
    cloud = planner.network_input(cube, table)
    # the default crop is Contact-GraspNet's local region: a 0.3 m cube (twice the 5 cm extent, clipped)
    assert len(cloud) <= planner.config.max_points
    rest = cloud[len(cube):]
    assert np.all(np.abs(rest[:, :2] - [0.5, 0.0]) < 0.15 + 1e-9)
    assert np.max(np.abs(rest[:, :2] - [0.5, 0.0])) > 0.14
    np.testing.assert_allclose(cloud[: len(cube)], cube)  # under the budget: the target comes in whole
    small = cgn.ContactGraspNetPlanner(cgn.CgnConfig(max_points=1000)).network_input(cube, table)
    assert len(small) == 1000
    share = len(cube) / (len(cube) + len(rest))  # thinned uniformly: the target keeps about its share
    on_cube = np.sum(np.all(np.abs(small - [0.5, 0.0, 0.025]) < 0.026, axis=1))
    assert on_cube == pytest.approx(1000 * share, rel=0.25)
    whole = cgn.ContactGraspNetPlanner(cgn.CgnConfig(crop="none", max_points=10**6)).network_input(cube, table)
    assert len(whole) == len(cube) + len(table)


def test_old_input_is_a_sphere_with_half_the_budget_on_the_target():
    cube, table = _planner_cloud()
    cloud = cgn.ContactGraspNetPlanner(cgn.OLD_INPUT).network_input(cube, table)
    assert len(cloud) == min(cgn.OLD_INPUT.max_points, len(cloud))
    rest = cloud[min(len(cube), cgn.OLD_INPUT.max_points // 2):]
    assert np.all(np.linalg.norm(rest - cube.mean(axis=0), axis=1) <= cgn.OLD_INPUT.crop_radius + 1e-9)


def test_network_input_refuses_an_empty_target():
    with pytest.raises(ValueError, match="empty"):
        cgn.ContactGraspNetPlanner().network_input(np.full((3, 3), np.nan))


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
