"""Plotter output: the page asked for (mm, margins, centred, aspect kept), vpype's merging and
ordering never lengthening the pen-up travel, and the G-code's moves and pen commands."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from plot_files import gcode_lines, svg_page_and_lines

from ddhrl.deploy import plot, plotters


def chain(n: int = 24, seed: int = 0) -> list[np.ndarray]:
    """A wandering polyline on the sheet (mm) cut into ``n`` touching segments, shuffled and
    some reversed: a sketch whose strokes are in the worst order."""
    rng = np.random.default_rng(seed)
    points = np.cumsum(rng.normal(0, 12, (n + 1, 2)), axis=0)
    points = 40 + 130 * (points - points.min(0)) / np.ptp(points, axis=0)
    segments = [points[i:i + 2] for i in range(n)]
    segments = [s[::-1] if rng.random() < 0.5 else s for s in segments]
    return [segments[i] for i in rng.permutation(n)]


@pytest.mark.parametrize("paper, margin, orientation, size", [
    ("a4", 10.0, None, (210, 297)),
    ("200x150mm", 15.0, None, (200, 150)),
    ("letter", 20.0, "landscape", (279.4, 215.9)),
    ("A3", 0.0, "portrait", (297, 420)),
])
def test_the_svg_is_the_page_asked_in_mm_with_the_sketch_fitted_and_centred(
        paper, margin, orientation, size):
    lines = chain()
    page = plot.page(paper, margin, orientation)
    drawn = plot.plan(lines, page, plotters.AXIDRAW)
    text = plot.to_svg(drawn)
    (width, height), parsed = svg_page_and_lines(text)
    assert (width, height) == pytest.approx(size)
    points = np.concatenate(parsed)
    low, high = points.min(0), points.max(0)
    assert np.all(low >= margin - 1e-3) and np.all(high <= np.array(size) - margin + 1e-3)
    np.testing.assert_allclose((low + high) / 2, np.array(size) / 2, atol=1e-3)
    room = np.array(size) - 2 * margin
    assert np.min(np.abs((high - low) - room)) < 1e-3  # it fills the room on one axis
    source = np.concatenate(lines)
    np.testing.assert_allclose((high - low) / (high - low)[0],
                               np.ptp(source, axis=0) / np.ptp(source, axis=0)[0], rtol=1e-4)
    meta = ET.fromstring(text).find(".//{urn:ddhrl:plot}plot")
    assert float(meta.get("pen_up_mm_before")) == pytest.approx(drawn.before.pen_up_mm, abs=0.01)
    assert float(meta.get("pen_up_mm_after")) == pytest.approx(drawn.after.pen_up_mm, abs=0.01)
    assert float(meta.get("plot_time_s_after")) == pytest.approx(drawn.after.time_s, abs=0.01)
    assert meta.get("plotter") == "axidraw" and "pen-up" in meta.text


def test_without_a_paper_the_sketch_stays_where_the_arm_draws_it():
    lines = [np.array([[20.0, 30.0], [60.0, 35.0], [61.0, 80.0]]), np.array([[5.0, 5.0],
                                                                            [9.0, 9.0]])]
    drawn = plot.plan(lines, plot.SHEET, plotters.GENERIC)
    size, parsed = svg_page_and_lines(plot.to_svg(drawn))
    assert size == (210, 210)
    assert len(parsed) == 2  # in another order or direction, the same points
    np.testing.assert_allclose(np.unique(np.concatenate(parsed).round(3), axis=0),
                               np.unique(np.concatenate(lines), axis=0))


@pytest.mark.parametrize("seed", range(6))
def test_merging_and_ordering_never_lengthen_the_pen_up_travel(seed):
    rng = np.random.default_rng(seed)
    scattered = [rng.uniform(0, 210, (int(rng.integers(2, 5)), 2)) for _ in range(30)]
    for lines in (chain(seed=seed), scattered):
        drawn = plot.plan(lines, plot.page("a4"), plotters.GENERIC)
        before, after = drawn.before, drawn.after
        assert after.pen_up_mm <= before.pen_up_mm + 1e-9
        assert after.lines <= before.lines and after.time_s <= before.time_s + 1e-9
        # The ink is the same: merging adds only the joins, each shorter than the tolerance.
        assert -1e-9 <= after.pen_down_mm - before.pen_down_mm <= plot.MERGE_TOLERANCE_MM * 30
    touching = plot.plan(chain(seed=seed), plot.page("a4"), plotters.GENERIC)
    assert touching.after.lines == 1 and touching.after.pen_up_mm < 1e-6
    assert touching.before.pen_up_mm > 500  # the shuffled chain's jumps
    kept = plot.plan(chain(seed=seed), plot.page("a4"), plotters.GENERIC, optimise=False)
    assert kept.after == kept.before


@pytest.mark.parametrize("plotter", list(plotters.PLOTTERS.values()), ids=str)
def test_gcode_draws_the_plot_inside_the_page_with_the_plotters_pen_commands(plotter):
    page = plot.page("200x150mm", 12.0)
    drawn = plot.plan(chain(n=10), page, plotter, merge_tolerance_mm=0.0)
    text = plot.to_gcode(drawn)
    assert text.count(plotter.pen_down) == drawn.after.lines == 10
    assert text.count(plotter.pen_up) == drawn.after.lines + 1  # and once before the first
    assert f"F{plotter.draw_mm_s * 60:g}" in text and "G21" in text and "G90" in text
    lines, moves = gcode_lines(text, plotter.pen_up, plotter.pen_down, page.height_mm)
    moves = np.array(moves)
    assert np.all(moves >= -1e-3) and np.all(moves <= np.array([200, 150]) + 1e-3)
    expected = [np.stack([line.real, line.imag], 1) / plot.PX_PER_MM
                for line in drawn.document.layers[1]]
    assert len(lines) == len(expected)
    for got, want in zip(lines, expected, strict=True):
        np.testing.assert_allclose(got, want, atol=2e-3)
        assert np.all(got >= 12 - 2e-3) and np.all(got <= np.array([188, 138]) + 2e-3)


def test_the_arms_order_is_vpypes_nearest_first_from_the_start_without_reversing():
    lines = [np.array([[100.0, 0.0], [101.0, 0.0]]), np.array([[1.0, 0.0], [0.0, 0.0]]),
             np.array([[50.0, 0.0], [51.0, 0.0]])]
    assert plot.order(lines, (0.0, 0.0)) == [1, 2, 0]
    assert plot.order(lines, (200.0, 0.0)) == [0, 2, 1]
    assert plot.order(lines[:1], (0.0, 0.0)) == [0] and plot.order([], (0.0, 0.0)) == []


@pytest.mark.parametrize("paper, margin, why", [
    ("a9", 10.0, "expected one of"),
    ("200x150", 10.0, "with a unit"),
    ("0x150mm", 10.0, "positive width"),
    ("a4", 105.0, "leaves no room"),
    ("a4", -1.0, "expected a length >= 0"),
    ("a4", float("nan"), "expected a length >= 0"),
])
def test_a_bad_page_is_refused_in_one_line(paper, margin, why):
    with pytest.raises(ValueError, match=why) as error:
        plot.page(paper, margin)
    assert "\n" not in str(error.value)


def test_an_unknown_plotter_names_the_known_ones():
    with pytest.raises(ValueError, match="known: generic, axidraw"):
        plotters.get("plotomatic")


def test_hpgl_is_vpypes_on_the_devices_paper_and_refuses_what_it_would_crop():
    lines = chain()
    drawn = plot.plan(lines, plot.page("a4", 15.0), plotters.get("generic"))
    text, note = plot.to_hpgl(drawn, "hp7475a")
    assert text.startswith("IN;") and "SP1;" in text and "Metric" in note
    unit_mm = vp_unit_mm("hp7475a")
    # Relative moves on the plotter's grid: the pen-down length is the plot's, to rounding.
    assert plot._hpgl_pen_down(text) * unit_mm == pytest.approx(drawn.after.pen_down_mm,
                                                                rel=1e-3)
    for page, why in ((plot.page("a4", 0.0), "plottable area"),
                      (plot.SHEET, "takes its papers only"),
                      (plot.page("200x150mm", 15.0), "takes its papers only")):
        with pytest.raises(ValueError, match=why):
            plot.to_hpgl(plot.plan(lines, page, plotters.get("generic")), "hp7475a")
    with pytest.raises(ValueError, match="expected one of"):
        plot.to_hpgl(drawn, "no-such-plotter")


def vp_unit_mm(device: str) -> float:
    import vpype as vp

    return vp.config_manager.get_plotter_config(device).plotter_unit_length / plot.PX_PER_MM
