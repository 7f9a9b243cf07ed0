"""Writing a file so that it is either the old one or the complete new one, never half-written
(calibration files, recording metadata): a temporary file in the same folder, flushed to disk,
renamed over the target, and the folder synced so the rename survives a power cut. The new file
keeps the mode of the file it replaces (a new file gets the usual ``0666 & ~umask``).

Temporaries are named ``.NAME.PID.XXXXXXXX.tmp`` (hidden, beside the target NAME, with the
writer's process id): a write removes the temporaries of the same target that a killed writer
(``kill -9``, a power cut) left, those whose process no longer runs."""

from __future__ import annotations

import os
import re
import tempfile
from pathlib import Path

_TEMP = re.compile(r"(\d+)\.[A-Za-z0-9_]{8}\.tmp")  # after ".NAME.": PID.RANDOM.tmp


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Replace ``path`` with ``text`` (UTF-8) atomically; on any error the old file is left as
    it was and the temporary file is removed."""
    write_bytes_atomic(path, text.encode("utf-8"))


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Replace ``path`` with ``data`` atomically (pictures, recordings' side files); on any
    error the old file is left as it was and the temporary file is removed."""
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    remove_stale_temporaries(target)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{target.name}.{os.getpid()}.",
                               suffix=".tmp")
    try:
        try:
            mode = target.stat().st_mode & 0o7777
        except OSError:
            mask = os.umask(0)
            os.umask(mask)
            mode = 0o666 & ~mask
        os.fchmod(fd, mode)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    try:  # make the rename itself durable (POSIX; not possible everywhere)
        dir_fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(dir_fd)
    except OSError:
        pass
    finally:
        os.close(dir_fd)


def remove_stale_temporaries(path: str | os.PathLike) -> list[Path]:
    """Remove the temporaries of ``path`` that writers which no longer run left behind
    (``.NAME.PID.XXXXXXXX.tmp``); returns those removed. Others' live temporaries stay."""
    target = Path(path)
    folder = target.parent if str(target.parent) else Path(".")
    prefix = f".{target.name}."
    removed = []
    try:
        candidates = [p for p in folder.iterdir()
                      if p.name.startswith(prefix) and p.name.endswith(".tmp")]
    except OSError:
        return removed
    for p in candidates:
        m = _TEMP.fullmatch(p.name[len(prefix):])
        if m is None or _running(int(m.group(1))):
            continue
        try:
            p.unlink()
            removed.append(p)
        except OSError:
            pass
    return removed


def _running(pid: int) -> bool:
    if pid == os.getpid():
        return True  # this process: perhaps another thread's write in progress
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError, OverflowError):
        return True  # someone else's process (or cannot tell): leave it
    return True
