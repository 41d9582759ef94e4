"""Every file under the data root's quickdraw/ and eval/ loads with its README counts.

Counts are checked on all drawings of every file (``available + dropped`` counts every parsed
drawing); only an evenly spaced subset of at most ``SUBSET`` per file is rasterised, to stay
fast on a shared 2-core CPU (rasterising all ~90k drawings takes minutes there).
"""

from __future__ import annotations

import numpy as np
import pytest

from ddhrl.data import load, strokes
from ddhrl.data import root as data_root

DATA = data_root()
pytestmark = pytest.mark.skipif(not DATA.is_dir(), reason=f"shared data not found at {DATA}")

SIZE = 42
SUBSET = 128
SIMPLIFIED = (
    *("apple", "bicycle", "cat", "circle", "dog", "fish", "flower", "hot air balloon", "house"),
    *("smiley face", "square", "star", "sun", "tree", "triangle"),
)
# (spec under DATA, drawings in the README, label kind: "stem" = file name, "any", or None)
EXPECTED = [
    ("quickdraw/quickdraw_345cat_stroke3.npz", 9295, "any"),
    ("quickdraw/quickdraw_345cat_stroke3.npz:valid", 522, "any"),
    ("quickdraw/quickdraw_345cat_stroke3.npz:test", 500, "any"),
    *[(f"quickdraw/simplified/{c}.ndjson", 25, "stem") for c in SIMPLIFIED],
    # The README says raw cat 24, house 36, star 31: those are newline counts, and each raw file's
    # last record has no trailing newline. The files hold one record more each.
    ("quickdraw/raw/cat.ndjson", 25, "stem"),
    ("quickdraw/raw/house.ndjson", 37, "stem"),
    ("quickdraw/raw/star.ndjson", 32, "stem"),
    *[(f"quickdraw/bitmap/{c}.npy", 1000, "stem") for c in ("apple", "cat", "fish")],
    ("eval/unipen_digits.npz", 15950, "any"),
    ("eval/unipen_uppercase.npz", 28064, "any"),
    ("eval/omniglot_stroke3.npz", 30000, None),
    ("eval/omniglot_stroke3.npz:valid", 1000, None),
    ("eval/omniglot_stroke3.npz:test", 1000, None),
    ("eval/hershey_stroke3.npz", 2219, "any"),
]


def test_every_shared_file_is_listed():
    listed = {spec.split(":")[0] for spec, _, _ in EXPECTED}
    present = {
        str(p.relative_to(DATA))
        for folder in ("quickdraw", "eval")
        for p in (DATA / folder).rglob("*")
        if p.is_file()
    }
    assert present == listed


@pytest.mark.parametrize("spec, count, label_kind", EXPECTED, ids=[e[0] for e in EXPECTED])
def test_shared_file_loads_with_readme_count(spec, count, label_kind):
    path = DATA / spec.split(":")[0]
    if not path.is_file():
        pytest.skip(f"{path} not present")
    d = load(str(DATA / spec), size=SIZE, limit=SUBSET)
    assert d.available + d.dropped == count
    assert len(d) == min(SUBSET, d.available)
    assert d.images.shape == (len(d), SIZE, SIZE) and d.images.dtype == np.float32
    assert d.images.min() >= 0.0 and d.images.max() <= 1.0
    assert (d.images.reshape(len(d), -1).max(axis=1) > 0.5).all()  # every target has ink
    if label_kind is None:
        assert d.labels is None
    else:
        assert d.labels is not None and d.labels.shape == (len(d),)
    if label_kind == "stem":
        assert set(d.labels) == {path.stem}


@pytest.mark.parametrize(
    "name, classes",
    [("unipen_digits.npz", "0123456789"), ("unipen_uppercase.npz", "ABCDEFGHIJKLMNOPQRSTUVWXYZ")],
)
def test_unipen_labels(name, classes):
    path = DATA / "eval" / name
    if not path.is_file():
        pytest.skip(f"{path} not present")
    _, labels = strokes.read_stroke3_npz(path, None)
    assert set(labels) == set(classes)


def test_hershey_labels_name_font_and_character():
    path = DATA / "eval" / "hershey_stroke3.npz"
    if not path.is_file():
        pytest.skip(f"{path} not present")
    _, labels = strokes.read_stroke3_npz(path, None)
    assert len(set(labels)) == 2219 and "futural:A" in labels
    assert sum(label.startswith("markers:") for label in labels) == 32


def test_shared_directories_load_as_one_set():
    folder = DATA / "quickdraw" / "simplified"
    if not folder.is_dir():
        pytest.skip(f"{folder} not present")
    d = load(str(folder))
    assert d.available + d.dropped == 15 * 25
    assert set(d.labels) == set(SIMPLIFIED)
