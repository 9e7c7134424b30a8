"""The OpenCV distance transform returns exactly scipy's distances."""

from __future__ import annotations

import numpy as np
import pytest

from smplicit.geometry.image_ops import distance_to_zero, distance_to_zero_reference


def test_distances_equal_scipys_on_random_masks():
    rng = np.random.default_rng(0)
    for _ in range(200):
        h, w = (int(x) for x in rng.integers(1, 90, 2))
        mask = rng.random((h, w)) < rng.uniform(0.3, 1.0)
        got, want = distance_to_zero(mask), distance_to_zero_reference(mask)
        assert got.dtype == want.dtype == np.float64
        np.testing.assert_array_equal(got, want)


def test_a_person_sized_mask_and_edge_cases():
    mask = np.ones((384, 512), bool)
    mask[150:330, 220:300] = False  # a person's background distance map, inverted
    np.testing.assert_array_equal(distance_to_zero(mask), distance_to_zero_reference(mask))
    for edge in (np.ones((5, 7), bool), np.zeros((5, 7), bool), np.array([[3, 0, 1]])):
        np.testing.assert_array_equal(distance_to_zero(edge), distance_to_zero_reference(edge))
    with pytest.raises(ValueError, match="H, W"):
        distance_to_zero(np.ones((2, 2, 2)))
