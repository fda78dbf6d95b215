"""PR-curve figures: all methods of one pair list in one PNG (matplotlib, Agg backend, no display)."""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (backend must be chosen first)

from vpr_mcap.io.atomic import atomic_path  # noqa: E402

__all__ = ["pr_figure_path", "save_pr_figure"]


def pr_figure_path(out_dir: str | Path, pair_list: str) -> Path:
    """``out_dir/pr_<pair list>.png`` with the name made file-system safe."""
    safe = re.sub(r"[^A-Za-z0-9_.+-]+", "_", pair_list)
    return Path(out_dir) / f"pr_{safe}.png"


def save_pr_figure(results: Sequence, target: str | Path, title: str = "") -> Path:
    """Draw the step-wise PR curve of each ``MethodResult`` (legend: AP, R@100P) and save a PNG atomically."""
    fig, ax = plt.subplots(figsize=(6, 5), dpi=110)
    try:
        for result in results:
            curve, s = result.curve, result.scores
            ax.step(curve.recall, curve.precision, where="post",
                    label=f"{result.method}  AP {100 * s.ap:.1f}  R@100P {100 * s.r_at_100p:.1f}")
        ax.set(xlabel="recall", ylabel="precision", xlim=(0, 1.01), ylim=(0, 1.02), title=title)
        ax.grid(alpha=0.3)
        ax.legend(loc="lower left", fontsize=8)
        fig.tight_layout()
        with atomic_path(target, suffix=".png") as tmp:
            fig.savefig(tmp, format="png")
    finally:
        plt.close(fig)
    return Path(target)
