"""Quick, Draw! categories downloaded once from Google's public bucket into a local cache.

``quickdraw:cat,dog`` fetches ``<BASE_URL>/<category>.ndjson`` (Google "simplified" ndjson,
all drawings of the category, ~100k each) into ``$DDHRL_CACHE/quickdraw/`` (default
``~/.cache/ddhrl/quickdraw/``) and reads it from there afterwards. Without network and
without a cached copy, loading fails with one line saying where to put the file; a cache folder
that cannot be created or written fails with one line naming it and ``DDHRL_CACHE``.
"""

from __future__ import annotations

import os
import shutil
import sys
import urllib.error
import urllib.parse
import urllib.request
from pathlib import Path

from tqdm import tqdm

from ddhrl.data.base import DataError

BASE_URL = "https://storage.googleapis.com/quickdraw_dataset/full/simplified"
DOWNLOAD_TIMEOUT_S = 30.0
"""Seconds without a byte from the server before a download gives up."""


CACHE_VARIABLE = "DDHRL_CACHE"
"""Environment variable naming the cache's parent folder."""


def cache_dir() -> Path:
    """The download cache: ``$DDHRL_CACHE/quickdraw``, default ``~/.cache/ddhrl/quickdraw``."""
    root = os.environ.get(CACHE_VARIABLE)
    if not root:
        try:
            root = Path.home() / ".cache" / "ddhrl"
        except RuntimeError:  # no HOME and no password entry
            raise DataError(f"quickdraw: no home directory for the download cache; set "
                            f"{CACHE_VARIABLE} to a writable folder") from None
    return Path(root) / "quickdraw"


def _unusable_cache(folder: Path, error: OSError) -> DataError:
    return DataError(f"quickdraw: cannot use the download cache {folder} "
                     f"({error.strerror or error}); set {CACHE_VARIABLE} to a writable folder")


def parse_categories(names: str) -> list[str]:
    """``"cat, dog"`` -> ``["cat", "dog"]``; a category name is what Google calls its file."""
    categories = [c.strip() for c in names.split(",")]
    bad = [c for c in categories if not c or "/" in c or c.startswith(".")]
    if bad or not categories:
        raise DataError(f"quickdraw spec needs comma-separated category names, got {names!r}")
    return categories


def category_file(category: str) -> Path:
    """The cached ndjson of ``category``, downloading it first if it is not cached."""
    folder = cache_dir()
    path = folder / f"{category}.ndjson"
    partial = path.with_name(path.name + ".part")
    try:
        if path.is_file():
            return path
        folder.mkdir(parents=True, exist_ok=True)
        out = open(partial, "wb")  # before downloading: a cache we cannot write fails first
    except OSError as e:
        raise _unusable_cache(folder, e) from None
    url = f"{BASE_URL}/{urllib.parse.quote(category)}.ndjson"
    try:
        with out, urllib.request.urlopen(url, timeout=DOWNLOAD_TIMEOUT_S) as response:
            total = int(response.headers.get("Content-Length") or 0) or None
            with tqdm(total=total, unit="B", unit_scale=True, desc=f"quickdraw {category}",
                      file=sys.stderr) as bar:
                for block in iter(lambda: response.read(1 << 20), b""):
                    out.write(block)
                    bar.update(len(block))
    except urllib.error.HTTPError as e:
        partial.unlink(missing_ok=True)
        if e.code == 404:
            raise DataError(f"quickdraw: no category {category!r} at {url}") from None
        raise DataError(f"quickdraw: downloading {url} failed: HTTP {e.code} {e.reason}") from None
    except (urllib.error.URLError, OSError) as e:
        partial.unlink(missing_ok=True)
        reason = getattr(e, "reason", None) or e
        raise DataError(
            f"quickdraw: cannot download {category!r} from {url} ({reason}) and no cached copy at "
            f"{path}; offline? copy the file there by hand or load a local .ndjson instead"
        ) from None
    try:
        shutil.move(partial, path)  # only a complete download ever becomes the cached file
    except OSError as e:
        partial.unlink(missing_ok=True)
        raise _unusable_cache(folder, e) from None
    return path
