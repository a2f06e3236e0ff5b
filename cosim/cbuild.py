"""Compile C sources into cached files: the one compile-and-cache helper of the project.

Both the FMUs (:mod:`cosim.fmu_build`) and the C kernels loaded with ctypes
(:mod:`cosim.robots.native`: the arm dynamics, the two-link step, friction) are built here.
:func:`cached` keeps a built file under ``$COSIM_FMU_CACHE`` (default ``~/.cache/cosim/fmus``) in
a folder ``<name>-<hash>`` named by a hash of every input (the compiler command, the flags, the
sources' bytes), so a second call returns at once and an edited source rebuilds. One build runs
per key: a second process or thread asking for the same file waits on the folder's lock and takes
the finished file. The file is written beside its target and renamed, so a reader sees the whole
file or none, even with builds running in parallel.

This module imports nothing else of the framework's models (it is a leaf: the robot kernels and
the FMU builder both stand on it, and neither on the other).
"""

from __future__ import annotations

import fcntl
import hashlib
import os
import shlex
import shutil
import subprocess
import uuid
import warnings
from pathlib import Path
from typing import Callable, Iterable, Sequence

from .errors import BuildError

try:
    from fmus import FMUS_DIR
except ImportError:  # the name is shadowed (e.g. by a tests/fmus folder on sys.path): the
    # package is installed beside cosim, in a checkout as in site-packages
    FMUS_DIR = Path(__file__).resolve().parents[1] / "fmus"

__all__ = ["BuildWarning", "CFLAGS", "EXACT_CFLAGS", "FMUS_DIR", "LDLIBS", "cache_dir", "cached", "compile_c",
           "compiler", "exact_library", "shared_library"]

#: Flags of every build; the FMUs add ``-Wall`` and export only the FMI functions (their headers
#: mark them visible), the ctypes kernels export everything.
BASE_CFLAGS: tuple[str, ...] = ("-O2", "-shared", "-fPIC", "-std=c99")
CFLAGS: tuple[str, ...] = (*BASE_CFLAGS, "-Wall", "-fvisibility=hidden")
LDLIBS: tuple[str, ...] = ("-lm",)


class BuildWarning(UserWarning):
    """The compiler printed warnings (the file was built)."""


def cache_dir() -> Path:
    """Where cached builds go: ``$COSIM_FMU_CACHE`` or ``~/.cache/cosim/fmus``."""
    env = os.environ.get("COSIM_FMU_CACHE")
    if env:
        from .limits import folder
        return folder(env, "COSIM_FMU_CACHE")  # a folder (or to be one), not /proc/x or a file
    return Path.home() / ".cache" / "cosim" / "fmus"


def compiler(what: str = "the FMUs in fmus/") -> list[str]:
    """The C compiler command: ``$CC`` or ``cc``; BuildError if it is not installed."""
    cc = shlex.split(os.environ.get("CC") or "cc")
    if not cc or shutil.which(cc[0]) is None:
        raise BuildError(f"a C compiler is needed to build {what}, and "
                         f"'{cc[0] if cc else ''}' was not found: install gcc or clang "
                         "(e.g. apt-get install gcc) or set $CC")
    return cc


def cached(name: str, filename: str, key: Iterable[str | bytes], inputs: Iterable[Path],
           make: Callable[[Path], None]) -> Path:
    """The file ``cache_dir()/<name>-<hash>/filename``, made by ``make(part)`` if it is missing.

    The hash covers ``key`` (strings or bytes: commands, flags, options) and the names and bytes
    of ``inputs``. ``make`` writes the file at the path it is given (a temporary name beside the
    target), which is then renamed into place; if ``make`` raises, nothing is left behind.
    """
    digest = hashlib.sha256()
    for part in key:
        digest.update((part.encode() if isinstance(part, str) else part) + b"\0")
    for f in inputs:
        try:
            digest.update(f.name.encode() + b"\0" + f.read_bytes() + b"\0")
        except OSError as exc:
            raise BuildError(f"cannot read the source {f}: {exc}") from None
    target = cache_dir() / f"{name}-{digest.hexdigest()[:16]}" / filename
    if target.is_file():
        return target
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(target.with_name(".build.lock"), os.O_CREAT | os.O_RDWR | os.O_CLOEXEC, 0o600)
    except OSError as exc:
        raise BuildError(f"cannot write to the build cache {target.parent}: {exc}") from None
    try:
        # one build per key: a second process or thread waits here and takes the finished file
        fcntl.flock(fd, fcntl.LOCK_EX)
        if not target.is_file():
            part = target.with_name(f".{target.name}.{os.getpid()}.{uuid.uuid4().hex[:8]}.tmp")
            try:
                make(part)
                os.replace(part, target)
            finally:
                part.unlink(missing_ok=True)
    finally:
        os.close(fd)
    return target


def compile_c(cc: Sequence[str], c_files: Sequence[Path], out: Path, *, what: str,
              include_dirs: Sequence[Path] = (), cflags: Sequence[str] = CFLAGS) -> None:
    """Compile and link ``c_files`` into the shared library ``out``.

    Raises :class:`BuildError` with the command and the compiler's output when it fails; its
    warnings become a :class:`BuildWarning`."""
    includes = [arg for d in include_dirs for arg in ("-I", str(d))]
    cmd = [*cc, *cflags, *includes, *map(str, c_files), "-o", str(out), *LDLIBS]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    except OSError as exc:
        raise BuildError(f"a C compiler is needed to build {what}, and '{cc[0]}' could not be "
                         f"run ({exc}): install gcc or clang or set $CC") from None
    except subprocess.TimeoutExpired:
        raise BuildError(f"compiling {what} timed out after 300 s") from None
    if proc.returncode != 0 or not out.is_file():
        raise BuildError(f"compiling {what} failed (exit {proc.returncode}):\n$ {shlex.join(cmd)}\n"
                         f"{proc.stderr.strip() or proc.stdout.strip()}")
    if proc.stderr.strip():
        warnings.warn(f"compiler warnings for {what}:\n{proc.stderr.strip()}", BuildWarning,
                      stacklevel=4)


def shared_library(stem: str, source_dir: Path, sources: Sequence[str | Path], *, what: str,
                   include_dirs: Sequence[Path] = ()) -> Path:
    """``source_dir/<stem>.c`` compiled into the cached ``<stem>.so`` (for ctypes), the hash over
    ``sources`` (the .c and the headers it includes: names in ``source_dir``, or paths) and the
    command; ``include_dirs`` are searched after ``source_dir``."""
    cc = compiler(what)
    files = [Path(source_dir) / s for s in sources]
    include_dirs = (Path(source_dir), *include_dirs)
    return cached(stem, f"{stem}.so",
                  [shlex.join(cc), shlex.join(BASE_CFLAGS + LDLIBS)], files,
                  lambda part: compile_c(cc, [Path(source_dir) / f"{stem}.c"], part, what=what,
                                         include_dirs=include_dirs, cflags=BASE_CFLAGS))


#: Flags of the C code that must give the bits of numpy's (the compiled loop and the blocks' C
#: steps): no contraction, so a * b + c rounds twice as numpy's elementwise operations do.
EXACT_CFLAGS: tuple[str, ...] = (*BASE_CFLAGS, "-ffp-contract=off")


def exact_library(name: str, source: Path, what: str) -> Path:
    """The one C file ``source`` compiled with :data:`EXACT_CFLAGS` into the cached
    ``<name>.so`` (for ctypes)."""
    cc = compiler(what)
    return cached(name, f"{name}.so", [" ".join(cc), " ".join(EXACT_CFLAGS + LDLIBS)], [source],
                  lambda part: compile_c(cc, [source], part, what=what, cflags=EXACT_CFLAGS))
