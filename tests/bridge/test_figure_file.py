"""The one figure saver (bridge.figure_file.save_figure): what it writes, and that it lets the figure go."""

from __future__ import annotations

from bridge.figure_file import save_figure  # first: it picks matplotlib's Agg backend

import matplotlib.pyplot as plt  # noqa: E402


def _figure():
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot([0.0, 1.0], [0.0, 1.0])
    ax.set_title("the axes' own title")
    return fig


def test_the_saver_writes_a_png_at_the_asked_resolution_and_closes_the_figure(tmp_path) -> None:
    fig = _figure()
    path = save_figure(fig, tmp_path / "f.png", "a title", dpi=50)
    assert path == tmp_path / "f.png"
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert fig.get_suptitle() == "a title"
    assert not plt.fignum_exists(fig.number)
    width = int.from_bytes(path.read_bytes()[16:20], "big")  # the IHDR chunk's width in pixels
    assert width == 3 * 50


def test_without_a_title_the_figure_keeps_only_its_axes_titles(tmp_path) -> None:
    fig = _figure()
    save_figure(fig, tmp_path / "f.png", None)
    assert fig.get_suptitle() == ""
    assert (tmp_path / "f.png").stat().st_size > 0
