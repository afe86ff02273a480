"""Build C sources into a shared library once per machine and reuse it: ``compile_shared``, the one compiler
cache of vvenv (the simulator's physics kernel, ``vvenv.simulator.kernel``, and the fused estimator step,
``vvenv.estimation.compiled``).

The library is cached under $VVENV_CACHE_DIR, else $XDG_CACHE_HOME/vvenv/compiled (~/.cache/vvenv/compiled),
named by the hash of its sources, flags and compiler, and written atomically, so concurrent processes (vector
env workers, campaign workers) build it at most once each and never load a half-written file.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from collections.abc import Mapping
from pathlib import Path

from vvenv.errors import CompilationError, CompilerNotFoundError

COMPILERS = ("cc", "gcc", "clang")


def cache_dir(folder=None) -> Path:
    """``folder``, else $VVENV_CACHE_DIR, else $XDG_CACHE_HOME/vvenv/compiled; a per-user temporary folder when
    that cannot be written."""
    if folder is None:
        env = os.environ.get("VVENV_CACHE_DIR")
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        folder = Path(env) if env else base / "vvenv" / "compiled"
    path = Path(folder)
    try:
        path.mkdir(parents=True, exist_ok=True)
        tempfile.NamedTemporaryFile(dir=path, delete=True).close()
        return path
    except OSError:
        fallback = Path(tempfile.gettempdir()) / f"vvenv-compiled-{os.getuid() if hasattr(os, 'getuid') else 'user'}"
        fallback.mkdir(parents=True, exist_ok=True)
        return fallback


def find_compiler(compiler: str | None = None) -> str:
    """The C compiler's path: ``compiler``, else $CC, else the first of cc, gcc, clang on the PATH;
    ``CompilerNotFoundError`` naming the fix when there is none."""
    wanted = [compiler] if compiler else [os.environ["CC"]] if os.environ.get("CC") else list(COMPILERS)
    for name in wanted:
        found = shutil.which(name)
        if found:
            return found
    raise CompilerNotFoundError(
        f"no C compiler found (looked for {', '.join(wanted)} on the PATH); vvenv compiles its C (the simulator's "
        "physics kernel, the fused estimator step) at first use: install one (Debian/Ubuntu: apt-get install gcc; "
        "Fedora: dnf install gcc; macOS: xcode-select --install; Windows: MinGW-w64 gcc), or set CC to its path"
    )


def compile_shared(
    name: str,
    source: str,
    flags: tuple[str, ...],
    folder=None,
    compiler: str | None = None,
    headers: Mapping[str, str] | None = None,
) -> Path:
    """The shared library of the C ``source`` (file ``name``.c, beside it the ``headers``: file name -> text),
    built with ``flags`` (``-shared -fPIC`` added) once per sources, flags and compiler into the cache
    (``cache_dir(folder)``) and reused after.

    Raises:
        CompilerNotFoundError: no compiler; CompilationError: the sources cannot be written or do not compile.
    """
    folder = cache_dir(folder)
    headers = dict(headers or {})
    flags = (*flags, "-shared", "-fPIC")
    parts = [source, " ".join(flags), compiler or os.environ.get("CC", "")]
    parts += [f"{file}\0{text}" for file, text in sorted(headers.items())]
    library = folder / f"{name}_{hashlib.sha256(chr(0).join(parts).encode()).hexdigest()[:20]}.so"
    if library.exists():
        return library
    cc = find_compiler(compiler)
    work = None
    try:
        work = Path(tempfile.mkdtemp(prefix="build_", dir=folder))
        for file, text in headers.items():
            (work / file).write_text(text)
        (work / f"{name}.c").write_text(source)
    except OSError as err:
        if work is not None:
            shutil.rmtree(work, ignore_errors=True)
        raise CompilationError(f"cannot write the C source to build in {folder}: {err.strerror or err}") from err
    try:
        built = work / library.name
        cmd = [cc, *flags, "-o", str(built), str(work / f"{name}.c"), "-lm"]
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except (OSError, subprocess.SubprocessError) as err:
            raise CompilationError(f"{' '.join(cmd)} could not run: {err}") from err
        if done.returncode != 0:
            raise CompilationError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr.strip()[-4000:]}")
        os.replace(built, library)  # atomic: a concurrent process sees the whole library or none
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return library
