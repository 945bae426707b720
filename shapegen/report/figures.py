"""Every figure of the project leaves matplotlib through here: laid out once, drawn once.

Why: ``savefig`` draws a figure that has a layout engine twice — a full pass over every artist
with drawing disabled, only so the engine can place the axes, then the real one. A figure laid
out by ``tight_layout()`` keeps a placeholder engine, so it pays that extra pass too, after
having paid its own layout. Here the engine (constrained or tight) runs once, at the dpi the
file is written at, and is then removed, so ``savefig`` renders straight away; the axes stay
where the layout put them, so the picture is the same.

The pixels are encoded by Pillow here rather than by ``savefig(format="png")``: an opaque
figure (every demo figure: white face, no transparency) is written as RGB, not RGBA, at zlib
level 3, not 6. The decoded pixels are the ones savefig's PNG holds (a test decodes both);
the encoding takes half the time (~25 ms instead of ~45 ms for a 1100 × 900 trace) and the
file is no larger, since the alpha channel it drops is 255 everywhere.
"""

from __future__ import annotations

import functools
import io
from pathlib import Path

from shapegen.fileio import write_bytes_atomic

DPI = 110
#: The rc settings every figure is made under (:func:`styled`). ``axes.titley``: an axes title
#: sits at the top of the axes, the height at which matplotlib's automatic placement leaves it
#: when nothing rises above the axes (no tick labels or x label on top, no y offset text under
#: the title: none of these figures has any), so the picture is the same. Left automatic, every
#: draw would first run a tick pass over the y axis of the axes and of each twin to look for
#: such an offset text (a tenth of a trace figure's drawing time).
STYLE = {"axes.titley": 1.0}
#: zlib level of the PNG encoding: 3 is as small as matplotlib's 6 on RGB line art (±2 %) and
#: about 1.6× faster to encode; higher levels buy < 5 % of size for several times the time.
PNG_COMPRESS_LEVEL = 3


def pyplot():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def styled(make):
    """Decorate a function that makes a figure: it runs under :data:`STYLE`, so every figure
    has the same settings without changing matplotlib's for anyone else in the process (and
    without importing matplotlib before a figure is made)."""
    @functools.wraps(make)
    def made(*args, **kwargs):
        import matplotlib as mpl
        with mpl.rc_context(STYLE):
            return make(*args, **kwargs)
    return made


def fixed_margins(fig, left: float, right: float, bottom: float, top: float, wgap: float = 0.0,
                  hgap: float = 0.0) -> None:
    """Place ``fig``'s subplot grid with margins and gaps in inches (what constrained layout
    chose for the figure's labels, with a little room to spare), instead of a layout engine:
    the engine's pass measures every tick label of every axes, a quarter of the figure's
    drawing time, to find margins that do not change while the labels' lengths do not."""
    w, h = fig.get_size_inches()
    nrows, ncols = fig.axes[0].get_subplotspec().get_gridspec().get_geometry()
    axes_w = (w - left - right - (ncols - 1) * wgap) / ncols
    axes_h = (h - bottom - top - (nrows - 1) * hgap) / nrows
    fig.subplots_adjust(left=left / w, right=1.0 - right / w, bottom=bottom / h, top=1.0 - top / h,
                        wspace=wgap / axes_w, hspace=hgap / axes_h)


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
    raw = io.BytesIO()
    try:
        fig.savefig(raw, format="rgba", dpi=dpi)     # the pixels savefig's PNG would hold
        renderer = fig.canvas.renderer                # the one that drew them, at ``dpi``
        size = (int(renderer.width), int(renderer.height))
        if size[0] * size[1] * 4 != raw.getbuffer().nbytes:
            raise RuntimeError(f"figure: {raw.getbuffer().nbytes} bytes of pixels for {size}")
    finally:
        pyplot().close(fig)
    return encode_png(raw.getvalue(), size, dpi)


def encode_png(rgba: bytes, size: tuple[int, int], dpi: int = DPI) -> bytes:
    """A PNG of the RGBA pixel buffer ``rgba`` (``size`` = width, height): RGB when every pixel
    is opaque (the same picture, a quarter fewer bytes to filter and compress), else RGBA.
    The metadata are matplotlib's own (Software, physical dpi)."""
    import matplotlib as mpl
    import numpy as np
    from PIL import Image, PngImagePlugin
    image = Image.frombuffer("RGBA", size, rgba, "raw", "RGBA", 0, 1)
    if np.frombuffer(rgba, np.uint8)[3::4].min() == 255:
        image = image.convert("RGB")
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", f"Matplotlib version{mpl.__version__}, https://matplotlib.org/")
    out = io.BytesIO()
    image.save(out, format="png", compress_level=PNG_COMPRESS_LEVEL, pnginfo=info, dpi=(dpi, dpi))
    return out.getvalue()


def save_png(fig, path: str | Path, option: str = "plot", dpi: int = DPI) -> Path:
    """Write ``fig`` as a PNG to ``path`` atomically (``option`` names the path in errors)."""
    write_bytes_atomic(path, png_bytes(fig, dpi), option)
    return Path(path)
