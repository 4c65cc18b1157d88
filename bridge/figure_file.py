"""The one way a figure is written to a PNG file: matplotlib on its Agg backend (no display needed).

The recorded run's figures (:mod:`bridge.plots`), the paper's DC-motor figures
(:mod:`sim_backend.paper.figures`) and the experiments' figures (the demo's ground truth, the ride,
the robustness heat map, the plant's and the hand's responses) are saved here; this module imports
nothing of the project, so a study that draws figures does not import what the bridge's tools need
(MCAP, Pinocchio).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)
from matplotlib.figure import Figure  # noqa: E402


def save_figure(fig: Figure, path: Path, title: str | None, dpi: int = 100) -> Path:
    """Title ``fig`` (``None``: the axes' own titles only), lay it out tight, write it to ``path`` at
    ``dpi`` dots per inch, and close it (pyplot keeps every open figure otherwise); returns ``path``."""
    if title is not None:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
