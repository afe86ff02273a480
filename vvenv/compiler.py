"""Build a C source into a shared library once per machine and reuse it (``compile_shared``).

The library is cached under $VVENV_CACHE_DIR, else $XDG_CACHE_HOME/vvenv/compiled (~/.cache/vvenv/compiled),
named by the hash of its source, flags and compiler, and written atomically, so concurrent processes (vector
env workers, campaign workers) build it at most once each and never load a half-written file.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from vvenv.errors import CompilerError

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
    ``CompilerError`` naming the fix when there is none."""
    wanted = [compiler] if compiler else [os.environ["CC"]] if os.environ.get("CC") else list(COMPILERS)
    for name in wanted:
        found = shutil.which(name)
        if found:
            return found
    raise CompilerError(
        f"no C compiler found (looked for {', '.join(wanted)} on the PATH); the vehicle simulator compiles its "
        "physics kernel at first use: install one (Debian/Ubuntu: apt-get install gcc; Fedora: dnf install gcc; "
        "macOS: xcode-select --install; Windows: MinGW-w64 gcc), or set CC to its path"
    )


def compile_shared(name: str, source: str, flags: tuple[str, ...], folder=None, compiler: str | None = None) -> Path:
    """The shared library of the C ``source`` (file stem ``name``), built with ``flags`` (``-shared -fPIC``
    added) once per source, flags and compiler into the cache and reused after."""
    folder = cache_dir(folder)
    flags = (*flags, "-shared", "-fPIC")
    key_text = "\0".join((source, " ".join(flags), compiler or os.environ.get("CC", "")))
    library = folder / f"{name}_{hashlib.sha256(key_text.encode()).hexdigest()[:20]}.so"
    if library.exists():
        return library
    cc = find_compiler(compiler)
    work = Path(tempfile.mkdtemp(prefix="build_", dir=folder))
    try:
        (work / f"{name}.c").write_text(source)
        built = work / library.name
        cmd = [cc, *flags, "-o", str(built), str(work / f"{name}.c"), "-lm"]
        try:
            done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
        except (OSError, subprocess.SubprocessError) as err:
            raise CompilerError(f"{' '.join(cmd)} could not run: {err}") from err
        if done.returncode != 0:
            raise CompilerError(f"{' '.join(cmd)} failed ({done.returncode}):\n{done.stderr.strip()[-4000:]}")
        os.replace(built, library)  # atomic: a concurrent process sees the whole library or none
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return library
