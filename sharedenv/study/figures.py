"""The study layer's matplotlib: the headless backend and the one PNG writer of its figures.

matplotlib is imported on first use only, so the pool workers, which draw nothing, never import it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["pyplot", "save_png"]


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend (no display needed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_png(fig: Any, path: str | Path) -> Path:
    """Write ``fig`` to ``path`` as a PNG without the software tag (the same figure gives the same bytes), close
    it and return the path (parent folders are created).

    ``Figure.tight_layout`` leaves a placeholder layout engine behind, and with any engine ``savefig`` lays the
    figure out once more (a full draw without rendering). The layout is final here, so the engine is dropped
    first: the same pixels and bytes, ≈ 0.1 s less per figure."""
    from matplotlib.layout_engine import PlaceHolderLayoutEngine

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if isinstance(fig.get_layout_engine(), PlaceHolderLayoutEngine):
        fig.set_layout_engine(None)
    fig.savefig(path, metadata={"Software": None})
    pyplot().close(fig)
    return path
