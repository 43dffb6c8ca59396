"""Bins along the channel: the s-intervals every profile of the report is given on."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from coupler.errors import PostError

__all__ = ["bin_edges", "bin_index"]


def bin_edges(length: float, bin_m: float) -> NDArray[np.float64]:
    """Bin edges from 0 to ``length`` every ``bin_m``; the last bin may be shorter."""
    if not (bin_m > 0 and math.isfinite(bin_m)):
        raise PostError(f"bin length must be > 0 m, got {bin_m!r}")
    if bin_m > length:
        raise PostError(f"bin length {bin_m:g} m exceeds the channel length {length:g} m")
    nbin = max(1, math.ceil(length / bin_m - 1e-9))
    edges = np.minimum(np.arange(nbin + 1) * bin_m, length)
    edges[-1] = length
    return edges


def bin_index(s: NDArray[np.float64], edges: NDArray[np.float64]) -> NDArray[np.int64]:
    """Bin of each ``s`` (``-1`` outside the edges or NaN; ``s == edges[-1]`` is in the last).

    The same as ``searchsorted(edges, s, "right") - 1``, in O(n) for the equal bins
    of :func:`bin_edges`: a division guesses the bin and comparisons with the edges
    themselves correct it, so a value on an edge lands where the search puts it.
    """
    edges = np.asarray(edges, dtype=float)
    s = np.asarray(s, dtype=float)
    nbin = len(edges) - 1
    step = edges[1] - edges[0] if nbin >= 1 else 0.0
    inner = np.diff(edges[:-1])
    if nbin < 1 or not step > 0 or (len(inner) and np.ptp(inner) > 1e-9 * step):
        idx = np.searchsorted(edges, s, side="right") - 1
    else:
        with np.errstate(invalid="ignore"):
            guess = np.floor((s - edges[0]) * (1.0 / step))
        idx = np.clip(np.nan_to_num(guess, nan=nbin), -1, nbin).astype(np.int64)
        # padded[i + 1] = edges[i]: bin i holds padded[i + 1] <= s < padded[i + 2].
        padded = np.concatenate([[-np.inf], edges, [np.inf]])
        for _ in range(nbin + 2):  # the guess is off by at most one: one pass in practice
            new = np.clip(idx - (padded[idx + 1] > s) + (padded[idx + 2] <= s), -1, nbin)
            if np.array_equal(new, idx):
                break
            idx = new
    idx = np.where(s == edges[-1], nbin - 1, idx)
    return np.where((idx >= 0) & (idx < nbin), idx, -1)
