"""Every file vvenv writes is complete or absent: written under a temporary name in its folder and renamed when
complete (``os.replace`` is atomic on POSIX and Windows within one file system), so that an interrupted or
failed write (no space, a file-size limit, Ctrl-C) never leaves half a file, nor touches the previous version.
A failure is an ``OutputError`` naming the file."""

from __future__ import annotations

import glob
import os
from contextlib import contextmanager
from pathlib import Path

from vvenv.errors import OutputError


def _temporary(path: Path) -> Path:
    """The hidden temporary name of ``path`` for this process (concurrent writers do not clash); those that a
    killed writer left beside it are removed first (their process is gone)."""
    try:
        for stale in path.parent.glob(f".{glob.escape(path.name)}.*.tmp"):
            pid = stale.name[len(path.name) + 2 : -4]
            if pid.isdigit() and int(pid) != os.getpid() and not _alive(int(pid)):
                stale.unlink(missing_ok=True)
    except OSError:  # a folder that cannot be listed or a file that cannot go: the write itself will tell
        pass
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):  # another user's process, or no way to tell: keep its file
        return True
    return True


def same_file(a, b) -> bool:
    """Whether the paths ``a`` and ``b`` name one file: the same inode where both exist (a symlink, a hard link,
    another spelling), else the same resolved path."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return Path(a).resolve() == Path(b).resolve()


def _fail(path: Path, tmp: Path, err: OSError) -> OutputError:
    tmp.unlink(missing_ok=True)
    return OutputError(f"cannot write {path}: {err.strerror or err}")


def write_atomic(path, data: str | bytes) -> Path:
    """Write ``data`` (text as UTF-8, or bytes) to ``path``, creating its folder; complete or not at all."""
    path = Path(path)
    tmp = _temporary(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp.write_bytes(data.encode() if isinstance(data, str) else data)
        os.replace(tmp, path)
    except OSError as err:
        raise _fail(path, tmp, err) from err
    return path


def write_files(files: dict) -> list[Path]:
    """Write several files that belong together (a C header and its source): all of them or none. Each is written
    to its temporary name first; only when all are complete are they renamed. A failure removes the temporary files
    and any of the new files already in place, and raises ``OutputError`` naming the file that failed."""
    staged: list[tuple[Path, Path]] = []
    placed: list[Path] = []
    current = None
    try:
        for path, data in files.items():
            path = current = Path(path)
            tmp = _temporary(path)
            staged.append((path, tmp))
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_bytes(data.encode() if isinstance(data, str) else data)
        for path, tmp in staged:
            current = path
            os.replace(tmp, path)
            placed.append(path)
    except OSError as err:
        for _, tmp in staged:
            tmp.unlink(missing_ok=True)
        for path in placed:
            path.unlink(missing_ok=True)
        raise OutputError(
            f"cannot write {current}: {err.strerror or err}; none of {', '.join(str(p) for p in files)} was written"
        ) from err
    return placed


def save_figure(fig, path, **kwargs) -> Path:
    """``fig.savefig(path, **kwargs)`` through a temporary file (the format from ``path``'s suffix)."""
    path = Path(path)
    tmp = _temporary(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(tmp, format=path.suffix.lstrip(".") or "png", **kwargs)
        os.replace(tmp, path)
    except OSError as err:
        raise _fail(path, tmp, err) from err
    return path


@contextmanager
def atomic_open(path, mode: str = "w"):
    """A file opened for writing under its temporary name, renamed to ``path`` when the ``with`` block ends
    without an exception (large outputs written in pieces); removed when it raises. An ``OSError`` is an
    ``OutputError`` naming ``path``."""
    path = Path(path)
    tmp = _temporary(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, mode) as f:
            yield f
        os.replace(tmp, path)
    except OSError as err:
        raise _fail(path, tmp, err) from err
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
