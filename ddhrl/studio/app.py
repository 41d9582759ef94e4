"""The studio's web layer: a Starlette app serving one page and a small JSON API.

=======  ====================================  =================================================
GET      ``/``                                 the page (``static/index.html``)
GET      ``/static/{name}``                    its script and style sheet (a fixed set)
GET      ``/api/options``                      the choices a request may make, each pair's
                                               arm, and the limits
POST     ``/api/sketch?pair&condition&sync&    the body is the image's bytes (PNG or JPEG);
         refine&video``                        202 with the job, or 4xx with ``{"error": ...}``
GET      ``/api/jobs/{id}``                    its state, place in the queue, result or error
GET      ``/api/jobs/{id}/frames.gif``         target | imaginary | real, stroke by stroke
GET      ``/api/jobs/{id}/video.gif``          the arm drawing it
GET      ``/api/jobs/{id}/files/{format}``     a download (``engine.EXPORTS``, ``metrics``);
                                               409 with the export's refusal
=======  ====================================  =================================================

Safety: a request's choices are looked up in fixed lists (the pairs found at start-up, the
drawing conditions, ``Limits.refine_steps``), so nothing it sends names a file or reaches a
shell; its body is read up to ``Limits.upload_bytes`` and decoded as ``ddhrl.data`` decodes
an image, under ``Limits.upload_pixels``. A browser session is a random cookie; a job is
found only within the session that asked for it. The ``Host`` header must name this machine
unless the server was opened to others, and a POST from another site's page is refused.
Every failure is one line in ``{"error": ...}``, which the page shows; the server goes on.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import json
import re
import secrets
from collections.abc import Callable, Mapping
from importlib import resources
from typing import Any
from urllib.parse import urlsplit

from starlette.applications import Starlette
from starlette.concurrency import run_in_threadpool
from starlette.middleware import Middleware
from starlette.middleware.base import BaseHTTPMiddleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.requests import Request
from starlette.responses import JSONResponse, Response
from starlette.routing import Route

from ddhrl.data import DataError
from ddhrl.stroker import conditions
from ddhrl.studio import engine
from ddhrl.studio.jobs import Job, Jobs, QueueFull

COOKIE = "ddhrl_studio"
SESSION = re.compile(r"[A-Za-z0-9_-]{16,64}")
UPLOAD_TYPES = ("application/octet-stream", "image/png", "image/jpeg")
"""Content types a sketch's body may have. None of them can a page of another site send
without the browser asking this server first (which it does not answer)."""
LOCAL_HOSTS = ("127.0.0.1", "localhost")
STATIC = {"index.html": "text/html; charset=utf-8", "studio.js": "text/javascript",
          "studio.css": "text/css"}
PAGE_POLICY = ("default-src 'self'; img-src 'self' blob: data:; style-src 'self'; "
               "script-src 'self'; frame-ancestors 'none'")


@dataclasses.dataclass(frozen=True)
class Limits:
    """What the server accepts and holds; a request past a limit is refused with a message."""

    upload_bytes: int = 8 * 2**20
    """Largest image body read; a larger one is refused before it is all read."""
    upload_pixels: int = 4096 * 4096
    """Largest image decoded (width x height from its header, before decoding)."""
    per_session: int = 3
    """Sketches a browser session may have waiting or running."""
    total: int = 24
    """Sketches the server holds waiting or running."""
    kept: int = 48
    """Finished sketches kept for their pages (the oldest forgotten first)."""
    refine_steps: tuple[int, ...] = (0, 100, 300)
    """The refinements a request may ask for (each compiles on its first use)."""

    def __post_init__(self):
        if min(self.upload_bytes, self.upload_pixels, self.per_session, self.total,
               self.kept) < 1:
            raise ValueError(f"Limits: every limit must be >= 1, got {self}")
        if not self.refine_steps or min(self.refine_steps) < 0:
            raise ValueError(f"Limits.refine_steps must be steps >= 0, got {self.refine_steps}")


class Refused(Exception):
    """A request refused: its HTTP status and the line the page shows."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status


def choice(query: Mapping[str, str], name: str, allowed: tuple[str, ...], default: str) -> str:
    """``query[name]`` (default ``default``) if it is one of ``allowed``, else ``Refused``."""
    value = query.get(name, default)
    if value not in allowed:
        raise Refused(400, f"{name} must be one of {', '.join(allowed)}; got {value[:40]!r}")
    return value


def parse_sketch_query(query: Mapping[str, str], pairs: tuple[str, ...],
                       refine_steps: tuple[int, ...]) -> dict[str, Any]:
    """A sketch request's choices, each checked against its fixed list."""
    flags = ("1", "0")
    return {
        "pair": choice(query, "pair", pairs, pairs[0]),
        "condition": choice(query, "condition", tuple(conditions.CONDITIONS), "sim"),
        "sync": choice(query, "sync", flags, "1") == "1",
        "refine": int(choice(query, "refine", tuple(map(str, refine_steps)),
                             str(refine_steps[0]))),
        "video": choice(query, "video", flags, "0") == "1",
    }


async def read_capped(request: Request, limit: int) -> bytes:
    """The body, refused (413) as soon as it is known to pass ``limit`` bytes."""
    too_large = Refused(413, f"the upload is larger than the {limit / 2**20:g} MiB the studio "
                             "takes; send a smaller image")
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > limit:
        raise too_large
    body = bytearray()
    async for chunk in request.stream():
        body += chunk
        if len(body) > limit:
            raise too_large
    return bytes(body)


def refuse_other_sites(request: Request) -> None:
    """A request a page of another origin sent (its ``Origin`` names another host) is
    refused: the page's own requests come from this server's origin."""
    origin = request.headers.get("origin")
    if origin is not None and urlsplit(origin).netloc != request.headers.get("host"):
        raise Refused(403, "a sketch may only be asked for from the studio's own page")


def job_status(job: Job, ahead: int, compiled: bool) -> dict[str, Any]:
    """What the page shows of ``job``; ``compiled``: its deployer has sketched before (else
    its first sketch waits for a compile)."""
    base = f"/api/jobs/{job.id}"
    request = job.request
    status = {
        "id": job.id, "state": job.state, "ahead": ahead, "error": job.error,
        "compiled": compiled,
        "request": {"pair": request.pair, "condition": request.condition,
                    "sync": request.sync, "refine": request.refine},
        "video": {"state": job.video, "error": job.video_error,
                  "url": f"{base}/video.gif" if job.video == "done" else None},
    }
    if job.state == "done":
        sketch = job.sketch
        files = [{"format": name, "filename": export.filename,
                  "url": f"{base}/files/{name}"} for name, export in engine.EXPORTS.items()
                 if name in sketch.files]
        status["result"] = {
            "frames": f"{base}/frames.gif", "seconds": sketch.seconds,
            "metrics": engine.shown_metrics(sketch.metrics), "files": files,
            "metrics_file": {"filename": "metrics.json", "url": f"{base}/files/metrics"},
            "refused": list(sketch.refused),
        }
    return status


class Sessions(BaseHTTPMiddleware):
    """A random session cookie on every browser, and headers every answer carries."""

    async def dispatch(self, request: Request, call_next):
        session = request.cookies.get(COOKIE, "")
        fresh = not SESSION.fullmatch(session)
        request.state.session = secrets.token_urlsafe(18) if fresh else session
        response = await call_next(request)
        if fresh:
            response.set_cookie(COOKIE, request.state.session, httponly=True, samesite="strict")
        response.headers["X-Content-Type-Options"] = "nosniff"
        response.headers.setdefault("Cache-Control", "no-store")
        return response


def create_app(studio: engine.Studio, limits: Limits = Limits(), *, video: bool = True,
               open_to_others: bool = False, log: Callable[[str], None] = print) -> Starlette:
    """The app around ``studio``; ``video``: whether a request may ask for the arm's video;
    ``open_to_others``: any ``Host`` header is served (the server listens beyond this
    machine)."""
    jobs = Jobs(studio.sketch, studio.video, per_session=limits.per_session,
                total=limits.total, kept=limits.kept, log=log)
    pairs = tuple(studio.pairs)
    arms = {name: studio.arm(name) for name in pairs}
    static = {name: (resources.files(__package__) / "static" / name).read_bytes()
              for name in STATIC}

    def job_of(request: Request) -> Job:
        job = jobs.find(request.state.session, request.path_params["job"])
        if job is None:
            raise Refused(404, "no such sketch on this page (the server forgets old ones)")
        return job

    def done(request: Request) -> engine.Sketch:
        job = job_of(request)
        if job.state != "done":
            raise Refused(409, f"the sketch is {job.state}, not done")
        return job.sketch

    async def page(request: Request) -> Response:
        return Response(static["index.html"], media_type=STATIC["index.html"],
                        headers={"Content-Security-Policy": PAGE_POLICY})

    async def asset(request: Request) -> Response:
        name = request.path_params["name"]
        if name not in static or name == "index.html":
            raise Refused(404, "no such file")
        return Response(static[name], media_type=STATIC[name])

    async def options(request: Request) -> Response:
        return JSONResponse({
            "pairs": list(pairs), "arms": arms, "conditions": list(conditions.CONDITIONS),
            "refine_steps": list(limits.refine_steps), "video": video,
            "limits": {"upload_bytes": limits.upload_bytes,
                       "upload_pixels": limits.upload_pixels,
                       "per_session": limits.per_session},
        })

    async def sketch(request: Request) -> Response:
        refuse_other_sites(request)
        kind = request.headers.get("content-type", "").split(";")[0].strip().lower()
        if kind not in UPLOAD_TYPES:
            raise Refused(415, f"send the image's bytes as the body ({', '.join(UPLOAD_TYPES)}),"
                               f" not {kind or 'no content type'}")
        chosen = parse_sketch_query(request.query_params, pairs, limits.refine_steps)
        if chosen["video"] and not video:
            raise Refused(400, "this server renders no video (started with --no-video)")
        raw = await read_capped(request, limits.upload_bytes)
        target = await run_in_threadpool(engine.load_target, raw, studio.size,
                                         limits.upload_pixels)
        job = jobs.submit(request.state.session, engine.Request(
            chosen["pair"], chosen["condition"], chosen["sync"], chosen["refine"], target),
            want_video=chosen["video"])
        ahead = jobs.ahead(job)
        log(f"sketch {job.id[:6]} asked for: pair {chosen['pair']}, {chosen['condition']}, "
            f"{'sync' if chosen['sync'] else 'no sync'}, refinement {chosen['refine']}, "
            f"{len(raw):,} bytes; {ahead} ahead")
        return JSONResponse(job_status(job, ahead, studio.compiled(job.request)),
                            status_code=202)

    async def status(request: Request) -> Response:
        job = job_of(request)
        return JSONResponse(job_status(job, jobs.ahead(job), studio.compiled(job.request)))

    async def frames(request: Request) -> Response:
        return Response(done(request).frames, media_type="image/gif")

    async def arm_video(request: Request) -> Response:
        job = job_of(request)
        if job.video != "done":
            raise Refused(409, job.video_error or f"the video is {job.video}")
        return Response(job.video_bytes, media_type="image/gif")

    async def download(request: Request) -> Response:
        sketch, name = done(request), request.path_params["format"]
        if name == "metrics":
            text, filename, media = (json.dumps(engine.finite_metrics(sketch.metrics), indent=2),
                                     "metrics.json", "application/json")
        elif name in engine.EXPORTS:
            if sketch.refused:
                raise Refused(409, "unsafe, nothing written: " + "; ".join(sketch.refused[:3]))
            if name not in sketch.files:
                raise Refused(404, f"the arm runs no {name} program; the formats: "
                                   f"{', '.join(sketch.files)}, metrics")
            export = engine.EXPORTS[name]
            text, filename, media = sketch.files[name], export.filename, export.media_type
        else:
            raise Refused(404, f"no format {name[:40]!r}; the formats: "
                               f"{', '.join(engine.EXPORTS)}, metrics")
        return Response(text, media_type=media,
                        headers={"Content-Disposition": f'attachment; filename="{filename}"'})

    def answer(status_code: int, request: Request, error: Exception) -> JSONResponse:
        return JSONResponse({"error": str(error)}, status_code=status_code)

    @contextlib.asynccontextmanager
    async def lifespan(app):
        jobs.start()
        yield
        jobs.stop()

    app = Starlette(
        routes=[
            Route("/", page), Route("/static/{name}", asset), Route("/api/options", options),
            Route("/api/sketch", sketch, methods=["POST"]),
            Route("/api/jobs/{job}", status), Route("/api/jobs/{job}/frames.gif", frames),
            Route("/api/jobs/{job}/video.gif", arm_video),
            Route("/api/jobs/{job}/files/{format}", download),
        ],
        middleware=[Middleware(TrustedHostMiddleware,
                               allowed_hosts=["*"] if open_to_others else list(LOCAL_HOSTS)),
                    Middleware(Sessions)],
        exception_handlers={
            Refused: lambda request, error: answer(error.status, request, error),
            DataError: functools.partial(answer, 400),
            QueueFull: functools.partial(answer, 429),
        },
        lifespan=lifespan,
    )
    app.state.jobs = jobs
    return app
