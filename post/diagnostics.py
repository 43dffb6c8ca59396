"""The paper's diagnostics along the centerline (Figs 8-10).

* Collision angle per s-bin: mean, spread and quantiles of the impact angle
  (degrees here, for reading; the E/CRC model itself takes radians), for the
  left bank, the right bank, both banks together and the bed, plus a histogram.
* Mean grain speed per s-bin, from the grain snapshots of ``stats.csv``.
* Exposure per s-bin: grain-seconds in the recording window, from the snapshots.
* ``sigma_t`` of eq 31 per s-bin: the mean absolute deviation (the paper calls it
  a standard deviation but defines the MAD) of the dimensionless cross-stream
  position ``p_t = (n + W/2) / W`` of the grains in the bin, pooled over the
  snapshots after the spin-up.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
from numpy.typing import NDArray

from post.bins import bin_index
from post.records import bank_mask

__all__ = ["ANGLE_GROUPS", "angle_histogram", "angle_table", "exposure", "speed_table",
           "spread_table"]

ANGLE_GROUPS: dict[str, tuple[str, ...]] = {
    "left": ("left",), "right": ("right",), "banks": ("left", "right"), "bed": ("bed",),
}
_QUANTILES = {"p10_deg": 0.10, "p25_deg": 0.25, "median_deg": 0.50, "p75_deg": 0.75,
              "p90_deg": 0.90}


def _bins_frame(edges: NDArray[np.float64]) -> pd.DataFrame:
    return pd.DataFrame({
        "bin": np.arange(len(edges) - 1), "s_lo_m": edges[:-1], "s_hi_m": edges[1:],
        "s_mid_m": 0.5 * (edges[:-1] + edges[1:]),
    })


def angle_table(impacts: pd.DataFrame, edges: NDArray[np.float64]) -> pd.DataFrame:
    """Impact-angle statistics per s-bin and bank group (long format, every bin present).

    Columns: ``group, bin, s_lo_m, s_hi_m, s_mid_m, impacts, mean_deg, std_deg``,
    ``mean_impact_speed_m_s`` (when the table has ``speed``) and the 10/25/50/75/90 %
    quantiles (NaN in bins without impacts).
    """
    idx = bin_index(impacts["s"].to_numpy(float), edges)
    deg = np.degrees(impacts["alpha"].to_numpy(float))
    speed = impacts["speed"].to_numpy(float) if "speed" in impacts.columns else None
    frames = []
    for group, members in ANGLE_GROUPS.items():
        m = bank_mask(impacts, *members) & (idx >= 0)
        sub = pd.DataFrame({"bin": idx[m], "deg": deg[m]})
        g = sub.groupby("bin")["deg"]
        stats = pd.DataFrame({
            "impacts": g.size(), "mean_deg": g.mean(), "std_deg": g.std(ddof=0),
        })
        if speed is not None:
            stats["mean_impact_speed_m_s"] = pd.Series(speed[m]).groupby(idx[m]).mean()
        # One grouped sort for all the quantiles, not one per quantile.
        if len(sub):
            qs = g.quantile(list(_QUANTILES.values())).unstack()
            for name, q in _QUANTILES.items():
                stats[name] = qs[q]
        else:
            for name in _QUANTILES:
                stats[name] = np.nan
        out = _bins_frame(edges).merge(stats, left_on="bin", right_index=True, how="left")
        out["impacts"] = out["impacts"].fillna(0).astype(np.int64)
        out.insert(0, "group", group)
        frames.append(out)
    return pd.concat(frames, ignore_index=True)


def angle_histogram(
    impacts: pd.DataFrame, edges: NDArray[np.float64], group: str = "banks",
    class_deg: float = 10.0,
) -> pd.DataFrame:
    """Counts of impacts per s-bin (rows) and angle class (columns ``a0-10`` ...)."""
    members = ANGLE_GROUPS[group]
    idx = bin_index(impacts["s"].to_numpy(float), edges)
    deg = np.degrees(impacts["alpha"].to_numpy(float))
    m = bank_mask(impacts, *members) & (idx >= 0)
    classes = np.arange(0.0, 90.0 + class_deg, class_deg)
    classes[-1] = max(classes[-1], 90.0)
    counts, _, _ = np.histogram2d(
        idx[m], deg[m], bins=[np.arange(len(edges)) - 0.5, classes]
    )
    out = _bins_frame(edges)
    for j in range(len(classes) - 1):
        out[f"a{classes[j]:g}-{classes[j + 1]:g}"] = counts[:, j].astype(np.int64)
    return out


def _grain_bins(stats: pd.DataFrame, edges: NDArray[np.float64], spinup_s: float
                ) -> tuple[NDArray[np.int64], NDArray[np.bool_]]:
    idx = bin_index(stats["s"].to_numpy(float), edges)
    m = (idx >= 0) & (stats["t"].to_numpy(float) >= spinup_s)
    return idx, m


def exposure(stats: pd.DataFrame, edges: NDArray[np.float64], t0: float, t1: float,
             interval_s: float) -> NDArray[np.float64]:
    """Grain-seconds each s-bin saw in the window ``[t0, t1]``, from the snapshots.

    Every snapshot (one per ``interval_s``, ``dem.stats_interval_s``) lists every grain
    in the flume, so a grain seen in a bin stands for ``interval_s`` seconds of one
    grain there.  Zero means no grain was seen in the bin during the window.
    """
    idx = bin_index(stats["s"].to_numpy(float), edges)
    t = stats["t"].to_numpy(float)
    m = (idx >= 0) & (t >= t0) & (t <= t1)
    return np.bincount(idx[m], minlength=len(edges) - 1).astype(float) * float(interval_s)


def speed_table(
    stats: pd.DataFrame, edges: NDArray[np.float64], spinup_s: float = 0.0
) -> pd.DataFrame:
    """Mean and standard deviation of grain speed (m/s) per s-bin from the snapshots.

    Columns: ``bin, s_lo_m, s_hi_m, s_mid_m, samples, grains, mean_speed_m_s,
    std_speed_m_s`` (NaN where no grain was seen).
    """
    idx, m = _grain_bins(stats, edges, spinup_s)
    nbin = len(edges) - 1
    v = stats["speed"].to_numpy(float)[m]
    i = idx[m]
    count = np.bincount(i, minlength=nbin)
    total = np.bincount(i, weights=v, minlength=nbin)
    total2 = np.bincount(i, weights=v * v, minlength=nbin)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
        var = np.where(count > 0, total2 / np.maximum(count, 1) - mean**2, np.nan)
    grains = pd.Series(stats["id"].to_numpy()[m]).groupby(i).nunique()
    out = _bins_frame(edges)
    out["samples"] = count
    out["grains"] = grains.reindex(np.arange(nbin), fill_value=0).to_numpy()
    out["mean_speed_m_s"] = mean
    out["std_speed_m_s"] = np.sqrt(np.maximum(var, 0.0))
    return out


def spread_table(
    stats: pd.DataFrame, edges: NDArray[np.float64], spinup_s: float = 0.0
) -> pd.DataFrame:
    """Mean ``p_t`` and ``sigma_t`` (eq 31, mean absolute deviation) per s-bin.

    Columns: ``bin, s_lo_m, s_hi_m, s_mid_m, samples, mean_p_t, sigma_t``.
    """
    idx, m = _grain_bins(stats, edges, spinup_s)
    nbin = len(edges) - 1
    pt = stats["p_t"].to_numpy(float)[m]
    i = idx[m]
    count = np.bincount(i, minlength=nbin)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.bincount(i, weights=pt, minlength=nbin) / count
        dev = np.abs(pt - mean[i])
        sigma = np.bincount(i, weights=dev, minlength=nbin) / count
    out = _bins_frame(edges)
    out["samples"] = count
    out["mean_p_t"] = np.where(count > 0, mean, np.nan)
    out["sigma_t"] = np.where(count > 0, sigma, np.nan)
    return out
