"""The studio's request handling, through Starlette's test client: an image in, a sketch and
its files out; everything else refused with one line, and the server serving on after it.
The queue's rules are tested on their own with stand-in work (no JAX)."""

from __future__ import annotations

import io
import socket
import threading
import time

import numpy as np
import pytest
from PIL import Image, ImageDraw
from plot_files import svg_page_and_lines

pytest.importorskip("starlette", reason="the studio's extra is not installed")
from starlette.testclient import TestClient  # noqa: E402

from ddhrl.deploy import trajectory  # noqa: E402
from ddhrl.studio import __main__ as studio_main  # noqa: E402
from ddhrl.studio import app as studio_app  # noqa: E402
from ddhrl.studio import engine  # noqa: E402
from ddhrl.studio.jobs import Jobs, QueueFull, describe  # noqa: E402

STROKES = 8
BASE = "http://127.0.0.1"
pytestmark = pytest.mark.xdist_group("studio")  # one worker compiles the studio's pair


def png(side: int = 336, ink: bool = True) -> bytes:
    """A square drawn as on the page's pad: black on white."""
    image = Image.new("L", (side, side), 255)
    if ink:
        ImageDraw.Draw(image).rectangle([side // 4, side // 4, 3 * side // 4, 3 * side // 4],
                                        outline=0, width=max(1, side // 28))
    out = io.BytesIO()
    image.save(out, format="PNG")
    return out.getvalue()


def post(client, body: bytes, **query):
    return client.post("/api/sketch", params=query, content=body,
                       headers={"Content-Type": "application/octet-stream"})


def finished(client, job_id: str, timeout: float = 300.0) -> dict:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        status = client.get(f"/api/jobs/{job_id}").json()
        if status["state"] in ("done", "failed"):
            return status
        time.sleep(0.05)
    raise AssertionError(f"sketch {job_id} not finished in {timeout} s")


# ---- the queue, with stand-in work ---------------------------------------------------------

class Gate:
    """Stand-in sketches that wait until released; ``"fail"`` raises."""

    def __init__(self):
        self.open = threading.Event()
        self.done: list = []

    def sketch(self, request):
        self.open.wait(10)
        if request == "fail":
            raise RuntimeError("boom")
        self.done.append(request)
        return request

    def render(self, sketch):
        raise OSError("no GL here")


def test_the_queue_runs_one_at_a_time_in_order_and_refuses_past_its_limits():
    gate = Gate()
    jobs = Jobs(gate.sketch, gate.render, per_session=2, total=3, kept=8, log=lambda _: None)
    jobs.start()
    try:
        first, second = jobs.submit("a", "a1"), jobs.submit("a", "a2")
        with pytest.raises(QueueFull, match="this page has 2 sketches waiting or running"):
            jobs.submit("a", "a3")
        third = jobs.submit("b", "b1")
        with pytest.raises(QueueFull, match="the server has 3 sketches waiting"):
            jobs.submit("c", "c1")
        assert [jobs.ahead(j) for j in (first, second, third)] in ([0, 1, 2], [0, 2, 3])
        assert jobs.find("b", first.id) is None and jobs.find("a", first.id) is first
        gate.open.set()
        deadline = time.monotonic() + 10
        while third.state != "done" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert gate.done == ["a1", "a2", "b1"]
        assert jobs.submit("c", "c1").state in ("queued", "running", "done")
    finally:
        gate.open.set()
        jobs.stop()


def test_a_failing_sketch_or_video_is_that_jobs_alone():
    gate = Gate()
    gate.open.set()
    lines = []
    jobs = Jobs(gate.sketch, gate.render, per_session=4, total=4, kept=1, log=lines.append)
    jobs.start()
    try:
        failing, fine = jobs.submit("a", "fail"), jobs.submit("a", "ok", want_video=True)
        deadline = time.monotonic() + 10
        while fine.video not in ("done", "failed") and time.monotonic() < deadline:
            time.sleep(0.01)
        assert failing.state == "failed"
        assert failing.error.startswith("internal error (RuntimeError: boom)")
        assert fine.state == "done" and fine.sketch == "ok"
        assert fine.video == "failed" and fine.video_error == "no GL here"
        assert any("Traceback" in line for line in lines)  # a bug is logged whole
        jobs.submit("a", "ok")  # only ``kept`` finished jobs stay: the oldest goes
        assert jobs.find("a", failing.id) is None
    finally:
        jobs.stop()
    assert describe(ValueError("bad pair")) == "bad pair"


# ---- the app, with the shipped pairs -------------------------------------------------------

@pytest.fixture(scope="module")
def studio():
    return engine.Studio(engine.shipped_pairs(), strokes=STROKES, log=lambda _: None)


@pytest.fixture(scope="module")
def client(studio):
    with TestClient(studio_app.create_app(studio, log=lambda _: None), base_url=BASE) as client:
        yield client


@pytest.fixture(scope="module")
def sketched(client):
    reply = post(client, png(), pair="pretrained", condition="sim", sync="1", refine="0")
    assert reply.status_code == 202, reply.text
    return finished(client, reply.json()["id"])


def test_a_png_comes_back_sketched_with_its_files(client, sketched):
    assert sketched["state"] == "done" and sketched["compiled"], sketched
    result, base = sketched["result"], f"/api/jobs/{sketched['id']}"
    frames = Image.open(io.BytesIO(client.get(result["frames"]).content))
    assert frames.format == "GIF" and frames.n_frames == STROKES
    labels = [label for label, _ in result["metrics"]]
    assert "rel-L2, real canvas" in labels and result["refused"] == []
    svg = client.get(f"{base}/files/svg")
    assert svg.headers["content-disposition"] == 'attachment; filename="sketch.svg"'
    assert svg_page_and_lines(svg.text)[1]  # the sketch's lines
    assert "servoj(" in client.get(f"{base}/files/urscript").text
    assert len(client.get(f"{base}/files/trajectory").json()["strokes"]) == STROKES
    metrics = client.get(f"{base}/files/metrics").json()
    assert metrics["strokes"] == STROKES and metrics["sim"] == "mujoco"
    gcode = client.get(f"{base}/files/gcode").text
    assert any(line.startswith(("G0", "G1")) for line in gcode.splitlines()), gcode[:200]
    assert client.get(f"{base}/files/hpgl").status_code == 404
    assert client.get(f"{base}/video.gif").status_code == 409  # none was asked for


@pytest.mark.parametrize("body, query, status, message", [
    (b"just some notes\n", {}, 400, "the upload: unreadable image: not a PNG or JPEG image"),
    (png(ink=False), {}, 400, "the drawing is empty"),
    (png(), {"pair": "../../etc"}, 400, "pair must be one of pretrained, "),
    (png(), {"pair": "runs/mine"}, 400, "pair must be one of"),
    (png(), {"condition": "lava"}, 400, "condition must be one of sim, "),
    (png(), {"refine": "7"}, 400, "refine must be one of 0, 100, 300"),
    (png(), {"sync": "yes"}, 400, "sync must be one of 1, 0"),
])
def test_bad_requests_are_refused_in_one_line(client, body, query, status, message):
    reply = post(client, body, **query)
    assert reply.status_code == status and reply.json()["error"].startswith(message), reply.text


def test_oversize_uploads_and_other_sites_are_refused_and_the_server_goes_on(studio, client):
    limits = studio_app.Limits(upload_bytes=2000, upload_pixels=200 * 200)
    with TestClient(studio_app.create_app(studio, limits, log=lambda _: None),
                    base_url=BASE) as small:
        reply = post(small, png(side=1024) + b"\0" * 4000)
        assert reply.status_code == 413 and "larger than the" in reply.json()["error"]
        reply = post(small, png(side=400))
        assert reply.status_code == 400
        assert "a 400 x 400 image has more than the 40,000 pixels" in reply.json()["error"]
    reply = client.post("/api/sketch", content=png(), headers={"Content-Type": "text/plain"})
    assert reply.status_code == 415
    reply = client.post("/api/sketch", content=png(), headers={
        "Content-Type": "image/png", "Origin": "http://evil.example"})
    assert reply.status_code == 403
    assert client.get("/api/options", headers={"Host": "evil.example"}).status_code == 400
    assert client.get("/static/../app.py").status_code == 404
    assert client.get("/api/jobs/nonesuch").status_code == 404
    reply = post(client, png())
    assert reply.status_code == 202 and finished(client, reply.json()["id"])["state"] == "done"


def test_a_sketch_is_found_only_by_the_page_that_asked_for_it(studio, client, sketched):
    with TestClient(studio_app.create_app(studio, log=lambda _: None), base_url=BASE) as other:
        assert other.get(f"/api/jobs/{sketched['id']}").status_code == 404
    assert client.get(f"/api/jobs/{sketched['id']}").status_code == 200


class Failing:
    """The studio, but its first sketch raises (a bug the server must outlive)."""

    def __init__(self, studio):
        self.studio, self.pairs, self.size = studio, studio.pairs, studio.size
        self.video, self.compiled, self.arm = studio.video, studio.compiled, studio.arm
        self.failed = False

    def sketch(self, request):
        if not self.failed:
            self.failed = True
            raise RuntimeError("boom")
        return self.studio.sketch(request)


def test_a_failing_sketch_says_why_and_the_next_one_is_drawn(studio):
    with TestClient(studio_app.create_app(Failing(studio), log=lambda _: None),
                    base_url=BASE) as client:
        first, second = post(client, png()).json(), post(client, png()).json()
        failed = finished(client, first["id"])
        assert failed["state"] == "failed" and "RuntimeError: boom" in failed["error"]
        assert finished(client, second["id"])["state"] == "done"


def test_an_unsafe_export_is_refused_with_the_exports_message(client, monkeypatch):
    breach = trajectory.Violation(3, "joint speed", "shoulder_pan", 4.0, np.pi)
    monkeypatch.setattr(engine.trajectory, "violations", lambda *a, **k: [breach])
    done = finished(client, post(client, png()).json()["id"])
    assert done["state"] == "done" and done["result"]["refused"] == [str(breach)]
    assert done["result"]["files"] == []
    reply = client.get(f"/api/jobs/{done['id']}/files/urscript")
    assert reply.status_code == 409
    assert reply.json()["error"] == ("unsafe, nothing written: stroke 3: joint speed of "
                                     "shoulder_pan 4 exceeds the limit 3.142")
    assert client.get(f"/api/jobs/{done['id']}/files/metrics").status_code == 200


@pytest.mark.slow
def test_a_refined_sketch_compiles_on_first_use_and_says_so(client):
    reply = post(client, png(), refine="100", condition="ballpoint_a4")
    assert reply.status_code == 202 and not reply.json()["compiled"]
    done = finished(client, reply.json()["id"], timeout=600)
    assert done["state"] == "done" and done["compiled"], done
    metrics = client.get(f"/api/jobs/{done['id']}/files/metrics").json()
    assert metrics["refine_steps"] == 100 and 0 < metrics["refine_landing"] < 1
    assert metrics["condition"] == "ballpoint_a4"


def test_the_page_and_its_choices_are_served(client):
    page = client.get("/")
    assert page.status_code == 200 and 'id="pad"' in page.text
    assert 'id="arm"' in page.text and "UR5e" not in page.text  # the pair's arm, not one named
    assert "script-src 'self'" in page.headers["content-security-policy"]
    assert studio_app.COOKIE in page.cookies or studio_app.COOKIE in client.cookies
    assert client.get("/static/studio.js").headers["content-type"].startswith("text/javascript")
    options = client.get("/api/options").json()
    assert options["pairs"][0] == "pretrained" and set(options["pairs"]) >= {"paper", "scratch"}
    assert options["arms"]["pretrained"] == "UR5e" and set(options["arms"]) == set(options["pairs"])
    assert "ballpoint_a4" in options["conditions"] and options["refine_steps"] == [0, 100, 300]


def test_start_up_refuses_a_taken_port_and_a_pair_not_shipped(capsys):
    assert studio_main.is_loopback("127.0.0.1") and studio_main.is_loopback("localhost")
    assert not studio_main.is_loopback("0.0.0.0") and not studio_main.is_loopback("example.org")
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert studio_main.main(["--port", str(port)]) == 2
        assert f"cannot listen on 127.0.0.1:{port}" in capsys.readouterr().err
    assert studio_main.main(["--port", str(port), "--pair", "nope"]) == 2  # free again now
    assert "--pair must be one of pretrained, " in capsys.readouterr().err
