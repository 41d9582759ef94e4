"""An image of any size and colour as a target (ddhrl.data.preprocess), and its
options on ddhrl.eval and ddhrl.export."""

import json

import numpy as np
import pytest
from PIL import Image

from ddhrl import data
from ddhrl.data import DataError, images, preprocess

SIZE = 84


def synthetic_photo(path, h=300, w=400):
    """A colour photo: a left-to-right grey gradient, and a dark square in its middle."""
    grey = np.tile(np.linspace(0.3, 0.9, w), (h, 1))
    grey[100:200, 150:250] = 0.05
    rgb = np.stack([grey, 0.9 * grey, 0.8 * grey], -1)
    Image.fromarray((rgb * 255).astype(np.uint8)).save(path, quality=95)
    return path


def test_a_photo_gives_an_edge_map_with_the_square_outline(tmp_path):
    photo = synthetic_photo(tmp_path / "photo.jpg")
    canvas = preprocess.prepare(photo, SIZE, preprocess.Preprocess(edges=True, contrast=2)).canvas
    assert canvas.shape == (SIZE, SIZE) and canvas.dtype == np.float32
    # The 400 x 300 photo fits 84 x 63, centred: the square spans x 31..52, y 31..52.
    scale, top = SIZE / 400, (SIZE - round(300 * SIZE / 400)) // 2
    x0, x1 = 150 * scale, 250 * scale
    y0, y1 = top + 100 * scale, top + 200 * scale
    ink = canvas >= 0.5
    ys, xs = np.nonzero(ink)
    assert ink.sum() > 40
    # every edge pixel lies on the square's outline, within 2 px; none on the gradient
    on_outline = ((np.minimum(np.abs(xs - x0), np.abs(xs - x1)) <= 2) & (ys >= y0 - 2)
                  & (ys <= y1 + 2)) | ((np.minimum(np.abs(ys - y0), np.abs(ys - y1)) <= 2)
                                       & (xs >= x0 - 2) & (xs <= x1 + 2))
    assert on_outline.all()
    # all four sides are drawn, and the square's inside is blank
    for side in (ink[round(y0) + 3:round(y1) - 3, round(x0) - 2:round(x0) + 2],
                 ink[round(y0) + 3:round(y1) - 3, round(x1) - 2:round(x1) + 2],
                 ink[round(y0) - 2:round(y0) + 2, round(x0) + 3:round(x1) - 3],
                 ink[round(y1) - 2:round(y1) + 2, round(x0) + 3:round(x1) - 3]):
        assert side.any(axis=side.shape.index(min(side.shape))).mean() > 0.9
    assert canvas[round(y0) + 4:round(y1) - 4, round(x0) + 4:round(x1) - 4].max() < 0.1


def test_without_edges_a_photo_is_its_dark_areas_and_defaults_load_as_data_does(tmp_path):
    photo = synthetic_photo(tmp_path / "photo.png")
    plain = preprocess.prepare(photo, SIZE).canvas
    np.testing.assert_array_equal(plain, data.load(str(photo), size=SIZE).images[0])
    np.testing.assert_array_equal(plain, images.read_image(photo, SIZE))
    assert plain[42, 42] > 0.9  # the dark square is ink, inverted on the light paper
    assert preprocess.prepare(photo, SIZE, preprocess.Preprocess(invert="no")).canvas[42, 42] < 0.1


def test_contrast_stretches_a_faint_drawing():
    grey = np.full((50, 50), 0.6, np.float32)
    grey[20:30, :] = 0.5
    stretched = preprocess.stretch(grey, 2.0)
    assert stretched.min() == 0.0 and stretched.max() == 1.0
    assert preprocess.stretch(np.full((8, 8), 0.3, np.float32), 2.0).max() == pytest.approx(0.3)


@pytest.mark.parametrize("bad", [dict(contrast=50), dict(contrast=-1), dict(sigma=-1),
                                 dict(low=0.5, high=0.2), dict(invert="maybe")])
def test_bad_parameters_are_refused(bad):
    with pytest.raises(ValueError):
        preprocess.Preprocess(**bad).check()


def test_the_stages_are_written(tmp_path):
    photo = synthetic_photo(tmp_path / "photo.jpg")
    prepared = preprocess.prepare(photo, SIZE, preprocess.Preprocess(edges=True, contrast=2))
    paths = preprocess.save_stages(prepared, tmp_path / "stages")
    assert [p.name for p in paths] == ["01_grey.png", "02_contrast.png", "03_edges.png",
                                       "04_canvas.png"]
    for path in paths:
        with Image.open(path) as image:
            assert image.mode == "L" and max(image.size) >= preprocess.MIN_PICTURE_SIDE
    names = [n for n, _ in preprocess.prepare(photo, SIZE).stages]
    assert names == ["grey", "ink", "canvas"]


def test_a_text_file_is_refused_in_one_line(tmp_path):
    notes = tmp_path / "notes.png"
    notes.write_text("not an image\n")
    with pytest.raises(DataError, match="notes.png: unreadable image: not a PNG or JPEG"):
        preprocess.prepare(notes, SIZE)


def test_eval_tiles_prepares_an_image_and_writes_its_stages(tmp_path, capsys):
    from ddhrl.cli import eval as evaluation

    photo = synthetic_photo(tmp_path / "photo.jpg")
    out = tmp_path / "out"
    assert evaluation.main(["--ckpt", "pretrained", "--targets", str(photo), "--tiles", "2",
                            "--edges", "--contrast", "2", "--out", str(out)]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["n_targets"] == 1 and metrics["preprocess"]["edges"] is True
    assert sorted(p.name for p in (out / "stages").iterdir()) == [
        "01_grey.png", "02_contrast.png", "03_edges.png", "04_canvas.png"]
    with Image.open(out / "stages" / "04_canvas.png") as canvas:
        assert canvas.size[0] >= 2 * 42  # the canvas at 42 K px, K = 2

    notes = tmp_path / "notes.txt"
    notes.write_text("hello\n")
    for extra in (["--edges"], []):
        capsys.readouterr()
        code = evaluation.main(["--ckpt", "pretrained", "--targets", str(notes), "--tiles", "2",
                                *extra, "--out", str(tmp_path / "refused")])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and "notes.txt" in err[0], err
    code = evaluation.main(["--ckpt", "pretrained", "--targets", "builtin:test", "--tiles", "2",
                            "--contrast", "2", "--out", str(tmp_path / "refused")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--contrast" in err[0]
    assert not (tmp_path / "refused").exists()


def test_export_refuses_a_text_file_as_an_image_in_one_line(tmp_path, capsys):
    from ddhrl.cli import export

    notes = tmp_path / "notes.txt"
    notes.write_text("hello\n")
    code = export.main(["--ckpt", "pretrained", "--targets", str(notes), "--edges",
                        "--format", "svg", "--out", str(tmp_path / "n.svg")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "not a PNG or JPEG" in err[0], err
    assert not (tmp_path / "n.svg").exists() and not (tmp_path / "n_stages").exists()
    assert export.stages_folder(tmp_path / "photo.svg") == tmp_path / "photo_stages"
