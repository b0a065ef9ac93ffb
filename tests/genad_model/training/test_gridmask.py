"""GridMask: upstream's stripes, mode 1 hides about a quarter of the image, one mask per sample keyed by its key."""
from __future__ import annotations

import numpy as np
import torch

from genad_model.training.gridmask import GridMask, _stripes


def test_stripes_follow_upstreams_loop():
    # size 10, period 4, width 2, start 1: i < 10 // 4 = 2 stripes at rows 1–2 and 5–6
    assert np.flatnonzero(_stripes(10, 4, 2, 1)).tolist() == [1, 2, 5, 6]
    assert np.flatnonzero(_stripes(9, 3, 1, 0)).tolist() == [0, 3, 6]


def test_mode_1_hides_the_cells_between_the_stripes_about_a_quarter():
    grid = GridMask(p=1.0)
    hidden = []
    for key in range(200):
        m = grid.mask(key, 96, 160)
        assert m.shape == (96, 160) and set(np.unique(m)) <= {0.0, 1.0}
        hide = m == 0
        # the hidden cells are the rows between row stripes × the columns between column stripes
        np.testing.assert_array_equal(hide, np.outer(hide.any(axis=1), hide.any(axis=0)))
        hidden.append(hide.mean())
    # (1 − l/d)² per full period with l = int(d/2 + 0.5): 1/4 for even d, a little less for odd d; the crop of
    # the 1.5× canvas makes single masks vary (a long period may show more of a cell than of a stripe)
    assert 0.2 < np.mean(hidden) < 0.3
    # mode 0 hides the stripes instead: the complement
    m1, m0 = GridMask(p=1.0, mode=1).mask(3, 96, 160), GridMask(p=1.0, mode=0).mask(3, 96, 160)
    np.testing.assert_array_equal(m1, 1 - m0)


def test_a_mask_is_a_function_of_the_key_and_drawn_with_probability_p():
    grid = GridMask()
    np.testing.assert_array_equal(grid.mask(12345, 32, 48), grid.mask(12345, 32, 48))
    drawn = [grid.mask(k, 32, 48) is not None for k in range(1000)]
    assert 0.65 < np.mean(drawn) < 0.75
    assert GridMask(p=0.0).mask(1, 32, 48) is None


def test_one_mask_per_sample_shared_by_its_cameras():
    images = torch.ones(3, 6, 3, 24, 40)
    out = GridMask(p=1.0)(images, [1, 2, 3])
    for b, key in enumerate([1, 2, 3]):
        expected = torch.from_numpy(GridMask(p=1.0).mask(key, 24, 40))
        for c in range(6):
            assert torch.equal(out[b, c, 0], expected) and torch.equal(out[b, c, 2], expected)
    assert not torch.equal(out[0], out[1])
