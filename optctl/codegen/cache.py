"""The build cache of record: where compiled artefacts live and how they are trusted.

Every artefact optctl caches across processes (the shared objects of
:func:`optctl.codegen.build.compile_function`, the SIL libraries of
:mod:`optctl.codegen.sil`, the embedded-OSQP libraries and symbol lists of
:mod:`optctl.codegen.mpc_osqp`, the generated packages of
:mod:`optctl.codegen.package`) goes through this module:

* **Location** — :func:`cache_dir` is ``$OPTCTL_CACHE_DIR`` or ``~/.cache/optctl``.
  When that path is a file, cannot be created or is not writable, the process
  falls back to a private temporary cache (``tempfile.mkdtemp``, removed at exit)
  after one ``RuntimeWarning`` line, instead of failing with a traceback.
* **Publishing** — an artefact is built in a private temporary file or folder
  (``<name>.tmp.<pid>.<rand>``, see :mod:`optctl.fsutil`), checked (a library must
  load and export its entry points), then renamed into place with
  :func:`os.replace`; its checksum sidecar ``<name>.sha256`` (``sha256sum`` format)
  is written atomically *after* it. No process ever rewrites a shared path in
  place, so a concurrent reader sees a complete artefact or none.
* **Trust** — before an artefact is loaded (``ctypes.CDLL``) or copied, its SHA-256
  is compared with the sidecar (:func:`verified`). A mismatch (a truncated,
  overwritten or edited file) gives one warning line and a rebuild, never a crash:
  the check happens before ``dlopen``. An artefact without a sidecar (written by an
  older optctl, or caught between the two renames of a concurrent writer) is
  silently rebuilt.
* **Keys** — :func:`compiler_identity` (resolved path and ``--version`` banner of
  the compiler, memoised per process) goes into every key, so another compiler
  behind the same name never reuses old objects.
* **Hygiene** — the first time a process opens a cache folder (:func:`cache_subdir`)
  it removes temporary files and folders older than :data:`STALE_TMP_S` that an
  interrupted build left (:func:`optctl.fsutil.clean_stale_tmp`).
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import os
import shutil
import subprocess
import tempfile
import time
import warnings
from pathlib import Path
from typing import Iterable, Iterator

from optctl.exceptions import CodegenError
from optctl.fsutil import (
    TMP_MARK,
    atomic_write_text,
    clean_stale_tmp,
    fsync_file,
    sha256_bytes,
    sha256_file,
)

__all__ = [
    "STALE_TMP_S",
    "cache_dir",
    "cache_subdir",
    "find_compiler",
    "compiler_identity",
    "sidecar_path",
    "verified",
    "publish_file",
    "publish_text",
    "read_verified_text",
    "private_build_dir",
    "check_library",
    "warn_cache",
]

#: Age [s] above which a temporary ``*.tmp.*`` file or folder is considered left by a
#: dead process and removed when the cache folder is opened.
STALE_TMP_S = 3600.0

_DIRS: dict[str, Path] = {}  # requested path -> usable folder (itself or a private fallback)
_SUBDIRS: set[Path] = set()  # folders already opened (and cleaned) by this process
_PRIVATE: dict[int, Path] = {}  # pid -> private fallback cache
_IDENTITIES: dict[tuple[str, str | None, str], str] = {}
_WARNED: set[str] = set()


def warn_cache(msg: str) -> None:
    """Emit ``msg`` once per process as a one-line ``RuntimeWarning``."""
    if msg in _WARNED:
        return
    _WARNED.add(msg)
    warnings.warn(msg, RuntimeWarning, stacklevel=3)


def find_compiler() -> str | None:
    """The C compiler to use: ``$CC`` if set, else the first of gcc, cc, clang."""
    cc = os.environ.get("CC")
    if cc and shutil.which(cc):
        return cc
    for name in ("gcc", "cc", "clang"):
        if shutil.which(name):
            return name
    return None


def compiler_identity(cc: str) -> str:
    """What a cache key must know about the compiler ``cc``: its resolved path and the
    first line of ``cc --version`` (plus clang's ``Target:`` line), memoised per
    process. Another compiler installed behind the same name gives another identity."""
    path = shutil.which(cc)
    real = os.path.realpath(path) if path else cc
    key = (cc, path, real)
    ident = _IDENTITIES.get(key)
    if ident is not None:
        return ident
    try:
        r = subprocess.run([path or cc, "--version"], capture_output=True, text=True, timeout=60)
        lines = (r.stdout or r.stderr).strip().splitlines()
        banner = " | ".join([lines[0].strip()] + [x.strip() for x in lines[1:] if x.startswith("Target:")]) \
            if lines else f"no --version banner (exit {r.returncode})"
    except (OSError, subprocess.SubprocessError) as e:
        banner = f"--version failed: {type(e).__name__}"
    ident = f"{real} :: {banner}"
    _IDENTITIES[key] = ident
    return ident


def _problem(d: Path) -> str | None:
    """Why ``d`` cannot serve as a cache folder (``None`` when it can)."""
    try:
        d.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        return "it is a file, not a folder"
    except OSError as e:
        return f"cannot create it: {e.strerror or e}"
    if not d.is_dir():
        return "it is not a folder"
    try:
        fd, probe = tempfile.mkstemp(prefix=f".probe{TMP_MARK}{os.getpid()}.", dir=d)
        os.close(fd)
        os.unlink(probe)
    except OSError as e:
        return f"it is not writable: {e.strerror or e}"
    return None


def _private_cache() -> Path:
    pid = os.getpid()
    d = _PRIVATE.get(pid)
    if d is None or not d.is_dir():
        d = Path(tempfile.mkdtemp(prefix="optctl-cache-"))
        _PRIVATE[pid] = d

        def _remove(d: Path = d, pid: int = pid) -> None:
            if os.getpid() == pid:  # not in a forked child
                shutil.rmtree(d, ignore_errors=True)

        atexit.register(_remove)
    return d


def _usable(want: str, d: Path, what: str) -> Path:
    memo = _DIRS.get(want)
    if memo is not None and memo.is_dir():
        return memo
    why = _problem(d)
    if why is None:
        _DIRS[want] = d
        return d
    fb = _private_cache()
    if what:
        fb = fb / what
        fb.mkdir(parents=True, exist_ok=True)
    warn_cache(f"optctl cache: {d} is unusable ({why}); using the private cache {fb} for this process "
               "(set $OPTCTL_CACHE_DIR to a writable folder)")
    _DIRS[want] = fb
    return fb


def cache_dir() -> Path:
    """The cache folder: ``$OPTCTL_CACHE_DIR`` or ``~/.cache/optctl``, created if
    needed; a private temporary folder (with a one-line warning) when that path is a
    file, cannot be created or is not writable."""
    want = os.environ.get("OPTCTL_CACHE_DIR") or str(Path.home() / ".cache" / "optctl")
    d = _usable(want, Path(want).expanduser(), "")
    _open(d)
    return d


def cache_subdir(*parts: str) -> Path:
    """``cache_dir() / parts...``, created (a private fallback if that fails) and
    cleaned of stale temporary entries the first time this process opens it."""
    root = cache_dir()
    d = root.joinpath(*parts)
    d = _usable(str(d), d, os.path.join(*parts))
    _open(d)
    return d


def _open(d: Path) -> None:
    if d in _SUBDIRS:
        return
    _SUBDIRS.add(d)
    clean_stale_tmp(d, STALE_TMP_S, dirs=True)


def sidecar_path(path: str | os.PathLike) -> Path:
    """The checksum file of a cached artefact: ``<name>.sha256``."""
    p = Path(path)
    return p.with_name(p.name + ".sha256")


def _digest_of_sidecar(side: Path) -> str | None:
    try:
        text = side.read_text(encoding="ascii", errors="replace").split()
    except FileNotFoundError:
        return None
    except OSError:
        return ""
    return text[0] if text else ""


def verified(path: str | os.PathLike, what: str = "cached artefact") -> bool:
    """``True`` when ``path`` exists and matches its checksum sidecar.

    ``False`` when it is missing or has no sidecar (the caller rebuilds it), and
    also — after one ``RuntimeWarning`` line naming it — when its content does not
    match (truncated, overwritten, edited). Checking twice rules out a concurrent
    writer caught between its two renames. Never loads or executes the file.
    """
    p = Path(path)
    side = sidecar_path(p)
    for attempt in range(2):
        want = _digest_of_sidecar(side)
        if want is None:
            return False
        try:
            got = sha256_file(p)
        except FileNotFoundError:
            return False
        except OSError:
            got = "unreadable"
        if got == want:
            return True
        if attempt == 0:
            time.sleep(0.05)
    warn_cache(f"optctl cache: {what} {p} does not match its checksum (truncated, overwritten or edited); "
               "rebuilding it")
    return False


def publish_file(tmp: str | os.PathLike, final: str | os.PathLike) -> Path:
    """Move the finished private file ``tmp`` to ``final`` (same folder) with
    :func:`os.replace`, then write its checksum sidecar atomically."""
    tmp, final = Path(tmp), Path(final)
    fsync_file(tmp)
    digest = sha256_file(tmp)
    os.replace(tmp, final)
    atomic_write_text(sidecar_path(final), f"{digest}  {final.name}\n")
    return final


def publish_text(final: str | os.PathLike, text: str) -> Path:
    """Write a text artefact atomically, then its checksum sidecar."""
    final = Path(final)
    atomic_write_text(final, text)
    atomic_write_text(sidecar_path(final), f"{sha256_bytes(text.encode('utf-8'))}  {final.name}\n")
    return final


def read_verified_text(path: str | os.PathLike, what: str = "cached file") -> str | None:
    """The text of a cached artefact if it matches its sidecar, else ``None`` (missing,
    no sidecar, or — with one warning line — corrupt). The checked bytes are the
    returned ones."""
    p = Path(path)
    for attempt in range(2):
        want = _digest_of_sidecar(sidecar_path(p))
        if want is None:
            return None
        try:
            data = p.read_bytes()
        except FileNotFoundError:
            return None
        if sha256_bytes(data) == want:
            try:
                return data.decode("utf-8")
            except UnicodeDecodeError:
                break
        if attempt == 0:
            time.sleep(0.05)
    warn_cache(f"optctl cache: {what} {p} does not match its checksum (truncated, overwritten or edited); "
               "rebuilding it")
    return None


@contextlib.contextmanager
def private_build_dir(parent: str | os.PathLike, stem: str) -> Iterator[Path]:
    """A private folder ``<parent>/<stem>.tmp.<pid>.<rand>`` to build in, removed on
    exit (a killed process's folder is removed later by the stale clean-up)."""
    d = Path(tempfile.mkdtemp(prefix=f"{stem}{TMP_MARK}{os.getpid()}.", dir=parent))
    try:
        yield d
    finally:
        shutil.rmtree(d, ignore_errors=True)


def check_library(so: str | os.PathLike, symbols: Iterable[str], what: str) -> ctypes.CDLL:
    """Load a freshly built (private, never a cached) shared object and check it
    exports ``symbols``: what makes it fit to publish. Raises :class:`CodegenError`
    for an empty, unloadable or incomplete library."""
    so = Path(so)
    try:
        size = so.stat().st_size
    except OSError as e:
        raise CodegenError(f"{what}: the compiler wrote no library ({e})") from e
    if size == 0:
        raise CodegenError(f"{what}: the compiler wrote an empty library {so.name}; nothing was cached")
    try:
        lib = ctypes.CDLL(str(so))
    except OSError as e:
        raise CodegenError(f"{what}: the built library does not load ({e}); nothing was cached") from e
    missing = [s for s in symbols if not hasattr(lib, s)]
    if missing:
        raise CodegenError(
            f"{what}: the built library does not export {', '.join(missing)} (empty or truncated source?); "
            "nothing was cached"
        )
    return lib
