"""Writing a command's outputs so that nothing good is lost: checked first, published whole.

A command checks its destination before it computes (``destination``: a symlink is followed,
the nearest existing folder must be writable), writes into a staging file or folder beside the
destination named after its process (``.NAME.<pid>.tmp``), and publishes it in one step:
``os.replace`` for a file, an atomic exchange of the two folders (Linux ``renameat2``) for a
folder. A failed, interrupted or killed command therefore leaves the previous output as it
was; the staging it leaves behind after a ``kill -9`` is removed by the next command that
writes there (its process is gone). Outputs get the usual permissions (the umask's).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

STAGING_SUFFIX = ".tmp"


class OutputError(ValueError):
    """A destination that cannot or must not be written; the message is one line."""


def destination(path: str | Path, *, kind: str = "--out") -> Path:
    """``path`` made absolute with symlinks followed (a link to a folder publishes into that
    folder, never replaces the link), after checking that it can be written: not the root,
    and the nearest existing folder on its way is a writable folder."""
    resolved = Path(os.path.realpath(Path(path).expanduser()))
    if resolved.parent == resolved:
        raise OutputError(f"{kind} {path}: cannot write the file system's root")
    existing = resolved if resolved.is_dir() else resolved.parent
    while not existing.exists():
        existing = existing.parent
    if not existing.is_dir():
        raise OutputError(f"{kind} {path}: {existing} is a file, not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise OutputError(f"{kind} {path}: {existing} is not writable")
    remove_stale_staging(resolved)
    return resolved


def staging_path(dest: Path) -> Path:
    """Where this process stages ``dest``: beside it (the same file system), named for it."""
    return dest.with_name(f".{dest.name}.{os.getpid()}{STAGING_SUFFIX}")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def remove_stale_staging(dest: Path) -> None:
    """Remove the staging of ``dest`` left by processes that no longer run (``kill -9``); an
    old ``dest`` that such a process had moved aside to publish (``publish_folder``'s fallback)
    goes back where it was if nothing took its place."""
    if not dest.parent.is_dir():
        return
    prefix = f".{dest.name}."
    for candidate in sorted(dest.parent.glob(f"{prefix}*{STAGING_SUFFIX}")):
        pid, _, old = candidate.name[len(prefix):-len(STAGING_SUFFIX)].partition(".")
        if not pid.isdigit() or int(pid) == os.getpid() or _pid_alive(int(pid)):
            continue
        if old == "old" and not dest.exists():
            candidate.rename(dest)
        else:
            _remove(candidate)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _user_mode(directory: bool) -> int:
    umask = os.umask(0)
    os.umask(umask)
    return (0o777 if directory else 0o666) & ~umask


def write_file(dest: Path, data: str | bytes) -> Path:
    """``data`` into the file ``dest`` by a staged write and ``os.replace``: ``dest`` is the
    old file or the whole new one, never a part; a failed write leaves no staging."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    staging = staging_path(dest)
    try:
        with open(staging, "wb") as f:
            f.write(data.encode() if isinstance(data, str) else data)
        os.chmod(staging, _user_mode(directory=False))
        os.replace(staging, dest)
    finally:
        staging.unlink(missing_ok=True)
    return dest


@contextlib.contextmanager
def staged_folder(dest: Path) -> Iterator[Path]:
    """Yields an empty staging folder for ``dest``; on a clean exit it replaces ``dest`` whole
    (``publish_folder``), on any exception (an interrupt too) it is removed and ``dest`` is
    left as it was."""
    dest.parent.mkdir(parents=True, exist_ok=True)
    staging = staging_path(dest)
    _remove(staging)
    staging.mkdir(mode=_user_mode(directory=True))
    try:
        yield staging
        publish_folder(staging, dest)
    finally:
        _remove(staging)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where the system
    or the file system cannot."""
    try:
        renameat2 = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    if renameat2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    code = ctypes.get_errno()
    if code in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(code, os.strerror(code), str(b))


def publish_folder(staging: Path, dest: Path) -> None:
    """Make ``staging`` the folder ``dest``; the old ``dest`` ends up in ``staging``'s place
    (the caller removes it). With an atomic exchange no moment exists without a ``dest``; the
    fallback's two renames leave one, between them, that a kill could land in."""
    if not dest.exists():
        staging.rename(dest)
        return
    if _exchange(staging, dest):
        return
    old = dest.with_name(f".{dest.name}.{os.getpid()}.old{STAGING_SUFFIX}")
    dest.rename(old)
    staging.rename(dest)
    old.rename(staging)
