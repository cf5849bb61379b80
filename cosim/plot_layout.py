"""Margins and gaps of a figure's grid of axes from its label sizes, measured without drawing it.

``fit_margins(fig)`` does the job of matplotlib's ``tight_layout`` for a figure whose axes all sit on one
grid (``Figure.subplots`` or one ``add_gridspec``): no label, tick label or title is cut off or overlaps
a neighbour. ``tight_layout`` finds that space by laying out every artist of the figure, a full draw
that costs as much as the draw that writes the PNG; here only the texts that take space are measured
(axis labels, titles, the formatted tick labels at the ticks the locators place), which is a small
fraction of it. The plot of a run is drawn at the end of every run, so that cost is paid per run.
"""

from __future__ import annotations

PAD_IN = 0.06  # inches between a text and what is next to it, and to the figure's edge


def fit_margins(fig, pad: float = PAD_IN) -> None:
    """Set ``fig``'s grid parameters (left, right, bottom, top, wspace, hspace) so that every axes'
    labels fit; the figure's ``suptitle``, if any, gets room above the top row."""
    from matplotlib import rcParams
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.font_manager import FontProperties
    from matplotlib.text import Text

    axes = [a for a in fig.axes if a.get_subplotspec() is not None]
    if not axes:
        return
    canvas = fig.canvas if isinstance(fig.canvas, FigureCanvasAgg) else FigureCanvasAgg(fig)
    renderer = canvas.get_renderer()
    dpi = fig.dpi
    width_in, height_in = fig.get_size_inches()

    def size(text: Text) -> tuple[float, float]:
        if not text.get_visible() or not text.get_text():
            return 0.0, 0.0
        box = text.get_window_extent(renderer)
        return box.width / dpi, box.height / dpi

    def tick_labels(axis, on: bool) -> tuple[float, float]:
        """The widest and tallest formatted tick label in view (inches), 0 with the labels off."""
        if not on:
            return 0.0, 0.0
        lo, hi = sorted(axis.get_view_interval())
        locs = [x for x in axis.get_majorticklocs() if lo - 1e-9 * abs(hi - lo) <= x <= hi + 1e-9 * abs(hi - lo)]
        labels = axis.get_major_formatter().format_ticks(locs) if locs else []
        props = FontProperties(size=rcParams[f"{axis.axis_name}tick.labelsize"])
        w = h = 0.0
        for s in labels:
            bw, bh = size(Text(text=s, fontproperties=props, figure=fig))
            w, h = max(w, bw), max(h, bh)
        return w, h

    tick_pad = 0.05  # matplotlib's tick length and label pad at its default sizes (3.5 + 3.5 points)
    need = []
    for ax in axes:
        spec = ax.get_subplotspec()
        x_on = ax.xaxis.get_tick_params(which="major").get("labelbottom", True)
        y_on = ax.yaxis.get_tick_params(which="major").get("labelleft", True)
        ytw, _ = tick_labels(ax.yaxis, y_on)
        _, xth = tick_labels(ax.xaxis, x_on)
        ylw, ylh = size(ax.yaxis.label)
        ylabel = ylh if ax.yaxis.label.get_rotation() % 180 == 90 else ylw
        xlabel = size(ax.xaxis.label)[1] if ax.xaxis.label.get_text() else 0.0
        title = max(size(t)[1] for t in (ax.title, ax._left_title, ax._right_title))
        offset = size(ax.yaxis.get_offset_text())[1]
        left = (ytw + tick_pad if y_on else 0.0) + (ylabel + pad if ylabel else 0.0)
        bottom = (xth + tick_pad if x_on else 0.0) + (xlabel + pad if xlabel else 0.0)
        top = max(title + pad if title else 0.0, offset + pad if offset else 0.0)
        need.append((spec.rowspan.start, spec.rowspan.stop, spec.colspan.start, left, bottom, top))
    rows, cols = axes[0].get_subplotspec().get_gridspec().get_geometry()
    first_col = max([n[3] for n in need if n[2] == 0], default=0.0)
    last_row = max([n[4] for n in need if n[1] == rows], default=0.0)
    first_row = max([n[5] for n in need if n[0] == 0], default=0.0)
    gap_w = max([n[3] for n in need if n[2] > 0], default=0.0)  # a column's left labels sit in the gap
    gap_h = max([n[4] + t[5] for n in need if n[1] < rows for t in need if t[0] == n[1]] +
                [n[4] for n in need if n[1] < rows], default=0.0)
    suptitle = size(fig._suptitle)[1] + pad if fig._suptitle is not None else 0.0
    left = (pad + first_col) / width_in
    right = 1.0 - pad / width_in
    bottom = (pad + last_row) / height_in
    top = 1.0 - (pad + suptitle + first_row) / height_in
    # wspace / hspace are fractions of the mean axes' width / height
    axes_w = (right - left) * width_in - (cols - 1) * (gap_w + pad)
    axes_h = (top - bottom) * height_in - (rows - 1) * (gap_h + pad)
    wspace = (gap_w + pad) / max(axes_w / cols, 1e-3) if cols > 1 else 0.0
    hspace = (gap_h + pad) / max(axes_h / rows, 1e-3) if rows > 1 else 0.0
    fig.subplots_adjust(left=left, right=right, bottom=bottom, top=max(top, bottom + 0.05),
                        wspace=wspace, hspace=hspace)
