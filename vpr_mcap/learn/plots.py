"""PR-curve figures: all methods of one pair list in one PNG (matplotlib, Agg backend, no display)."""

from __future__ import annotations

import hashlib
import re
from collections.abc import Sequence
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # backend must be chosen first

from vpr_mcap.io.atomic import atomic_path
from vpr_mcap.learn.labels import column_label

__all__ = ["pr_figure_path", "figure_paths", "save_pr_figure", "coinciding"]


def _safe(pair_list: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.+-]+", "_", pair_list)


def pr_figure_path(out_dir: str | Path, pair_list: str) -> Path:
    """``out_dir/pr_<pair list>.png`` with the name made file-system safe (see :func:`figure_paths` for several)."""
    return Path(out_dir) / f"pr_{_safe(pair_list)}.png"


def figure_paths(out_dir: str | Path, pair_lists: Sequence[str]) -> dict[str, Path]:
    """One figure path per pair list: :func:`pr_figure_path`, unless two names map to one file name
    (``night easy`` and ``night_easy``): then each of those gets a short hash of its own name, so no figure
    replaces another."""
    safe = {name: _safe(name) for name in pair_lists}
    clash = {s for s in safe.values() if list(safe.values()).count(s) > 1}
    out = {}
    for name, s in safe.items():
        tag = f"-{hashlib.sha256(name.encode()).hexdigest()[:6]}" if s in clash else ""
        out[name] = Path(out_dir) / f"pr_{s}{tag}.png"
    return out


def drawn_corners(curve) -> np.ndarray:
    """(K, 2) the corners of the line ``ax.step(recall, precision, where="post")`` draws: a point that lies on a
    straight piece of it (a threshold more that moves neither recall nor precision, or only along the line) is no
    corner, so two curves that draw the same line have the same corners whatever their thresholds."""
    r, p = np.asarray(curve.recall, dtype=float), np.asarray(curve.precision, dtype=float)
    if len(r) == 0:
        return np.zeros((0, 2))
    path = np.column_stack([np.repeat(r, 2)[1:], np.repeat(p, 2)[:-1]])  # (r0, p0), (r1, p0), (r1, p1), ...
    corners = [path[0]]
    for point in path[1:]:
        if np.array_equal(point, corners[-1]):
            continue
        if len(corners) >= 2:
            a, b = corners[-2], corners[-1]
            on_line = (a[0] == b[0] == point[0] and min(a[1], point[1]) <= b[1] <= max(a[1], point[1])) or \
                      (a[1] == b[1] == point[1] and min(a[0], point[0]) <= b[0] <= max(a[0], point[0]))
            if on_line:
                corners[-1] = point
                continue
        corners.append(point)
    return np.array(corners)


def coinciding(results: Sequence) -> dict[int, int]:
    """{i: j} for each result i whose PR curve draws exactly the line of an earlier result j (the same corners,
    :func:`drawn_corners`), e.g. ``+icp+yolo`` and ``+icp`` when no detector ran, or two scores that rank the
    pairs alike but tie differently (a curve hidden under another without a word, before)."""
    corners = [drawn_corners(r.curve) for r in results]
    out = {}
    for i in range(len(results)):
        for j in range(i):
            if corners[i].shape == corners[j].shape and np.array_equal(corners[i], corners[j]):
                out[i] = out.get(j, j)
                break
    return out


def save_pr_figure(results: Sequence, target: str | Path, title: str = "") -> Path:
    """Draw the step-wise PR curve of each ``MethodResult`` (legend: AP, R@100P; a curve equal to an earlier one
    dashed and said so, an in-sample one said so) and save a PNG atomically."""
    same = coinciding(results)
    fig, ax = plt.subplots(figsize=(6, 5), dpi=110)
    try:
        for i, result in enumerate(results):
            curve, s = result.curve, result.scores
            label = f"{column_label(result)}  AP {100 * s.ap:.1f}  R@100P {100 * s.r_at_100p:.1f}"
            style: dict = {"linewidth": 1.5}
            if i in same:  # dashed over the curve it equals, each copy's dashes shifted so every colour shows
                copies = sorted(k for k, j in same.items() if j == same[i])
                label += f"  (= {results[same[i]].method})"
                style = {"linewidth": 2.0, "linestyle": (3 * copies.index(i), (3, 3 * len(copies)))}
            ax.step(curve.recall, curve.precision, where="post", label=label, **style)
        ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1.01), ylim=(0, 1.02), title=title)
        ax.grid(alpha=0.3)
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.12), fontsize=7, frameon=False, handlelength=4,
                  title="(= M): the same curve as M, dashed over it" if same else None, title_fontsize=7)
        with atomic_path(target, suffix=".png") as tmp:
            fig.savefig(tmp, format="png", bbox_inches="tight")  # the legend below the axes, whole
    finally:
        plt.close(fig)
    return Path(target)
