"""Hostile and damaged data files: what the loaders must refuse, in one ``DataError`` line.

Pickles in ``.npz`` members must never run code or crash NumPy; ``data:`` specs must stay below
the data root; images may not cost more memory than their own pixels (nor decode a bomb), and
their 16-bit grey levels must not be clipped; coordinates too large to fit must be refused,
not collapse to a dot; malformed JSON, zip members and label arrays, and a cache folder that
cannot be written, must each give one line, never a traceback. The fuzz suite
(``test_data_fuzz.py``) searches for more of the same; these are the known cases, fixed.
"""

from __future__ import annotations

import io
import json
import struct
import subprocess
import sys
import textwrap
import tracemalloc
import urllib.request
import zlib
from pathlib import Path

import numpy as np
import pytest
from npz_members import (
    ROWS,
    Payload,
    hostile_calls,
    npy_member,
    object_header,
    objects,
    write_zip,
)
from numpy.lib import format as npy_format
from PIL import Image, ImageDraw

from ddhrl.data import DataError, load, npyfile, quickdraw, raster, strokes
from ddhrl.data import root as data_root

pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")  # overflow is a bug here

SIZE = 42
REPO = Path(__file__).resolve().parents[1]
SQUARE = [[[10, 200, 200, 10, 10], [10, 10, 200, 200, 10]]]


def raises_one_line(match, fn, *args, **kwargs) -> str:
    with pytest.raises(DataError, match=match) as info:
        fn(*args, **kwargs)
    assert "\n" not in str(info.value)
    return str(info.value)


def write_ndjson(path, drawings):
    path.write_text("".join(json.dumps({"word": "w", "drawing": d}) + "\n" for d in drawings))
    return path


# --- pickles in .npz members -------------------------------------------------------------------


@pytest.mark.parametrize("k", range(6))
@pytest.mark.parametrize("where", ["element", "whole member"])
def test_malicious_pickles_are_refused_and_never_run(tmp_path, k, where):
    sentinel = tmp_path / "pwned"
    payload = hostile_calls(sentinel)[k]
    data = npy_member(objects(ROWS, payload)) if where == "element" else npy_member(payload)
    path = write_zip(tmp_path / "evil.npz", {"train.npy": data})
    module = payload.call.__module__ or "builtins"
    message = raises_one_line(r"refusing to unpickle .* \(only NumPy arrays are loaded\)",
                              load, str(path))
    assert f"evil.npz: member train.npy: refusing to unpickle {module}." in message
    assert not sentinel.exists() and not list(tmp_path.glob("pwned*"))


def run_isolated(code: str, memory_limit: int | None = None) -> str:
    """Run ``code`` in a fresh interpreter (a crash or memory blow-up must not take pytest with
    it); its stdout, after checking it exited cleanly."""
    limit = "" if memory_limit is None else (
        "import resource; resource.setrlimit(resource.RLIMIT_AS, "
        f"({memory_limit}, {memory_limit}))\n"
    )
    done = subprocess.run([sys.executable, "-c", limit + textwrap.dedent(code)], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, f"exit {done.returncode}: {done.stderr[-2000:]}"
    return done.stdout


def test_inconsistent_pickled_array_states_are_refused_not_crashing(tmp_path):
    """NumPy trusts the states it is given: an object array whose state lists fewer items than
    its shape has reads past the list (a crash), and the C unpickler sizes its memo table from
    the index a stream names (gigabytes for a few bytes)."""
    from numpy._core.multiarray import _reconstruct

    state = (1, (10**6,), np.dtype(object), False, [ROWS])
    short = Payload(_reconstruct, np.ndarray, (0,), b"b", state=state)
    write_zip(tmp_path / "short.npz", {"train.npy": npy_member(short, shape=(10**6,))})
    memo_index = b"\x80\x02K\x01r\xff\xff\xff\x3f."  # LONG_BINPUT 2**30 - 1
    write_zip(tmp_path / "memo.npz", {"train.npy": object_header((1,)) + memo_index})
    out = run_isolated(f"""
        from ddhrl.data import DataError, load
        for name in ("short.npz", "memo.npz"):
            try:
                load({str(tmp_path)!r} + "/" + name)
            except DataError as error:
                print(error)
    """, memory_limit=4 * 2**30)
    lines = out.splitlines()
    assert len(lines) == 2 and all(": member train.npy: unreadable .npy: " in x for x in lines)


def test_numpy_pickles_of_every_protocol_and_module_name_still_load(tmp_path):
    drawings = objects(ROWS, ROWS[:3].astype(np.float32), ROWS.astype(">i4"))
    words = objects("cat", np.str_("dog"), "fish")
    for protocol in (2, 3, 4):
        data = npy_member(drawings, protocol=protocol)
        if protocol == 2:  # what NumPy 1.x under Python 2 wrote: the old module path
            data = data.replace(b"numpy._core.multiarray", b"numpy.core.multiarray")
        path = write_zip(tmp_path / f"p{protocol}.npz",
                         {"train.npy": data, "train_word.npy": npy_member(words)})
        d = load(str(path), size=SIZE)
        assert len(d) == 3 and d.labels.tolist() == ["cat", "dog", "fish"]


DATA = data_root()


@pytest.mark.skipif(not DATA.is_dir(), reason=f"shared data not found at {DATA}")
def test_real_npz_files_unpickle_exactly_as_numpy_does():
    for path in sorted(DATA.rglob("*.npz")):
        names = npyfile.npz_names(path)
        objects_only = [n for n in names if n in strokes.STROKE3_SPLITS or n == "strokes"]
        ours = npyfile.read_npz(path, objects_only)
        with np.load(path, allow_pickle=True, encoding="latin1") as theirs:
            for name in objects_only:
                a, b = ours[name], theirs[name]
                assert a.shape == b.shape and a.dtype == b.dtype == object
                assert all(x.dtype == y.dtype and np.array_equal(x, y)
                           for x, y in zip(a, b, strict=True))


def test_npy_files_are_checked_before_they_are_read(tmp_path):
    pickled = tmp_path / "pickled.npy"
    np.save(pickled, objects(np.zeros(784, np.uint8)), allow_pickle=True)
    raises_one_line(r"pickled\.npy: holds pickled Python objects", load, str(pickled))
    zipped = tmp_path / "zipped.npy"
    write_zip(zipped, {"a.npy": b""})  # an .npz by another name
    raises_one_line(r"zipped\.npy: unreadable \.npy: .*magic string", load, str(zipped))
    huge = tmp_path / "huge.npy"
    header = io.BytesIO()
    npy_format.write_array_header_1_0(
        header, {"descr": "|u1", "fortran_order": False, "shape": (10**12, 784)})
    huge.write_bytes(header.getvalue())  # a header claiming 784 TB, and no data
    raises_one_line(r"huge\.npy: an array of [\d,]+ bytes, more than", load, str(huge))
    short = tmp_path / "short.npy"
    header = io.BytesIO()
    npy_format.write_array_header_1_0(
        header, {"descr": "|u1", "fortran_order": False, "shape": (1000, 784)})
    short.write_bytes(header.getvalue() + bytes(784))
    raises_one_line(r"short\.npy: unreadable \.npy: .*but 784 bytes follow", load, str(short))


# --- data: paths stay below the data root --------------------------------------------------------


@pytest.fixture
def data_dir(tmp_path, monkeypatch):
    """A data root with a drawing inside it and another beside it, outside."""
    base = tmp_path / "root"
    (base / "eval").mkdir(parents=True)
    write_ndjson(base / "eval" / "inside.ndjson", [SQUARE])
    write_ndjson(tmp_path / "outside.ndjson", [SQUARE])
    monkeypatch.setenv("DDHRL_DATA", str(base))
    return base


@pytest.mark.parametrize("relative", [
    "../outside.ndjson",
    "eval/../../outside.ndjson",
    "eval/../../root/../outside.ndjson",
    "ABSOLUTE",  # root / "/x" is "/x"
])
def test_data_paths_cannot_leave_the_root(data_dir, relative):
    spec = "data:" + relative.replace("ABSOLUTE", str(data_dir.parent / "outside.ndjson"))
    raises_one_line(r"leaves the data root .*data: paths must stay below it", load, spec)


def test_symbolic_links_out_of_the_root_are_refused(data_dir):
    (data_dir / "eval" / "link.ndjson").symlink_to(data_dir.parent / "outside.ndjson")
    raises_one_line("leaves the data root", load, "data:eval/link.ndjson")
    raises_one_line("leaves the data root", load, "data:eval")  # the directory holds the link
    (data_dir / "out").symlink_to(data_dir.parent, target_is_directory=True)
    raises_one_line("leaves the data root", load, "data:out/outside.ndjson")
    (data_dir / "loop").symlink_to(data_dir / "loop")
    raises_one_line("data:loop: cannot resolve", load, "data:loop")


def test_paths_below_the_root_still_load(data_dir):
    assert len(load("data:eval/inside.ndjson")) == 1
    assert len(load("data:eval/../eval/inside.ndjson")) == 1
    (data_dir / "alias.ndjson").symlink_to(data_dir / "eval" / "inside.ndjson")
    assert len(load("data:alias.ndjson")) == 1
    assert len(load("data:eval")) == 1


# --- images --------------------------------------------------------------------------------------

INK = 46
"""A dark grey stroke (of 255): 46 * 257 in 16 bits, which clipping to 8 bits turns white."""


def sketch(mode: str) -> tuple[Image.Image, dict]:
    """A 120 x 80 drawing in ``mode``: a dark grey bar on white paper, or on paper that is black
    but transparent (the modes with alpha, and the ``+t`` variants); and its save options."""
    bar = np.zeros((80, 120), bool)
    bar[30:37, 20:101] = True
    base, transparent = mode.removesuffix("+t"), mode.endswith("+t")
    white = 0 if transparent else 255
    grey = np.where(bar, INK, white).astype(np.uint8)
    opaque = np.where(bar, 255, 0).astype(np.uint8)
    if base == "1":
        image = Image.fromarray(~bar)
    elif base == "I;16":
        image = Image.fromarray(grey.astype(np.uint16) * 257)
    elif base == "P":
        image = Image.fromarray(bar.astype(np.uint8)).convert("P")
        image.putpalette([white] * 3 + [INK] * 3)
    elif base == "LA":
        image = Image.fromarray(np.stack([np.where(bar, INK, 0), opaque], -1).astype(np.uint8))
    elif base == "RGBA":
        image = Image.fromarray(np.stack([np.where(bar, INK, 0)] * 3 + [opaque], -1)
                                .astype(np.uint8))
    else:
        image = Image.fromarray(np.stack([grey] * 3, -1) if base == "RGB" else grey)
    assert image.mode == base
    if not transparent:
        return image, {}
    return image, {"transparency": (0, 0, 0) if base == "RGB" else 0}


MODES = ["1", "L", "L+t", "LA", "I;16", "I;16+t", "P", "P+t", "RGB", "RGB+t", "RGBA"]


@pytest.mark.parametrize("mode", MODES)
def test_every_image_mode_reads_the_ink_in_the_same_place(tmp_path, mode):
    image, options = sketch(mode)
    image.save(tmp_path / "sketch.png", **options)
    sketch("1")[0].save(tmp_path / "reference.png")  # black on white: ink 1
    ours, reference = (load(str(tmp_path / name), size=SIZE).images[0]
                       for name in ("sketch.png", "reference.png"))
    darkness = 1.0 if mode == "1" else 1 - INK / 255  # a bilevel image has no grey ink
    np.testing.assert_allclose(ours, darkness * reference, atol=0.01)
    assert ours.max() > 0.5  # not blank paper (16-bit grey used to clip to white)


def png_claiming(width: int, height: int) -> bytes:
    """A tiny PNG whose header claims ``width x height`` grey pixels (its data holds a row)."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        crc = struct.pack(">I", zlib.crc32(kind + data))
        return struct.pack(">I", len(data)) + kind + data + crc

    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    row = zlib.compress(b"\0" * (width + 1))
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", row) + chunk(b"IEND", b"")


@pytest.mark.parametrize("width, height", [(30000, 30000), (10000, 10000), (9000, 8000)])
def test_decompression_bombs_are_refused_in_one_line(tmp_path, width, height):
    """Above Pillow's error limit, between its warning and error limits, and above ours."""
    path = tmp_path / "bomb.png"
    path.write_bytes(png_claiming(width, height))
    raises_one_line(r"bomb\.png: (refusing a decompression bomb|a \d+ x \d+ image has more "
                    r"than the [\d,]+ pixels this loader decodes)", load, str(path))


def test_a_long_thin_image_is_resized_before_it_is_padded(tmp_path):
    image = Image.new("L", (20000, 10), 255)
    ImageDraw.Draw(image).rectangle((500, 3, 19500, 6), fill=0)
    path = tmp_path / "thin.png"
    image.save(path)
    tracemalloc.start()
    try:
        d = load(str(path), size=SIZE)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 32 * 2**20  # padding to 20000 x 20000 first would take gigabytes
    middle = (SIZE - 1) // 2  # the 10 rows shrink to one, centred
    assert d.images[0][middle, 3:-3].min() > 0.2
    assert np.delete(d.images[0], middle, axis=0).max() == 0.0


# --- coordinates too large to fit ----------------------------------------------------------------


@pytest.mark.parametrize("stroke", [
    [[1e308, -1e308], [0, 1]],  # simplified: the extent overflows
    [[1e308, -1e308], [0, 1], [0, 1]],  # raw: Google's normalisation overflows
    [[10**400, 0], [0, 1]],  # an integer past the float range
    [[1e13, 0], [0, 1]],  # finite, but beyond any drawing's units
])
def test_huge_ndjson_coordinates_are_refused(tmp_path, stroke):
    path = write_ndjson(tmp_path / "huge.ndjson", [[stroke]])
    raises_one_line(r"huge\.ndjson:1: stroke 0 has coordinates beyond 1e12 in magnitude",
                    load, str(path))


def test_huge_stroke3_coordinates_are_refused(tmp_path):
    rows = np.array([[1e308, 0, 0], [-1e308, 0, 0], [-1e308, 0, 1]])  # sums finite, extent not
    np.savez(tmp_path / "huge.npz", train=objects(ROWS, rows))
    raises_one_line(r"huge\.npz:train: drawing 1's coordinates overflow", load,
                    str(tmp_path / "huge.npz"))


def test_fitting_neither_overflows_nor_collapses():
    with pytest.raises(DataError, match="overflows the float range"):
        raster.fit_to_canvas([np.array([[-1e308, 0.0], [1e308, 0.0]])], SIZE)
    tiny = [np.array([[0.0, 0.0], [1e-310, 1e-310]])]  # a subnormal extent: 38 / extent is inf
    (fitted,) = raster.fit_to_canvas(tiny, SIZE)
    np.testing.assert_allclose(fitted, [[2, 2], [40, 40]])
    (simplified,) = strokes.simplify_like_google(tiny)
    assert simplified.tolist() == [[0, 0], [255, 255]]


# --- malformed structure ------------------------------------------------------------------------


def test_deeply_nested_or_unparseable_json_is_one_line(tmp_path):
    path = tmp_path / "deep.ndjson"
    path.write_text("[" * 100_000 + "]" * 100_000 + "\n")
    raises_one_line(r"deep\.ndjson:1: malformed ndjson line: nested too deeply", load, str(path))
    path.write_text('{"drawing": [[[%s], [1]]]}\n' % ("9" * 5000))
    raises_one_line(r"deep\.ndjson:1: malformed ndjson line: .*digits", load, str(path))


def test_a_garbage_npz_member_is_one_line(tmp_path):
    path = write_zip(tmp_path / "junk.npz", {"train.npy": b"garbage, not a .npy"})
    raises_one_line(r"junk\.npz: member train\.npy: unreadable \.npy: .*magic string",
                    load, str(path))
    buffer = io.BytesIO()
    np.save(buffer, objects(ROWS), allow_pickle=True)
    path = write_zip(tmp_path / "cut.npz", {"train.npy": buffer.getvalue()[:-9]})
    raises_one_line(r"cut\.npz: member train\.npy: unreadable \.npy", load, str(path))
    path = write_zip(tmp_path / "extra.npz", {"train.npy": buffer.getvalue(), "notes.txt": b"x"})
    assert len(load(str(path))) == 1  # members that are not arrays are not read


def test_hershey_style_labels_of_any_plain_dtype(tmp_path):
    path = tmp_path / "fonts.npz"
    np.savez(path, strokes=objects(ROWS, ROWS), fonts=np.array(["serif", "sans"]),
             chars=np.array([65, 2001]))
    assert load(str(path)).labels.tolist() == ["serif:65", "sans:2001"]
    np.savez(path, strokes=objects(ROWS, ROWS), fonts=np.array(["serif"]), chars=np.array([1]))
    raises_one_line(r"fonts\.npz: 'fonts' has shape \(1,\) for 2 drawings", load, str(path))
    np.savez(path, strokes=objects(ROWS), labels=objects({"a": 1}))
    raises_one_line(r"fonts\.npz: 'labels' holds object values, not labels", load, str(path))


@pytest.mark.parametrize("rows, dtype", [
    (np.zeros((2, 3), bool), "bool"),
    (np.array([["a", "b", "c"], ["d", "e", "f"]]), "<U1"),
    (np.zeros((2, 3), complex), "complex128"),
])
def test_stroke3_drawings_of_the_wrong_dtype_say_so(tmp_path, rows, dtype):
    np.savez(tmp_path / "d.npz", train=objects(rows))
    raises_one_line(rf"d\.npz:train: drawing 0 has dtype {dtype}, expected numbers", load,
                    str(tmp_path / "d.npz"))


def test_ragged_stroke3_drawings_are_one_line(tmp_path):
    np.savez(tmp_path / "r.npz", train=objects([[1, 2, 3], [1, 2]]))
    raises_one_line(r"r\.npz:train: drawing 0 is not an \(n, 3\) array", load,
                    str(tmp_path / "r.npz"))


# --- the quickdraw cache -------------------------------------------------------------------------


@pytest.fixture
def no_network(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError("no download may start when the cache cannot be written")

    monkeypatch.setattr(urllib.request, "urlopen", refuse)


def test_a_home_that_is_not_a_folder_is_one_line(tmp_path, monkeypatch, no_network):
    home = tmp_path / "home"
    home.write_text("a file, not a folder")
    monkeypatch.delenv("DDHRL_CACHE", raising=False)
    monkeypatch.setenv("HOME", str(home))
    message = raises_one_line("cannot use the download cache .*set DDHRL_CACHE to a writable",
                              load, "quickdraw:cat")
    assert str(home / ".cache" / "ddhrl" / "quickdraw") in message


def permission_denied(path, *args, **kwargs):
    raise PermissionError(13, "Permission denied", str(path))


def test_a_cache_folder_that_cannot_be_made_is_one_line(tmp_path, monkeypatch, no_network):
    monkeypatch.setenv("DDHRL_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(Path, "mkdir", permission_denied)
    message = raises_one_line("cannot use the download cache .*Permission denied.*DDHRL_CACHE",
                              load, "quickdraw:cat")
    assert str(tmp_path / "cache" / "quickdraw") in message


def test_a_cache_folder_that_cannot_be_written_is_one_line(tmp_path, monkeypatch, no_network):
    monkeypatch.setenv("DDHRL_CACHE", str(tmp_path / "cache"))
    (tmp_path / "cache" / "quickdraw").mkdir(parents=True)
    monkeypatch.setattr(quickdraw, "open", permission_denied, raising=False)  # as root, chmod
    raises_one_line("cannot use the download cache .*Permission denied.*DDHRL_CACHE",  # won't
                    load, "quickdraw:cat")
