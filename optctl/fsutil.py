"""Atomic file writes and content digests: the one place optctl writes files safely.

Every file optctl writes that another process (or a later run) may read goes through
here: the bytes are written to a temporary file in the *same* folder (so the rename
cannot cross file systems), flushed and fsync'ed, then renamed over the target with
:func:`os.replace`, which POSIX makes atomic. A reader therefore sees either the old
file, the new file, or none — never a half-written one, even after ``kill -9``.

Temporary names are ``<name>.tmp.<pid>.<random>``; :func:`clean_stale_tmp` removes the
ones a killed process left behind. This module is a leaf (standard library only).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import tempfile
import time
from pathlib import Path
from typing import Any

__all__ = [
    "TMP_MARK",
    "atomic_write_bytes",
    "atomic_write_text",
    "atomic_write_json",
    "sha256_bytes",
    "sha256_file",
    "clean_stale_tmp",
    "fsync_file",
    "atomic_replace_dir",
]

#: Infix of every temporary file this module creates (``<name>.tmp.<pid>.<rand>``).
TMP_MARK = ".tmp."


def _tmp_path(path: Path) -> Path:
    fd, tmp = tempfile.mkstemp(prefix=f"{path.name}{TMP_MARK}{os.getpid()}.", dir=path.parent)
    os.close(fd)
    return Path(tmp)


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, *, mode: int = 0o644) -> Path:
    """Write ``data`` to ``path`` atomically (temp file in the same folder + rename).

    The folder must exist. On any error the temporary file is removed and the target
    is left as it was.
    """
    path = Path(path)
    tmp = _tmp_path(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException:
        try:
            tmp.unlink()
        except OSError:
            pass
        raise
    return path


def atomic_write_text(path: str | os.PathLike[str], text: str, *, mode: int = 0o644) -> Path:
    """:func:`atomic_write_bytes` of UTF-8 ``text``."""
    return atomic_write_bytes(path, text.encode("utf-8"), mode=mode)


def atomic_write_json(path: str | os.PathLike[str], obj: Any, **dumps_kw: Any) -> Path:
    """:func:`atomic_write_text` of ``json.dumps(obj, indent=2, **dumps_kw)`` plus a newline."""
    dumps_kw.setdefault("indent", 2)
    return atomic_write_text(path, json.dumps(obj, **dumps_kw) + "\n")


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | os.PathLike[str], chunk: int = 1 << 20) -> str:
    """Hex SHA-256 of a file's content (read in chunks)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            b = fh.read(chunk)
            if not b:
                break
            h.update(b)
    return h.hexdigest()


def clean_stale_tmp(
    folder: str | os.PathLike[str],
    older_than_s: float = 3600.0,
    *,
    dirs: bool = False,
    prefix: str = "",
) -> int:
    """Remove ``*.tmp.*`` files in ``folder`` older than ``older_than_s`` seconds.

    Files of a live writer are young, so the age threshold keeps concurrent processes
    safe. With ``dirs=True`` temporary *folders* of that age (an interrupted
    :func:`atomic_replace_dir` writer, a build folder) are removed too, with their
    content; ``prefix`` restricts the clean-up to names starting with it (use it in a
    folder that is not yours, e.g. the parent of an output folder). Returns the number
    of entries removed; errors (permissions, races) are ignored.
    """
    folder = Path(folder)
    now = time.time()
    n = 0
    try:
        entries = list(folder.iterdir())
    except OSError:
        return 0
    for p in entries:
        if TMP_MARK not in p.name or not p.name.startswith(prefix):
            continue
        try:
            st = p.lstat()
            if now - st.st_mtime <= older_than_s:
                continue
            if stat.S_ISREG(st.st_mode):
                p.unlink()
                n += 1
            elif dirs and stat.S_ISDIR(st.st_mode):
                shutil.rmtree(p)
                n += 1
        except OSError:
            pass
    return n


def fsync_file(path: str | os.PathLike[str]) -> None:
    """Flush a file written by another program (a compiler) to disk before it is renamed."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


_AT_FDCWD = -100
_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap two existing paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``);
    ``False`` where the system or the file system does not offer it."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    fn.restype = ctypes.c_int
    rc = fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE)
    return rc == 0


def atomic_replace_dir(src: str | os.PathLike[str], dst: str | os.PathLike[str]) -> Path:
    """Put the complete folder ``src`` at ``dst`` in one rename; returns ``dst``.

    ``src`` must be a sibling of ``dst`` (same file system), typically a temporary
    folder named ``.<name>.tmp.<pid>.<rand>`` that the caller has filled. When ``dst``
    does not exist it is a plain :func:`os.rename`. When it exists (a folder), the two
    are exchanged atomically where Linux offers ``renameat2(RENAME_EXCHANGE)``, so an
    observer (or a ``kill -9``) always finds either the old or the new folder at
    ``dst``; elsewhere ``dst`` is first renamed aside, which leaves a window of a few
    microseconds with no folder (never a partial one). The old folder is deleted.
    """
    src, dst = Path(src), Path(dst)
    if not dst.exists():
        try:
            os.rename(src, dst)
            return dst
        except OSError:
            if not dst.is_dir():  # not a race with another writer: a real error
                raise
    if not dst.is_dir():
        raise NotADirectoryError(f"{dst} exists and is not a folder")
    if _exchange(src, dst):
        shutil.rmtree(src, ignore_errors=True)  # src now holds the old folder
        return dst
    old = Path(tempfile.mkdtemp(prefix=f".{dst.name}{TMP_MARK}{os.getpid()}.old.", dir=dst.parent))
    os.rename(dst, old)  # replaces the empty placeholder
    try:
        os.rename(src, dst)
    except BaseException:
        os.rename(old, dst)
        raise
    shutil.rmtree(old, ignore_errors=True)
    return dst
