"""A sketch's polylines as a plot: laid out on a page, merged and ordered by vpype, written as
SVG or G-code, with what the optimisation saves.

``plan`` is the one geometry pipeline. The polylines (sheet millimetres, ``Trajectory``'s
frame) go on a ``Page``: the arm's 210 x 210 mm sheet at 1:1 (``SHEET``), or a paper
(``page``), fitted inside its margins with the aspect ratio kept and centred. Then vpype's
``linemerge`` joins lines whose ends lie within a tolerance and ``linesort --two-opt`` orders
(and reverses) them to shorten the pen-up travel. ``PlotStats`` of the layout before and after
give the pen-up distance and a plot-time estimate from a ``plotters.Plotter``; ``to_svg`` and
``to_gcode`` (vpype-gcode's ``gwrite``) write the optimised plot with them, ``to_hpgl``
(vpype's ``write_hpgl``) for one of vpype's HPGL plotters, on that plotter's paper. ``order`` is the
same ordering without merging or reversing, for the arm (``trajectory.visit_in_order``).

The document is in vpype's unit, the CSS pixel (``PX_PER_MM`` a millimetre); page y points
down, as on the sheet. Pen-up distance is vpype's: from each line's end to the next line's
start (not from or back to a home position).
"""

from __future__ import annotations

import copy
import dataclasses
import io
import math
import re
import shlex
import tempfile
from pathlib import Path
from typing import NamedTuple

import numpy as np
import vpype as vp
import vpype_cli

from ddhrl.core.geometry import DRAWING_HALF_SIZE
from ddhrl.deploy.plotters import Plotter

PX_PER_MM = vp.convert_length("mm")
SHEET_MM = 2000.0 * DRAWING_HALF_SIZE
"""The arm's sheet's side in millimetres."""
MERGE_TOLERANCE_MM = 0.25
"""Ends closer than this on the page are joined: a third of ``PEN_MM``, so the joining segment
lies inside the drawn line."""
PEN_MM = 0.75
"""The SVG's line width (a fine plotter pen)."""
ORIENTATIONS = ("portrait", "landscape")


@dataclasses.dataclass(frozen=True)
class Page:
    """A ``width_mm`` x ``height_mm`` page. ``fit``: the sketch scaled to fill the space
    ``margin_mm`` inside every edge, its aspect ratio kept, and centred there; else the
    polylines stay where they are (the arm's sheet)."""

    width_mm: float
    height_mm: float
    margin_mm: float = 0.0
    fit: bool = True

    def __str__(self) -> str:
        return f"{self.width_mm:g} x {self.height_mm:g} mm"


SHEET = Page(SHEET_MM, SHEET_MM, fit=False)


def nonnegative_mm(name: str, mm: float) -> float:
    """``mm`` if it is a finite length >= 0, else a ValueError naming it."""
    if not (math.isfinite(mm) and mm >= 0):
        raise ValueError(f"{name} {mm:g} mm: expected a length >= 0")
    return mm


def page(paper: str, margin_mm: float = 10.0, orientation: str | None = None) -> Page:
    """The page ``paper`` names: one of vpype's sizes (``a4``, ``a3``, ``letter``, ...) or
    ``WxH`` with a unit (``200x150mm``, ``8x10in``), turned to ``orientation`` (None: as
    named; vpype's named sizes are portrait), with the sketch fitted ``margin_mm`` inside."""
    text = paper.strip().lower()
    named = sorted(set(vp.PAGE_SIZES) - {"tight"})
    try:
        # A bare "200x150" is vpype's pixels: ask for the unit instead of guessing it.
        if text not in named and not re.search(r"[a-z]$", text):
            raise ValueError
        width, height = (x / PX_PER_MM for x in vp.convert_page_size(text))
    except ValueError:
        raise ValueError(f"paper {paper!r}: expected one of {', '.join(named)} or WxH with a "
                         "unit, e.g. 200x150mm") from None
    if not (math.isfinite(width) and math.isfinite(height) and width > 0 and height > 0):
        raise ValueError(f"paper {paper!r}: the page must have a positive width and height")
    if orientation not in (None, *ORIENTATIONS):
        raise ValueError(f"orientation {orientation!r}: expected one of {ORIENTATIONS}")
    if orientation is not None and (width > height) != (orientation == "landscape"):
        width, height = height, width
    nonnegative_mm("margin", margin_mm)
    if 2 * margin_mm >= min(width, height):
        raise ValueError(f"margin {margin_mm:g} mm leaves no room on a {width:g} x {height:g} "
                         f"mm page; use less than {min(width, height) / 2:g} mm")
    return Page(width, height, margin_mm)


class PlotStats(NamedTuple):
    lines: int  # pen-down polylines: each is one lowering and one lift of the pen
    pen_down_mm: float
    pen_up_mm: float
    time_s: float  # at the plotter's speeds (no acceleration), lifts and landings included


class Plot(NamedTuple):
    document: vp.Document  # the optimised plot on the page (px)
    page: Page
    plotter: Plotter
    before: PlotStats  # the lines in the sketch's order, laid out
    after: PlotStats  # merged and ordered


def pen_down_lines(starts, ends, down) -> list[np.ndarray]:
    """Polylines ``(P, 2)`` of strokes from ``starts`` to ``ends`` (``(S, 2)``, any unit), one
    per run of pen-down strokes (``down > 0.5``), what is drawn between two pen lifts: the
    run's first start, then each stroke's start where it is not the previous end (a synced
    tip, a tracking error from the plan), and its end."""
    lines: list[list[np.ndarray]] = []
    was_down = False
    for at, end, pen in zip(np.asarray(starts), np.asarray(ends), np.asarray(down), strict=True):
        if pen > 0.5:
            if not was_down:
                lines.append([at])
            elif not np.allclose(lines[-1][-1], at, atol=1e-6):
                lines[-1].append(at)
            lines[-1].append(end)
        was_down = pen > 0.5
    return [np.asarray(line) for line in lines]


def _lines(document: vp.Document) -> vp.LineCollection:
    return document.layers.get(1, vp.LineCollection())


def stats(document: vp.Document, plotter: Plotter) -> PlotStats:
    lines = _lines(document)
    down = lines.length() / PX_PER_MM
    up = lines.pen_up_length()[0] / PX_PER_MM
    time = (down / plotter.draw_mm_s + up / plotter.travel_mm_s
            + 2 * len(lines) * plotter.pen_lift_s)
    return PlotStats(len(lines), down, up, time)


def _complex(lines_mm) -> list[np.ndarray]:
    return [np.asarray(line, np.float64) @ np.array([1.0, 1j]) for line in lines_mm]


def laid_out(lines_mm, page_: Page) -> vp.Document:
    """The polylines (each ``(P, 2)`` mm) on the page, fitted if ``page_.fit``."""
    document = vp.Document(vp.LineCollection(_complex(lines_mm)),
                           page_size=(page_.width_mm * PX_PER_MM, page_.height_mm * PX_PER_MM))
    document.scale(PX_PER_MM)
    bounds = document.bounds()
    if page_.fit and bounds is not None:
        x0, y0, x1, y1 = bounds
        room_x, room_y = (side - 2 * page_.margin_mm * PX_PER_MM for side in document.page_size)
        # Written here, not as vpype's `layout`, which divides by both extents: one is zero for
        # a sketch that is a single straight stroke.
        scales = [room / extent for room, extent in ((room_x, x1 - x0), (room_y, y1 - y0))
                  if extent > 0]
        document.translate(-(x0 + x1) / 2, -(y0 + y1) / 2)
        document.scale(min(scales) if scales else 1.0)
        document.translate(document.page_size[0] / 2, document.page_size[1] / 2)
    return document


def plan(lines_mm, page_: Page, plotter: Plotter,
         merge_tolerance_mm: float = MERGE_TOLERANCE_MM, optimise: bool = True) -> Plot:
    """The polylines laid out on ``page_``, merged and ordered (``optimise``; else in their own
    order); never more pen-up travel than their own order has (vpype's sort guards its own
    step, not the merge before it)."""
    nonnegative_mm("merge tolerance", merge_tolerance_mm)
    document = laid_out(lines_mm, page_)
    before = stats(document, plotter)
    optimised = document
    if optimise and len(_lines(document)):
        optimised = vpype_cli.execute(
            f"linemerge --tolerance {merge_tolerance_mm * PX_PER_MM!r} linesort --two-opt",
            document)
    after = stats(optimised, plotter)
    if after.pen_up_mm > before.pen_up_mm:
        optimised, after = document, before
    return Plot(optimised, page_, plotter, before, after)


def order(lines_mm, start_mm) -> list[int]:
    """Indices of ``lines_mm`` in the order vpype's ``linesort`` (greedy, no line reversed)
    visits them from ``start_mm``."""
    if len(lines_mm) < 2:
        return list(range(len(lines_mm)))
    start = complex(*np.asarray(start_mm, np.float64))
    lines = _complex(lines_mm)
    # A zero-length first line: linesort keeps the first line first and starts from its end.
    sorted_ = vpype_cli.execute("linesort --no-flip",
                                vp.Document(vp.LineCollection([[start, start], *lines])))
    where: dict[bytes, list[int]] = {}
    for i, line in enumerate(lines):
        where.setdefault(line.tobytes(), []).append(i)
    return [where[line.tobytes()].pop(0) for line in _lines(sorted_)[1:]]


def summary(plot: Plot) -> str:
    """One line: the page, the plotter, and what merging and ordering changed."""
    b, a = plot.before, plot.after
    return (f"{plot.page} page, plotter {plot.plotter.name}: {b.lines} -> {a.lines} lines, "
            f"pen-up {b.pen_up_mm:.1f} -> {a.pen_up_mm:.1f} mm, estimated plot time "
            f"{b.time_s:.1f} -> {a.time_s:.1f} s")


def _metadata(plot: Plot) -> str:
    fields = {"plotter": plot.plotter.name, "page_mm": f"{plot.page.width_mm:g}x"
              f"{plot.page.height_mm:g}", "margin_mm": f"{plot.page.margin_mm:g}"}
    for when, value in (("before", plot.before), ("after", plot.after)):
        fields |= {f"lines_{when}": str(value.lines),
                   f"pen_down_mm_{when}": f"{value.pen_down_mm:.2f}",
                   f"pen_up_mm_{when}": f"{value.pen_up_mm:.2f}",
                   f"plot_time_s_{when}": f"{value.time_s:.2f}"}
    attributes = " ".join(f'{k}="{v}"' for k, v in fields.items())
    return f'<ddhrl:plot xmlns:ddhrl="urn:ddhrl:plot" {attributes}>{summary(plot)}</ddhrl:plot>'


def to_svg(plot: Plot, pen_mm: float = PEN_MM) -> str:
    """The plot as vpype writes it, in millimetres (the page's ``width``/``height`` and the
    ``viewBox`` user unit), with ``PlotStats`` before and after in its ``<metadata>``."""
    mm = copy.deepcopy(plot.document)
    mm.scale(1 / PX_PER_MM)
    mm.page_size = (plot.page.width_mm, plot.page.height_mm)
    _lines(mm).set_property(vp.METADATA_FIELD_PEN_WIDTH, pen_mm)
    out = io.StringIO()
    # set_date=False: the same sketch gives the same file.
    vp.write_svg(out, mm, source_string="ddhrl", color_mode="none", set_date=False)
    text = out.getvalue()
    # vpype sizes the page in cm from pixels; the user units above are millimetres.
    root = re.search(r"<svg [^>]*>", text)
    sized = re.sub(r'\b(width|height)="[^"]*"', lambda m: '{}="{:g}mm"'.format(
        m.group(1), getattr(plot.page, f"{m.group(1)}_mm")), root.group(0))
    text = text[:root.start()] + sized + text[root.end():]
    return text.replace("<metadata>", "<metadata>\n    " + _metadata(plot), 1)


def _escaped(template: str) -> str:
    return template.replace("{", "{{").replace("}", "}}")


def _gwrite_profile(plot: Plot) -> dict:
    """vpype-gcode's ``gwrite`` profile for ``plot``'s plotter: mm, absolute, y up from the
    page's bottom-left corner, pen-up moves G0, pen-down G1 at the plotter's speed."""
    plotter = plot.plotter
    return {
        "unit": "mm",
        "vertical_flip": True,
        "document_start": _escaped(f"; ddhrl sketch: {summary(plot)}\n"
                                   f"; origin at the page's bottom-left corner, y up\n"
                                   f"G21\nG90\n{plotter.pen_up}\n"),
        "segment_first": "G0 X{x:.3f} Y{y:.3f}\n" + _escaped(plotter.pen_down) + "\n",
        "segment": "G1 X{x:.3f} Y{y:.3f} F" + f"{plotter.draw_mm_s * 60:g}\n",
        "line_end": _escaped(plotter.pen_up) + "\n",
        "document_end": "G0 X0 Y0\n",
    }


def to_gcode(plot: Plot) -> str:
    """The plot through vpype-gcode's ``gwrite``, with ``_gwrite_profile``."""
    name = f"ddhrl-{plot.plotter.name}"
    vp.config_manager.config.setdefault("gwrite", {})[name] = _gwrite_profile(plot)
    # gwrite writes only to a named file: a private one, read back and removed.
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "plot.gcode"
        vpype_cli.execute(f"gwrite --profile {name} {shlex.quote(str(path))}", plot.document)
        return path.read_text()


HPGL_DEVICES = tuple(vp.config_manager.get_plotter_list())
"""The HPGL plotters vpype has a configuration of (paper sizes, origin, plottable area)."""


def _hpgl_pen_down(text: str) -> float:
    """Plotter units drawn by an HPGL program of relative moves (``write_hpgl``'s: ``PR``, then
    ``PD dx,dy,...`` pen-down)."""
    total = 0.0
    for command in text.split(";"):
        if command.startswith("PD") and len(command) > 2:
            steps = np.array([float(x) for x in command[2:].split(",")]).reshape(-1, 2)
            total += float(np.linalg.norm(steps, axis=1).sum())
    return total


def to_hpgl(plot: Plot, device: str) -> tuple[str, str]:
    """``(program, note)``: the plot through vpype's ``write_hpgl`` for ``device`` (one of
    ``HPGL_DEVICES``) on its paper of the plot's page size (either orientation), the sketch
    where it lies on the page; ``note`` is the paper's configuration note (the mode the
    plotter must be in). A ``ValueError`` for another device, a page that is none of its
    papers, or a sketch past the paper's plottable area (which vpype would crop)."""
    config = vp.config_manager.get_plotter_config(device) if device in HPGL_DEVICES else None
    if config is None:
        raise ValueError(f"HPGL device {device!r}: expected one of {', '.join(HPGL_DEVICES)}")
    size = sorted((plot.page.width_mm, plot.page.height_mm))
    papers = [p for p in config.paper_configs if p.paper_size is None or np.allclose(
        sorted(x / PX_PER_MM for x in p.paper_size), size, atol=1.0)]
    if not papers:
        names = ", ".join(p.name for p in config.paper_configs)
        raise ValueError(f"HPGL for the {device} takes its papers only ({names}), not a "
                         f"{plot.page} page: pass one as --paper")
    paper = papers[0]
    landscape = plot.page.width_mm > plot.page.height_mm

    def program(document: vp.Document) -> str:
        out = io.StringIO()
        vp.write_hpgl(out, document, paper.name, landscape, center=False, device=device,
                      velocity=None, quiet=True)
        return out.getvalue()

    bounds = plot.document.bounds()
    if bounds is not None:  # the sketch's bounding box, drawn: cropped, it comes out shorter
        x0, y0, x1, y1 = bounds
        box = vp.Document(vp.LineCollection([[x0 + y0 * 1j, x1 + y0 * 1j, x1 + y1 * 1j,
                                              x0 + y1 * 1j, x0 + y0 * 1j]]),
                          page_size=plot.document.page_size)
        drawn = _hpgl_pen_down(program(box)) * config.plotter_unit_length
        if drawn < 2 * ((x1 - x0) + (y1 - y0)) - 4 * config.plotter_unit_length:
            raise ValueError(f"the sketch reaches past the {device}'s plottable area on "
                             f"{paper.name} paper; raise --margin")
    return program(plot.document), paper.info
