"""Writing a run's small files so that a reader never sees them half written.

``eval.py`` may read a run directory while ``train.py`` resumes it (``config.yaml``,
``metrics.csv``), two evaluations may merge rows into one ``eval.json`` (the later write wins
whole; a read-merge-write is not a lock), and a kill may come mid-write. :func:`atomic_write`
writes to a temporary file in the same directory and renames it over the target
(``os.replace``, atomic on POSIX and Windows within one file system): the target is either the
old file or the new one, never a part of either; on an error the temporary file is removed and
the old file is left as it was.
"""

from __future__ import annotations

import contextlib
import os
from typing import IO, Iterator


@contextlib.contextmanager
def atomic_write(path: str | os.PathLike, newline: str | None = None) -> Iterator[IO[str]]:
    """``with atomic_write(path) as f: f.write(...)`` — a text file opened for writing whose
    contents replace ``path`` only when the block ends without an exception.

    The temporary file, ``<path>.tmp<pid>``, is unique per process, so two processes writing the
    same target do not write into one temporary file (the last rename wins, whole). ``newline``
    is passed to :func:`open` (``""`` for :mod:`csv` writers)."""
    path = os.fspath(path)
    tmp = f"{path}.tmp{os.getpid()}"
    try:
        with open(tmp, "w", newline=newline) as f:
            yield f
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)
