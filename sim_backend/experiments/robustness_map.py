"""The robustness matrix's heat map (``robustness.png``): one row per disturbance level, one column per
scenario, each cell coloured by its worst criterion as a fraction of its limit."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def heat_map(doc: dict[str, Any], path: Path) -> None:
    """The cells as a heat map: a row per disturbance level, a column per scenario, coloured by the worst
    criterion as a fraction of its limit (green ≤ 1 passes, red fails), each cell marked with what failed."""
    from bridge.figure_file import save_figure  # first: it picks matplotlib's Agg backend

    import matplotlib.pyplot as plt
    from matplotlib.colors import LinearSegmentedColormap, TwoSlopeNorm

    from sim_backend.experiments.robustness import SCENARIOS

    rows: list[tuple[str, str]] = []
    columns = list(SCENARIOS) + ["own scenario"]
    grid: dict[tuple[tuple[str, str], str], dict[str, Any]] = {}
    for r in doc["cells"]:
        key = (r["disturbance"], r["level"])
        if key not in rows:
            rows.append(key)
        grid[key, r["scenario"] if r["scenario"] in SCENARIOS else "own scenario"] = r
    values = np.full((len(rows), len(columns)), np.nan)
    for (key, col), r in grid.items():
        if r["severity"] is not None:
            values[rows.index(key), columns.index(col)] = min(r["severity"], 3.0)
    cmap = LinearSegmentedColormap.from_list("pass-fail", ["#1a9850", "#d9ef8b", "#fee08b", "#d73027", "#67001f"]).with_extremes(
        bad="#d9d9d9")
    fig, ax = plt.subplots(figsize=(9.5, 0.36 * len(rows) + 1.6))
    image = ax.imshow(np.ma.masked_invalid(values), cmap=cmap, norm=TwoSlopeNorm(vcenter=1.0, vmin=0.0, vmax=3.0),
                      aspect="auto")
    short = {"angles": "A", "rest": "R", "travel": "T", "stop": "S", "no stop": "S", "error": "E", "spill": "G",
             "whirl": "W"}
    for (key, col), r in grid.items():
        i, j = rows.index(key), columns.index(col)
        if not r["available"]:
            text = "n/a"
        elif r["error"]:
            text = "error"
        else:
            mark = "ok" if r["pass"] else "".join(short[f] for f in r["failures"])
            worst = "—" if r["severity"] is None else f"{r['severity']:.2f}"  # no figure: e.g. a run that never engaged
            text = f"{worst} {mark}" + (f"\n{r['scenario']}" if col == "own scenario" else "")
        dark = r["severity"] is not None and r["severity"] > 2.0
        ax.text(j, i, text, ha="center", va="center", fontsize=6.5, color="white" if dark else "black")
    ax.set_xticks(range(len(columns)), columns)
    ax.set_yticks(range(len(rows)), [f"{d} {lv}".strip() for d, lv in rows], fontsize=7)
    ax.xaxis.tick_top()
    ax.set_title(f"robustness on the {doc['plant']} plant: {doc['passed']}/{doc['total']} pass — worst criterion / "
                 f"its limit (A angles, R rest, T travel, S stop, G glass spills, W whirl)", fontsize=8, pad=24)
    fig.colorbar(image, ax=ax, shrink=0.6, label="worst criterion / limit (≤ 1 passes)")
    save_figure(fig, path, None, dpi=130)
