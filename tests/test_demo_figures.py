"""The demo's maneuver figure: each panel names its line styles, and the styles it names are the
ones its curves are drawn with."""

from __future__ import annotations

import numpy as np
from matplotlib.legend import Legend

from shapegen.report.demo_figures import maneuvers_figure, pyplot as _plt


def _rows():
    rows = []
    for R in (1.295, 3.295):
        for L in (10.0, 20.0, 30.0):
            un = 0.3 * L * R
            rows.append({"length_m": L, "offset_m": R, "unshaped_pp_m": un,
                         "paper_pp_m": un / 10, "paper_reduction_pct": 90.0 + R,
                         "shapegen_pp_m": un / 40, "shapegen_reduction_pct": 97.5 - R})
    return rows


def _legend_styles(ax):
    """{label: linestyle} over every legend of ``ax`` (a second legend is an added artist)."""
    out = {}
    for leg in (c for c in ax.get_children() if isinstance(c, Legend)):
        for h, t in zip(leg.legend_handles, leg.get_texts()):
            out[t.get_text()] = h.get_linestyle()
    return out


def test_left_panel_legend_names_the_line_style_of_each_command():
    plt = _plt()
    rows = _rows()
    fig = maneuvers_figure(plt, rows, ["paper", "shapegen"])
    try:
        left, right = fig.axes
        styles = _legend_styles(left)
        labels = {lab.split(" (")[0]: ls for lab, ls in styles.items() if "(" in lab}
        assert labels.keys() == {"unshaped", "paper", "shapegen"}
        assert len(set(labels.values())) == 3
        assert sum(lab.startswith("R = ") for lab in styles) == 2       # one colour per R
        # Each named style is the one the command's curves are drawn with (by their data).
        for cmd, ls in labels.items():
            key = f"{cmd}_pp_m"
            for R in (1.295, 3.295):
                y = [r[key] for r in rows if r["offset_m"] == R]
                drawn = [ln for ln in left.get_lines() if np.allclose(ln.get_ydata(), y)]
                assert drawn and all(ln.get_linestyle() == ls for ln in drawn), cmd
        right_labels = {lab.split(" (")[0] for lab in _legend_styles(right) if "(" in lab}
        assert right_labels == {"paper", "shapegen"}
    finally:
        plt.close(fig)


def _legacy_png(fig) -> bytes:
    import io
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    _plt().close(fig)
    return buf.getvalue()


def _pixels(png: bytes) -> np.ndarray:
    import io

    from PIL import Image
    return np.asarray(Image.open(io.BytesIO(png)).convert("RGBA"))


def _mode(png: bytes) -> str:
    import io

    from PIL import Image
    return Image.open(io.BytesIO(png)).mode


def _tight_figure():
    plt = _plt()
    fig, (a, b) = plt.subplots(2, 1, figsize=(6, 4), sharex=True)
    a.plot([0, 1, 2], [0, 10, 5], label="a long legend label")
    a.set_ylabel("a label that needs room (m)")
    a.twinx().set_ylabel("position (m)")
    b.step([0, 1, 2], [0, 1, 0], where="post")
    b.set_xlabel("time from the press (s)")
    fig.tight_layout()
    return fig


def _constrained_figure():
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(7, 3), constrained_layout=True)
    a.semilogy([10, 20, 30], [0.5, 2.0, 9.0], "-o", label="unshaped")
    a.legend(fontsize=7)
    a.set_ylabel("residual sway p-p (m)")
    b.plot([10, 20, 30], [90, 95, 97])
    b.set_xlabel("hoisting length (m)")
    return fig


def test_figures_are_drawn_once_and_hold_the_pixels_savefig_drew(monkeypatch):
    """png_bytes lays the figure out once and draws it once, and its PNG decodes to the pixels
    of the one savefig wrote with the layout engine left on (constrained and tight layouts);
    an opaque figure is stored as RGB."""
    from matplotlib.figure import Figure

    from shapegen.report.figures import png_bytes
    builders = [_constrained_figure, _tight_figure]
    for build in builders:
        draws = []
        real_draw = Figure.draw
        monkeypatch.setattr(Figure, "draw", lambda self, r: (draws.append(1), real_draw(self, r))[1])
        png = png_bytes(build())
        monkeypatch.setattr(Figure, "draw", real_draw)
        assert len(draws) == 1
        legacy = _legacy_png(build())
        assert _mode(png) == "RGB" and _mode(legacy) == "RGBA"
        assert np.array_equal(_pixels(png), _pixels(legacy))
    # Without running the engine the constrained figure would keep its default margins: the
    # comparison above can tell the difference.
    fig = builders[0]()
    fig.set_layout_engine("none")
    assert not np.array_equal(_pixels(_legacy_png(fig)), _pixels(_legacy_png(builders[0]())))


def test_a_transparent_figure_keeps_its_alpha():
    from shapegen.report.figures import png_bytes
    def build():
        fig = _tight_figure()
        fig.patch.set_alpha(0.0)
        return fig
    png = png_bytes(build())
    assert _mode(png) == "RGBA"
    px = _pixels(png)
    assert px[..., 3].min() == 0
    assert np.array_equal(px, _pixels(_legacy_png(build())))


def _modes_rows():
    return [{"length_m": L, "offset_m": R, "f1_hz": 0.9 / L ** 0.5 - 0.01 * R, "f2_hz": 0.5 + 0.02 * R}
            for R in (1.295, 3.295) for L in (10.0, 20.0, 30.0)]


def test_fixed_margin_figures_hold_every_label_inside_the_picture():
    """The demo figures have fixed margins, no layout engine: every tick label, axis label,
    title and legend (the maneuver figure's style legends sit above its axes) must still lie
    inside the figure, and the axes must not overlap."""
    from shapegen.report.demo_figures import modes_figure
    plt = _plt()
    for fig in (maneuvers_figure(plt, _rows(), ["paper", "shapegen"]),
                modes_figure(_modes_rows(), _modes_rows(), [(0.08, 0.3), (0.5, 0.6)])):
        try:
            assert fig.get_layout_engine() is None
            fig.set_dpi(110)
            renderer = fig.canvas.get_renderer()
            box = fig.get_tightbbox(renderer)
            w, h = fig.get_size_inches()
            assert box.x0 >= 0 and box.y0 >= 0 and box.x1 <= w and box.y1 <= h, (box, w, h)
            boxes = [ax.get_tightbbox(renderer) for ax in fig.axes]
            assert boxes[0].x1 < boxes[1].x0       # the left panel's labels stop before the right's
        finally:
            plt.close(fig)


def test_the_figures_style_places_the_titles_where_matplotlib_would(monkeypatch, tmp_path):
    """figures.STYLE fixes every axes title at the top of its axes (no automatic placement at
    draw time): the pixels are the automatic placement's, and the style does reach the titles
    (moved, they are not)."""
    from shapegen.report import figures
    from shapegen.report.demo_figures import modes_figure
    from shapegen.report.dynamics_plots import plot_residual_maps
    residual_rows = [{"length_m": L, "offset_m": R, "unshaped_pp_m": 0.1 * L, "shaped_pp_m": 0.01 * L,
                      "reduction_pct": 90.0 + R} for R in (1.5, 3.5) for L in (10.0, 20.0, 30.0)]

    def pictures(style):
        monkeypatch.setattr(figures, "STYLE", style)
        modes = figures.png_bytes(modes_figure(_modes_rows(), _modes_rows(), [(0.08, 0.3), (0.5, 0.6)]))
        plot_residual_maps(residual_rows, tmp_path / "r.png")
        return _pixels(modes), _pixels((tmp_path / "r.png").read_bytes())
    styled = pictures(figures.STYLE)
    automatic = pictures({"axes.titley": None})
    moved = pictures({"axes.titley": 1.05})
    for s, a, m in zip(styled, automatic, moved):
        assert np.array_equal(s, a)
        assert not np.array_equal(s, m)
