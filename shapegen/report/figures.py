"""Every figure of the project leaves matplotlib through here: laid out once, drawn once.

Why: ``savefig`` draws a figure that has a layout engine twice — a full pass over every artist
with drawing disabled, only so the engine can place the axes, then the real one. A figure laid
out by ``tight_layout()`` keeps a placeholder engine, so it pays that extra pass too, after
having paid its own layout. Here the engine (constrained or tight) runs once, at the dpi the
file is written at, and is then removed, so ``savefig`` renders straight away; the axes stay
where the layout put them, so the picture is the same.
"""

from __future__ import annotations

import io
from pathlib import Path

from shapegen.fileio import write_bytes_atomic

DPI = 110


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def png_bytes(fig, dpi: int = DPI) -> bytes:
    """The PNG of ``fig`` (then closed), with one layout pass and one draw."""
    import matplotlib as mpl
    engine = fig.get_layout_engine()
    if engine is not None:
        screen_dpi = fig.dpi
        fig.dpi = dpi                 # lay out at the resolution of the file, as savefig would
        try:
            engine.execute(fig)       # a placeholder (left by tight_layout) does nothing here
        finally:
            fig.dpi = screen_dpi
        # set_layout_engine(None) removes the engine unless an rc setting asks for one.
        with mpl.rc_context({"figure.autolayout": False, "figure.constrained_layout.use": False}):
            fig.set_layout_engine(None)
    buf = io.BytesIO()
    try:
        fig.savefig(buf, format="png", dpi=dpi)
    finally:
        pyplot().close(fig)
    return buf.getvalue()


def save_png(fig, path: str | Path, option: str = "plot", dpi: int = DPI) -> Path:
    """Write ``fig`` as a PNG to ``path`` atomically (``option`` names the path in errors)."""
    write_bytes_atomic(path, png_bytes(fig, dpi), option)
    return Path(path)
