"""What every figure shares: a Figure on the Agg canvas (never pyplot, so drawing
never changes the user's matplotlib backend or opens a window), saving, line styles,
and the gram scale of B."""

from __future__ import annotations

from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

DPI = 150
LINESTYLES = ("-", "--", "-.", ":", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 1)))

#: Results are in kg; B is drawn in g (the inerter acts at gram scale).
GRAMS = 1e3
B_LABEL = "inerter constant $B$ [g]"


def new_figure(size: tuple[float, float] = (6.4, 4.8)) -> Figure:
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    return path
