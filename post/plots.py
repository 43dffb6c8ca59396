"""Figures of the post-processor (matplotlib, no pyplot state: safe in any thread).

Left and right banks stay distinguishable in grey-scale print: each series has its
own line style and marker, not only its own colour.  Bend apexes are marked by
thin vertical dotted lines.

Inside :func:`partial_titles` (a record analysed with ``--force-partial``) every
figure saved gets :data:`PARTIAL_MARK` at the start of each title.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from contextvars import ContextVar
from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from numpy.typing import NDArray

__all__ = [
    "PARTIAL_MARK",
    "STYLES",
    "partial_titles",
    "plot_angle_histogram",
    "plot_angles",
    "plot_compare",
    "plot_hop_heights",
    "plot_speed",
    "plot_spread",
    "plot_width",
    "width_figure",
]

PARTIAL_MARK = "[PARTIAL RECORD]"
# A context variable, not a module flag: figures are drawn from several threads.
_PARTIAL: ContextVar[bool] = ContextVar("partial_titles", default=False)


@contextlib.contextmanager
def partial_titles(on: bool = True) -> Iterator[None]:
    """Figures saved inside this block have :data:`PARTIAL_MARK` in their titles."""
    token = _PARTIAL.set(on)
    try:
        yield
    finally:
        _PARTIAL.reset(token)

STYLES: dict[str, dict[str, object]] = {
    "left": {"color": "0.0", "linestyle": "-", "marker": "o", "label": "left bank"},
    "right": {"color": "0.45", "linestyle": "--", "marker": "s", "label": "right bank"},
    "both": {"color": "0.0", "linestyle": "-.", "marker": "^", "label": "both banks (sum)"},
    "max": {"color": "0.45", "linestyle": ":", "marker": "D", "label": "maximum of the banks"},
    "banks": {"color": "0.0", "linestyle": "-", "marker": "o", "label": "both banks"},
    "bed": {"color": "0.6", "linestyle": "-.", "marker": "v", "label": "bed"},
}
_COMPARE_STYLES = [("-", "o"), ("--", "s"), ("-.", "^"), (":", "D"), ("-", "v"), ("--", "x")]
_S_LABEL = "distance along the centerline s (m)"


def _figure(rows: int = 1) -> Figure:
    fig = Figure(figsize=(8.0, 3.2 * rows), dpi=120, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _markevery(n: int) -> int:
    return max(1, n // 25)


def _apexes(ax: Axes, apexes: NDArray[np.float64]) -> None:
    for i, s in enumerate(apexes):
        ax.axvline(float(s), color="0.7", linestyle=":", linewidth=0.8,
                   label="bend apex" if i == 0 else None, zorder=0)


def _line(ax: Axes, x: NDArray[np.float64], y: NDArray[np.float64], key: str,
          **extra: object) -> None:
    style = dict(STYLES[key])
    style.update(extra)
    ax.plot(x, y, markersize=4, markevery=_markevery(len(x)), linewidth=1.2,
            markerfacecolor="white", **style)  # type: ignore[arg-type]


def _no_data(ax: Axes, lo: NDArray[np.float64], hi: NDArray[np.float64],
             empty: NDArray[np.bool_], label: str) -> None:
    """Hatch the bins without data, so that a gap is not read as a zero."""
    first = True
    for a, b in _runs(lo, hi, empty):
        ax.axvspan(a, b, facecolor="none", edgecolor="0.75", hatch="///", linewidth=0.0,
                   label=label if first else None, zorder=0)
        first = False


def _bounds(table: pd.DataFrame) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Bin edges of a per-bin table (half-way between centres when not stored)."""
    if "s_lo_m" in table and "s_hi_m" in table:
        return table["s_lo_m"].to_numpy(float), table["s_hi_m"].to_numpy(float)
    x = table["s_mid_m"].to_numpy(float)
    if len(x) < 2:
        return x, x
    mid = 0.5 * (x[:-1] + x[1:])
    return (np.concatenate([[x[0] - (mid[0] - x[0])], mid]),
            np.concatenate([mid, [x[-1] + (x[-1] - mid[-1])]]))


def _runs(lo: NDArray[np.float64], hi: NDArray[np.float64], mask: NDArray[np.bool_]
          ) -> list[tuple[float, float]]:
    """``(start, end)`` of each run of consecutive bins where ``mask`` holds."""
    out: list[tuple[float, float]] = []
    for i in np.flatnonzero(mask):
        if out and abs(out[-1][1] - float(lo[i])) < 1e-12:
            out[-1] = (out[-1][0], float(hi[i]))
        else:
            out.append((float(lo[i]), float(hi[i])))
    return out


def _save(fig: Figure, path: Path) -> Path:
    if _PARTIAL.get():
        titled = [ax for ax in fig.axes if ax.get_title()]
        for ax in titled:
            ax.set_title(f"{PARTIAL_MARK} {ax.get_title()}")
        if not titled:
            fig.suptitle(PARTIAL_MARK)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def plot_width(
    table: pd.DataFrame, method: str, path: Path, apexes: NDArray[np.float64],
    banks: Sequence[str] = ("left", "right", "both", "max"),
) -> Path:
    """Write :func:`width_figure` to ``path`` (PNG by its suffix)."""
    return _save(width_figure(table, method, apexes, banks), path)


def width_figure(
    table: pd.DataFrame, method: str, apexes: NDArray[np.float64],
    banks: Sequence[str] = ("left", "right", "both", "max"),
) -> Figure:
    """Erosion width along s (Figs 4-7): banks in the top panel, both and max below."""
    top = [b for b in banks if b in ("left", "right")]
    bottom = [b for b in banks if b in ("both", "max")]
    panels = [p for p in (top, bottom) if p]
    fig = _figure(len(panels))
    axes = fig.subplots(len(panels), 1, sharex=True, squeeze=False)[:, 0]
    x = table["s_mid_m"].to_numpy(float)
    # NaN bins (no grain reached them) are gaps in the lines and hatched.
    present = [b for b in banks if b in table]
    empty = (~np.isfinite(table[present[0]].to_numpy(float)) if present
             else np.zeros(len(x), dtype=bool))
    for ax, keys in zip(axes, panels, strict=True):
        _apexes(ax, apexes)
        _no_data(ax, *_bounds(table), empty, "no data (no grain reached the bin)")
        for key in keys:
            _line(ax, x, 1e3 * table[key].to_numpy(float), key)
        ax.set_ylabel("erosion width (mm)")
        ax.legend(fontsize=8, loc="best")
        ax.grid(alpha=0.3)
    axes[0].set_title(f"Bank erosion width along the channel ({method} method)")
    axes[-1].set_xlabel(_S_LABEL)
    return fig


def plot_angles(table: pd.DataFrame, path: Path, apexes: NDArray[np.float64]) -> Path:
    """Mean collision angle per bin (Fig 8) with the interquartile range of both banks.

    Every bin with impacts on a bank gets that bank's marker (an isolated bin too, not
    only bins with a neighbour to draw a line to); bins without any bank impact are
    hatched as "no data".
    """
    fig = _figure()
    ax = fig.subplots()
    _apexes(ax, apexes)
    banks = table[table["group"] == "banks"]
    x = banks["s_mid_m"].to_numpy(float)
    _no_data(ax, *_bounds(banks), banks["impacts"].to_numpy() == 0,
             "no bank impact (no data)")
    ax.fill_between(x, banks["p25_deg"].to_numpy(float), banks["p75_deg"].to_numpy(float),
                    color="0.85", label="both banks, 25-75 %", step="mid")
    for key in ("left", "right"):
        sub = table[table["group"] == key]
        style = dict(STYLES[key])
        style["label"] = f"{STYLES[key]['label']}, mean"
        ax.plot(sub["s_mid_m"].to_numpy(float), sub["mean_deg"].to_numpy(float),
                markersize=4, markevery=1, linewidth=0.8, markerfacecolor="white",
                **style)  # type: ignore[arg-type]
    ax.set_ylim(0.0, 90.0)
    ax.set_xlabel(_S_LABEL)
    ax.set_ylabel("collision angle to the wall (deg)")
    ax.set_title("Collision angle along the channel")
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_angle_histogram(hist: pd.DataFrame, path: Path, apexes: NDArray[np.float64]) -> Path:
    """Distribution of the bank collision angles per bin: impact counts as grey levels."""
    classes = [c for c in hist.columns if c.startswith("a") and "-" in c]
    lo = [float(c[1:].split("-")[0]) for c in classes]
    hi = float(classes[-1].split("-")[1])
    counts = hist[classes].to_numpy(float).T
    s_edges = np.concatenate([hist["s_lo_m"].to_numpy(float), [float(hist["s_hi_m"].iloc[-1])]])
    fig = _figure()
    ax = fig.subplots()
    mesh = ax.pcolormesh(s_edges, [*lo, hi], counts, cmap="Greys", shading="flat")
    fig.colorbar(mesh, ax=ax, label="impacts per bin and class")
    for i, s in enumerate(apexes):
        ax.axvline(float(s), color="0.4", linestyle=":", linewidth=0.8,
                   label="bend apex" if i == 0 else None)
    ax.set_ylim(0.0, 90.0)
    ax.set_xlabel(_S_LABEL)
    ax.set_ylabel("collision angle to the wall (deg)")
    ax.set_title("Distribution of the bank collision angles")
    if len(apexes):
        ax.legend(fontsize=8, loc="best")
    return _save(fig, path)


def plot_speed(table: pd.DataFrame, path: Path, apexes: NDArray[np.float64]) -> Path:
    """Mean grain speed per bin (Fig 9)."""
    fig = _figure()
    ax = fig.subplots()
    _apexes(ax, apexes)
    _line(ax, table["s_mid_m"].to_numpy(float), table["mean_speed_m_s"].to_numpy(float),
          "banks", label="mean grain speed")
    ax.set_xlabel(_S_LABEL)
    ax.set_ylabel("mean grain speed (m/s)")
    ax.set_title("Mean speed of the grains along the channel")
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_spread(table: pd.DataFrame, path: Path, apexes: NDArray[np.float64]) -> Path:
    """sigma_t of eq 31 per bin (Fig 10)."""
    fig = _figure()
    ax = fig.subplots()
    _apexes(ax, apexes)
    _line(ax, table["s_mid_m"].to_numpy(float), table["sigma_t"].to_numpy(float), "banks",
          label="sigma_t (mean absolute deviation of p_t)")
    ax.set_xlabel(_S_LABEL)
    ax.set_ylabel("sigma_t (-)")
    ax.set_title("Cross-stream spread of the grains (eq 31)")
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_hop_heights(hops: pd.DataFrame, path: Path, d: float,
                     expected_height_m: float | None = None) -> Path:
    """Histogram of the saltation hop heights in grain diameters.

    Args:
        hops: Hop table with ``height_m`` (:func:`post.hops.hop_table`).
        path: The PNG to write.
        d: Grain diameter (m).
        expected_height_m: Sklar and Dietrich's H_s (m), drawn as a dashed line.
    """
    heights = hops["height_m"].to_numpy(float) / d
    heights = heights[np.isfinite(heights)]
    fig = _figure()
    ax = fig.subplots()
    # About sqrt(N) classes: a few thousand hops still give a readable shape.
    classes = int(np.clip(round(np.sqrt(len(heights))), 5, 40))
    ax.hist(heights, bins=classes, color="0.8", edgecolor="0.2", linewidth=0.6,
            label="simulated hops")
    if len(heights):
        mean = float(heights.mean())
        ax.axvline(mean, color="0.35", linestyle=":", linewidth=1.4,
                   label=f"mean of the hops: {mean:.3g} d")
    if expected_height_m is not None:
        h = float(expected_height_m) / d
        ax.axvline(h, color="0.0", linestyle="--", linewidth=1.4,
                   label=f"Sklar and Dietrich (2004) H_s: {h:.3g} d")
    ax.set_xlabel("hop height above the bed H / d (grain diameters)")
    ax.set_ylabel("hops (count)")
    ax.set_title(f"Saltation hop heights of the tracked grains ({len(heights)} hops)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_compare(
    series: Sequence[tuple[str, pd.DataFrame]], column: str, ylabel: str, title: str,
    path: Path, apexes: NDArray[np.float64], scale: float = 1.0,
) -> Path:
    """Overlay one column of several runs' per-bin tables on one axis."""
    fig = _figure()
    ax = fig.subplots()
    _apexes(ax, apexes)
    for i, (label, table) in enumerate(series):
        ls, mk = _COMPARE_STYLES[i % len(_COMPARE_STYLES)]
        grey = f"{0.6 * (i % 3) / 2:.2f}"
        x = table["s_mid_m"].to_numpy(float)
        step = _markevery(len(x))
        # Stagger the markers so identical curves stay distinguishable.
        offset = (i * max(1, step // len(series))) % step
        ax.plot(x, scale * table[column].to_numpy(float), linestyle=ls, marker=mk,
                color=grey, markersize=4, markevery=(offset, step),
                markerfacecolor="white", linewidth=1.2, label=label)
    ax.set_xlabel(_S_LABEL)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend(fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, path)
