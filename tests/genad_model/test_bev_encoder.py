"""BEV encoder: camera projection of the pillar anchors, previous-BEV alignment, the two attentions checked by
hand on identity projections, and the whole encoder (shapes, per-sample history, gradients, input errors)."""
import dataclasses
import math

import pytest
import torch

from genad_data.classes import CAMERA_CHANNELS
from genad_model.bev_encoder import BEVEncoder, align_previous_bev
from genad_model.config import tiny
from genad_model.spatial_attention import (
    SpatialCrossAttention,
    pillar_anchors,
    project_to_cameras,
)
from genad_model.synthetic_batch import camera_matrices, synthetic_batch
from genad_model.temporal_attention import TemporalSelfAttention, bev_reference_points

GEOMETRY = tiny().geometry     # x (-30, 30) m in 24 rows of 2.5 m, y (-15, 15) m in 24 columns of 1.25 m


def _pinhole(forward: bool) -> torch.Tensor:
    """A camera 1.5 m ahead of the rear axle, 1.5 m high, looking along +x (or −x); f = 100 px, centre (80, 48)."""
    s = 1.0 if forward else -1.0
    ego2cam = torch.tensor([[0.0, -s, 0.0, 0.0],            # image right = −y (forward camera)
                            [0.0, 0.0, -1.0, 1.5],          # image down = −z
                            [s, 0.0, 0.0, -1.5 * s],        # depth along ±x
                            [0.0, 0.0, 0.0, 1.0]])
    intrinsics = torch.tensor([[100.0, 0.0, 80.0, 0.0], [0.0, 100.0, 48.0, 0.0], [0.0, 0.0, 1.0, 0.0],
                               [0.0, 0.0, 0.0, 1.0]])
    return intrinsics @ ego2cam


def test_projection_gives_hand_computed_pixels_and_visibility():
    ego2img = torch.stack([_pinhole(True), _pinhole(False)])[None]          # (1, 2, 4, 4)
    points = torch.tensor([
        [11.5, 0.0, 1.5],     # 10 m ahead at camera height → the principal point (80, 48)
        [21.5, 4.0, 0.5],     # depth 20, 4 m left, 1 m low → (80 − 100·4/20, 48 + 100·1/20) = (60, 53)
        [-8.5, 0.0, 1.5],     # behind the front camera; 10 m in front of the rear one
        [6.5, 10.0, 1.5],     # depth 5, 10 m left → u = 80 − 200 < 0: left of the image
        [11.5, 8.0, 1.5],     # u = 80 − 100·8/10 = 0 exactly: on the border, not inside (strict)
        [1.5, 0.0, 1.5],      # depth 0
    ])
    uv, visible = project_to_cameras(points, ego2img, (96, 160))
    assert uv.shape == (1, 2, 6, 2) and visible.shape == (1, 2, 6)
    assert torch.allclose(uv[0, 0, 0], torch.tensor([80 / 160, 48 / 96]))
    assert torch.allclose(uv[0, 0, 1], torch.tensor([60 / 160, 53 / 96]))
    assert torch.allclose(uv[0, 1, 2], torch.tensor([80 / 160, 48 / 96]))
    assert torch.allclose(uv[0, 0, 3, 0], torch.tensor(-120 / 160))
    assert visible[0, 0].tolist() == [True, True, False, False, False, False]
    assert visible[0, 1].tolist() == [False, False, True, False, False, False]


def test_pillar_anchors_are_cell_centres_at_evenly_spaced_heights():
    anchors = pillar_anchors(GEOMETRY)
    assert anchors.shape == (24 * 24, 4, 3)
    # z range (−0.5, 3.5) m in 4 slices of 1 m → slice centres 0, 1, 2, 3 m.
    assert anchors[0, :, 2].tolist() == [0.0, 1.0, 2.0, 3.0]
    assert anchors[0, 0, :2].tolist() == [-30 + 1.25, -15 + 0.625]
    row, col = 5, 17          # cell index r·bev_w + c
    assert torch.allclose(anchors[row * 24 + col, 2, :2], torch.tensor([-30 + 2.5 * 5.5, -15 + 1.25 * 17.5]))
    assert torch.allclose(bev_reference_points(GEOMETRY)[row * 24 + col], torch.tensor([5.5 / 24, 17.5 / 24]))


def test_one_cell_forward_moves_the_content_one_cell_behind():
    prev = torch.randn(1, 24 * 24, 3, generator=torch.Generator().manual_seed(0))
    motion = torch.tensor([[GEOMETRY.cell_x_m, 0.0, 0.0]])
    aligned = align_previous_bev(prev, motion, GEOMETRY).view(24, 24, 3)
    grid = prev.view(24, 24, 3)
    assert torch.allclose(aligned[:-1], grid[1:], atol=1e-5)      # what was at row r + 1 is now at row r
    assert torch.equal(aligned[-1], torch.zeros(24, 3))            # the new front row has no history


def test_forward_translation_and_yaw_line_up_with_hand_transformed_cell_centres():
    # Channels hold the previous frame's metric x, y of each cell and a constant 1. Bilinear interpolation
    # reproduces linear functions exactly, so each current cell must read its own centre's position in the
    # previous frame: p_prev = R(30°)·p_cur + (7.5, 0), R = [[√3/2, −1/2], [1/2, √3/2]].
    h, w = GEOMETRY.bev_h, GEOMETRY.bev_w
    xs = [-30 + 2.5 * (r + 0.5) for r in range(h)]
    ys = [-15 + 1.25 * (c + 0.5) for c in range(w)]
    prev = torch.tensor([[[x, y, 1.0] for y in ys] for x in xs]).view(1, h * w, 3)
    aligned = align_previous_bev(prev, torch.tensor([[3 * 2.5, 0.0, math.radians(30.0)]]), GEOMETRY).view(h, w, 3)
    c, s = math.sqrt(3) / 2, 0.5
    inside = outside = 0
    for r, x in enumerate(xs):
        for col, y in enumerate(ys):
            xp, yp = c * x - s * y + 7.5, s * x + c * y
            # fractional pixel coordinates in the previous grid
            pr, pc = (xp + 30) / 2.5 - 0.5, (yp + 15) / 1.25 - 0.5
            if 0 <= pr <= h - 1 and 0 <= pc <= w - 1:
                inside += 1
                assert torch.allclose(aligned[r, col], torch.tensor([xp, yp, 1.0]), atol=1e-4), (r, col)
            elif not (-1 < pr < h and -1 < pc < w):
                outside += 1
                assert torch.equal(aligned[r, col], torch.zeros(3)), (r, col)
    assert inside > 200 and outside > 50


def _identity(linear: torch.nn.Linear) -> None:
    with torch.no_grad():
        linear.weight.copy_(torch.eye(linear.weight.shape[0]))
        linear.bias.zero_()


def test_temporal_attention_averages_the_two_queues_at_its_sampling_points():
    # Identity projections, uniform weights and every point one cell ahead (+x, the next row): the output is
    # query + mean(aligned prev, initial query) read at (r + 1, c), or query + query(r + 1, c) without history.
    g = torch.Generator().manual_seed(0)
    h, w, d = 4, 5, 4
    tsa = TemporalSelfAttention(d, heads=2, points=3, bev_hw=(h, w), dropout=0.0)
    _identity(tsa.value_proj)
    _identity(tsa.output_proj)
    with torch.no_grad():
        tsa.sampling_offsets.weight.zero_()
        tsa.sampling_offsets.bias.copy_(torch.tensor([0.0, 1.0]).repeat(2 * 2 * 3))   # (column, row) offsets
    query, pos, initial, prev = (torch.randn(2, h * w, d, generator=g) for _ in range(4))
    reference = bev_reference_points(dataclasses.replace(GEOMETRY, bev_h=h, bev_w=w))
    out = tsa(query, pos, initial, prev, torch.tensor([True, False]), reference).view(2, h, w, d)
    grid = lambda t: t.view(2, h, w, d)
    q = grid(query)
    expected_history = q[0].clone()
    expected_history[:-1] += (grid(prev)[0, 1:] + grid(initial)[0, 1:]) / 2
    expected_alone = q[1].clone()
    expected_alone[:-1] += q[1, 1:]
    assert torch.allclose(out[0], expected_history, atol=1e-5)
    assert torch.allclose(out[1], expected_alone, atol=1e-5)


def test_spatial_attention_averages_over_the_cameras_that_see_the_query():
    # Identity projections, zero offsets and uniform weights: camera k contributes the mean of its tokens at
    # the Z anchor projections (placed on pixel centres), kept only where some anchor is visible.
    g = torch.Generator().manual_seed(0)
    fh, fw, d = 3, 4, 4
    sca = SpatialCrossAttention(d, heads=1, anchors=2, points_per_anchor=2, dropout=0.0)
    _identity(sca.value_proj)
    _identity(sca.output_proj)
    with torch.no_grad():
        sca.sampling_offsets.bias.zero_()
    tokens = torch.randn(1, 2, fh * fw, d, generator=g)
    query = torch.randn(1, 3, d, generator=g)
    pixels = torch.tensor([[[(0, 0), (2, 3)], [(1, 1), (1, 2)], [(0, 3), (2, 0)]],          # camera 0: (row, col)
                           [[(2, 2), (0, 1)], [(2, 1), (0, 0)], [(1, 0), (1, 3)]]])         # camera 1
    uv = torch.stack([(pixels[..., 1] + 0.5) / fw, (pixels[..., 0] + 0.5) / fh], -1)[None].float()
    visible = torch.tensor([[[True, False], [False, True], [False, False]],
                            [[False, False], [True, True], [False, False]]])[None]
    out = sca(query, tokens, (fh, fw), uv, visible)
    read = lambda cam, q: tokens[0, cam, pixels[cam, q, :, 0] * fw + pixels[cam, q, :, 1]].mean(0)
    expected = torch.stack([query[0, 0] + read(0, 0),
                            query[0, 1] + (read(0, 1) + read(1, 1)) / 2,
                            query[0, 2]])
    assert torch.allclose(out[0], expected, atol=1e-5)


def _inputs(config, b, seed):
    batch = synthetic_batch(config, batch_size=b, seed=seed, with_targets=False)
    g = torch.Generator().manual_seed(seed)
    geo = config.geometry
    h, w = geo.image_hw[0] // 16, geo.image_hw[1] // 16
    features = torch.randn(b, 6, config.dim, h, w, generator=g)
    prev = torch.randn(b, geo.bev_h * geo.bev_w, config.dim, generator=g)
    return features, batch.ego2img[:, -1], prev, batch.ego_motion[:, -1], batch.ego_state[:, -1]


def test_output_shape_with_and_without_previous_bev():
    torch.manual_seed(0)
    config = tiny()
    encoder = BEVEncoder(config).eval()
    features, ego2img, _, motion, _ = _inputs(config, 2, seed=0)
    with torch.no_grad():
        first = encoder(features, ego2img, None, torch.zeros(2, dtype=torch.bool), motion)
        second = encoder(features, ego2img, first, torch.ones(2, dtype=torch.bool), motion)
    assert first.shape == second.shape == (2, 24 * 24, config.dim)
    assert torch.isfinite(second).all() and not torch.allclose(first, second)


def test_a_sample_without_history_matches_running_it_alone_without_prev_bev():
    torch.manual_seed(0)
    config = tiny()
    encoder = BEVEncoder(config).eval()
    features, ego2img, prev, motion, _ = _inputs(config, 2, seed=1)
    with torch.no_grad():
        mixed = encoder(features, ego2img, prev, torch.tensor([True, False]), motion)
        alone_without = encoder(features[1:], ego2img[1:], None, torch.tensor([False]), motion[1:])
        alone_with = encoder(features[:1], ego2img[:1], prev[:1], torch.tensor([True]), motion[:1])
        no_history = encoder(features[:1], ego2img[:1], None, torch.tensor([False]), motion[:1])
    assert torch.allclose(mixed[1], alone_without[0], atol=1e-5)
    assert torch.allclose(mixed[0], alone_with[0], atol=1e-5)
    assert not torch.allclose(mixed[0], no_history[0], atol=1e-3)      # the previous BEV is used


def test_gradients_reach_the_queries_and_both_attentions():
    torch.manual_seed(0)
    config = tiny()
    config = config.replace(bev=dataclasses.replace(config.bev, use_ego_status=True))
    encoder = BEVEncoder(config).train()
    features, ego2img, prev, motion, ego_state = _inputs(config, 2, seed=2)
    features.requires_grad_()
    out = encoder(features, ego2img, prev, torch.tensor([True, False]), motion, ego_state)
    out.square().mean().backward()
    assert features.grad.abs().sum() > 0
    checked = [("bev_queries.weight", encoder.bev_queries.weight), ("camera_embed", encoder.camera_embed),
               ("level_embed", encoder.level_embed)]
    checked += [(f"ego_mlp.{n}", p) for n, p in encoder.ego_mlp.named_parameters()]
    for i, layer in enumerate(encoder.layers):
        checked += [(f"layers.{i}.temporal.{n}", p) for n, p in layer.temporal.named_parameters()]
        checked += [(f"layers.{i}.spatial.{n}", p) for n, p in layer.spatial.named_parameters()]
    for name, p in checked:
        assert p.grad is not None and p.grad.abs().sum() > 0, name


def test_wrong_inputs_give_clear_errors():
    config = tiny()
    encoder = BEVEncoder(config)
    features, ego2img, prev, motion, _ = _inputs(config, 2, seed=3)
    valid = torch.ones(2, dtype=torch.bool)
    with pytest.raises(ValueError, match=r"features must be \(B, 6, 64, h, w\)"):
        encoder(features[:, :5], ego2img, prev, valid, motion)
    with pytest.raises(ValueError, match=r"prev_bev must have shape \(2, 576, 64\)"):
        encoder(features, ego2img, prev[:, :10], valid, motion)
    with pytest.raises(ValueError, match=r"ego_motion must have shape \(2, 3\)"):
        encoder(features, ego2img, prev, valid, motion[:, :2])
    with_status = BEVEncoder(config.replace(bev=dataclasses.replace(config.bev, use_ego_status=True)))
    with pytest.raises(ValueError, match="ego_state"):
        with_status(features, ego2img, prev, valid, motion)


def test_rig_cameras_see_the_bev_cells_in_their_direction():
    # End to end through the nominal nuScenes rig of the synthetic batches: a pillar anchor 12 m ahead on the
    # centre line is seen by CAM_FRONT only among {front, back}; 12 m behind by CAM_BACK; 10 m to the left by
    # a left camera, not a right one (camera order: genad_data.classes.CAMERA_CHANNELS).
    config = tiny()
    ego2img = camera_matrices(config.geometry.image_hw)[None]
    points = torch.tensor([[12.0, 0.0, 1.0], [-12.0, 0.0, 1.0], [1.0, 10.0, 1.0], [1.0, -10.0, 1.0]])
    _, visible = project_to_cameras(points, ego2img, config.geometry.image_hw)
    seen = {name: visible[0, i].tolist() for i, name in enumerate(CAMERA_CHANNELS)}
    assert seen["CAM_FRONT"][0] and not seen["CAM_BACK"][0]
    assert seen["CAM_BACK"][1] and not seen["CAM_FRONT"][1]
    assert (seen["CAM_FRONT_LEFT"][2] or seen["CAM_BACK_LEFT"][2]) and not (seen["CAM_FRONT_RIGHT"][2] or seen["CAM_BACK_RIGHT"][2])
    assert (seen["CAM_FRONT_RIGHT"][3] or seen["CAM_BACK_RIGHT"][3]) and not (seen["CAM_FRONT_LEFT"][3] or seen["CAM_BACK_LEFT"][3])
