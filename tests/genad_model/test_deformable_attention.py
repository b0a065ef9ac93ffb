"""deformable_sampling (the grid_sample form) against a plain loop-based bilinear reference of the CUDA kernel."""
import math

import torch

from genad_model.deformable_attention import deformable_sampling


def _bilinear(level: torch.Tensor, x: float, y: float) -> torch.Tensor:
    """level (h, w, Ch) sampled at normalised (x, y): pixel = loc·size − 0.5, corners outside give zero."""
    h, w, ch = level.shape
    px, py = x * w - 0.5, y * h - 0.5
    x0, y0 = math.floor(px), math.floor(py)
    out = torch.zeros(ch, dtype=level.dtype)
    for yy in (y0, y0 + 1):
        for xx in (x0, x0 + 1):
            if 0 <= xx < w and 0 <= yy < h:
                out += (1 - abs(px - xx)) * (1 - abs(py - yy)) * level[yy, xx]
    return out


def _loop_reference(value, shapes, locations, weights):
    b, _, heads, ch = value.shape
    _, nq, _, _, points, _ = locations.shape
    out = torch.zeros(b, nq, heads * ch, dtype=value.dtype)
    starts = [0]
    for h, w in shapes:
        starts.append(starts[-1] + h * w)
    for i in range(b):
        for q in range(nq):
            for m in range(heads):
                acc = torch.zeros(ch, dtype=value.dtype)
                for lvl, (h, w) in enumerate(shapes):
                    level = value[i, starts[lvl]:starts[lvl + 1], m].reshape(h, w, ch)
                    for p in range(points):
                        x, y = locations[i, q, m, lvl, p].tolist()
                        acc += weights[i, q, m, lvl, p] * _bilinear(level, x, y)
                out[i, q, m * ch:(m + 1) * ch] = acc
    return out


def test_grid_sample_form_equals_the_loop_reference_on_two_levels_with_points_outside():
    g = torch.Generator().manual_seed(0)
    shapes = [(4, 6), (2, 3)]
    b, nq, heads, ch, levels, points = 2, 5, 2, 3, 2, 3
    value = torch.randn(b, sum(h * w for h, w in shapes), heads, ch, generator=g)
    # Uniform in [-0.3, 1.3]: about a third of the points lie (partly) outside the maps.
    locations = torch.rand(b, nq, heads, levels, points, 2, generator=g) * 1.6 - 0.3
    locations[0, 0, 0, 0, 0] = torch.tensor([1.5, -0.5])        # entirely outside: contributes zero
    locations[0, 0, 0, 0, 1] = torch.tensor([0.5 / 6, 0.5 / 4])  # exactly the first pixel centre
    weights = torch.rand(b, nq, heads, levels, points, generator=g)
    outside = ((locations < 0) | (locations > 1)).any(-1)
    assert outside.float().mean() > 0.2

    got = deformable_sampling(value, shapes, locations, weights)
    expected = _loop_reference(value, shapes, locations, weights)
    assert got.shape == (b, nq, heads * ch)
    assert torch.allclose(got, expected, atol=1e-5)


def test_a_point_on_a_pixel_centre_returns_that_pixel_times_its_weight():
    value = torch.arange(12, dtype=torch.float32).view(1, 12, 1, 1)     # one 3×4 level, value = flat index
    row, col = 2, 1
    locations = torch.tensor([(col + 0.5) / 4, (row + 0.5) / 3]).view(1, 1, 1, 1, 1, 2)
    out = deformable_sampling(value, [(3, 4)], locations, torch.full((1, 1, 1, 1, 1), 0.5))
    assert out.item() == 0.5 * (row * 4 + col)


def test_gradients_flow_to_values_and_locations():
    g = torch.Generator().manual_seed(1)
    value = torch.randn(1, 12, 1, 2, generator=g, dtype=torch.float64, requires_grad=True)
    locations = (0.1 + 0.8 * torch.rand(1, 3, 1, 1, 2, 2, generator=g, dtype=torch.float64)).requires_grad_()
    weights = torch.rand(1, 3, 1, 1, 2, generator=g, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda v, l: deformable_sampling(v, [(3, 4)], l, weights), (value, locations))
