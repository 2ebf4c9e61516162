"""Shared plotting helpers: atomic PNG writes that close the figure."""

from __future__ import annotations

import pytest

from jaxsoft.plotting import pyplot, save_figure


def test_save_figure_is_atomic_and_closes(tmp_path):
    plt = pyplot()
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, 1])
    path = save_figure(fig, tmp_path / "sub" / "line.png")
    assert path.stat().st_size > 1000 and not plt.fignum_exists(fig.number)
    assert [p.name for p in path.parent.iterdir()] == ["line.png"]


def test_failed_write_leaves_nothing(tmp_path):
    fig, _ = pyplot().subplots()
    with pytest.raises(ValueError):
        save_figure(fig, tmp_path / "bad.png", format="no-such-format")
    assert list(tmp_path.iterdir()) == []
