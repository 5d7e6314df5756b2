"""The fitting report's parameter figure (issue 27 item 7): the legend of the threshold and gain
bars covers none of them (it sat inside the gains panel, on the wrist-pronation bars)."""

from __future__ import annotations

import io

from matplotlib.backends.backend_agg import FigureCanvasAgg
from PIL import Image

from handtune.movements import DOF_NAMES
from handtune.report import figures


def _params(gain: float) -> dict:
    return {"dofs": [{"name": name, "enabled": True,
                      "threshold": {"pos": 0.2, "neg": 0.25},
                      "gain": {"pos": gain, "neg": gain * 0.9}} for name in DOF_NAMES]}


def test_the_legend_covers_no_bar():
    for gain in (1.0, 2.5):  # long gain bars reach the panel's right edge
        fig = figures.parameter_figure(_params(gain))
        canvas = FigureCanvasAgg(fig)
        canvas.draw()
        renderer = canvas.get_renderer()
        [legend] = fig.legends
        box = legend.get_window_extent(renderer)
        assert [t.get_text() for t in legend.get_texts()] == ["+ direction", "− direction"]
        bars = [p for ax in fig.axes for p in ax.patches]
        assert len(bars) == 2 * 2 * len(DOF_NAMES)  # thresholds and gains, two directions
        for bar in bars:
            assert not box.overlaps(bar.get_window_extent(renderer)), bar
        # nor any panel: the legend is below both
        for ax in fig.axes:
            assert box.y1 <= ax.get_window_extent(renderer).y0
    png = figures.parameter_bars(_params(1.0))
    assert Image.open(io.BytesIO(png)).size[0] > 0
