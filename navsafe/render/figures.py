"""Writing matplotlib figures: one place for layout, folder creation, saving and closing."""

from __future__ import annotations

from pathlib import Path


def save_figure(plt, fig, out: str | Path, rect: tuple[float, float, float, float] | None = None) -> Path:
    """Lay out ``fig`` (within ``rect`` if given), write it to ``out`` (creating the folder),
    close it; returns the path."""
    fig.tight_layout(rect=rect) if rect is not None else fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
