"""post.bins: the O(n) bin lookup against numpy's binary search."""

from __future__ import annotations

import numpy as np
import pytest

from post import bins


def _reference(s: np.ndarray, edges: np.ndarray) -> np.ndarray:
    nbin = len(edges) - 1
    idx = np.searchsorted(edges, s, side="right") - 1
    idx = np.where(s == edges[-1], nbin - 1, idx)
    return np.where((idx >= 0) & (idx < nbin), idx, -1)


@pytest.mark.parametrize(("length", "bin_m"), [(3.34, 0.02), (1.0, 0.1), (0.3, 0.3),
                                                (2.0, 0.07), (5.0, 1e-3)])
def test_bin_index_matches_the_binary_search(length: float, bin_m: float) -> None:
    edges = bins.bin_edges(length, bin_m)
    rng = np.random.default_rng(7)
    s = np.concatenate([
        rng.uniform(-0.1 * length, 1.1 * length, 20000),
        edges, np.nextafter(edges, -np.inf), np.nextafter(edges, np.inf),
        [np.nan, np.inf, -np.inf, 0.0, length],
    ])
    np.testing.assert_array_equal(bins.bin_index(s, edges), _reference(s, edges))


def test_bin_index_of_unequal_edges_uses_the_search() -> None:
    edges = np.array([0.0, 0.1, 0.5, 0.6, 2.0])
    s = np.array([-1.0, 0.0, 0.05, 0.1, 0.49, 0.5, 0.59, 1.9, 2.0, 2.1, np.nan])
    np.testing.assert_array_equal(bins.bin_index(s, edges), [-1, 0, 0, 1, 1, 2, 2, 3, 3, -1, -1])
    np.testing.assert_array_equal(bins.bin_index(s, edges), _reference(s, edges))
