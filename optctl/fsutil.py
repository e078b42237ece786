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


def clean_stale_tmp(folder: str | os.PathLike[str], older_than_s: float = 3600.0) -> int:
    """Remove ``*.tmp.*`` files in ``folder`` older than ``older_than_s`` seconds.

    Files of a live writer are young, so the age threshold keeps concurrent processes
    safe. Returns the number of files removed; errors (permissions, races) are ignored.
    """
    folder = Path(folder)
    now = time.time()
    n = 0
    try:
        entries = list(folder.iterdir())
    except OSError:
        return 0
    for p in entries:
        if TMP_MARK not in p.name:
            continue
        try:
            if p.is_file() and now - p.stat().st_mtime > older_than_s:
                p.unlink()
                n += 1
        except OSError:
            pass
    return n
