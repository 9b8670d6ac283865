"""Writing matplotlib figures: one place for layout, folder creation, saving and closing."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def save_figure(plt, fig, out: str | Path, rect: tuple[float, float, float, float] | None = None,
                tight: bool = True) -> Path:
    """Lay out ``fig`` (within ``rect`` if given; ``tight=False`` keeps the layout it has), write
    it to ``out`` (creating the folder), close it; returns the path."""
    if tight:
        fig.tight_layout(rect=rect) if rect is not None else fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out


def figure_pixels(plt, fig) -> np.ndarray:
    """Draw ``fig`` and close it; returns its pixels ``(H, W, 3)`` uint8 RGB (no PNG written and
    read back: for pictures that are resized or re-encoded anyway)."""
    fig.canvas.draw()
    pixels = np.array(fig.canvas.buffer_rgba())[..., :3]
    plt.close(fig)
    return pixels
