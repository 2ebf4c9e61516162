"""What every plot in the package shares: matplotlib on its non-interactive Agg backend
(imported only when a plot is drawn), atomic PNG writes, equal 3D axes."""

from __future__ import annotations

from pathlib import Path


def pyplot():
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path, **savefig_kwargs) -> Path:
    """Write ``fig`` to ``path`` atomically (temp file + os.replace: a crash never leaves a
    half-written PNG), creating the folder, and close it. Returns the path."""
    from jaxsoft.files import atomic_path

    path = Path(path)
    try:
        with atomic_path(path, suffix=".tmp.png") as tmp:
            fig.savefig(tmp, **({"dpi": 110, "format": "png"} | savefig_kwargs))
    finally:
        pyplot().close(fig)
    return path


def label_axes(ax, *, xlabel=None, ylabel=None, title=None, legend: dict | None = None, grid: str = "major"):
    """The common finish of a 2D panel: axis labels and title (where given), a light grid
    (``grid``: "major" or "both" for log axes) and a legend with matplotlib's ``legend``
    keywords (None: no legend)."""
    if xlabel is not None:
        ax.set_xlabel(xlabel)
    if ylabel is not None:
        ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3, which=grid)
    if legend is not None:
        ax.legend(**legend)


def equal_axes_3d(ax, mid, half):
    """Equal scale on all three axes of a 3D plot (a cube of half-width ``half`` at ``mid``)
    so straight paths look straight; labels in metres."""
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
