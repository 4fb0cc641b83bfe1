"""Atomic file writes: a temporary file in the target's folder, fsync, then ``os.replace``.

A reader sees either the old file or the complete new one, never a partial write.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

__all__ = ["atomic_write", "atomic_write_text", "atomic_torch_save", "directory_lock", "locked_output", "pid_alive"]

LOCK_NAME = ".lock"


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` exists (this process counts; another user's process counts)."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    except OSError:
        return False
    return True


def _younger_than(path: Path, seconds: float) -> bool:
    try:
        return time.time() - path.stat().st_mtime < seconds
    except OSError:
        return False


@contextlib.contextmanager
def directory_lock(root: str | os.PathLike, *, purpose: str, wait_s: float = 0.0) -> Iterator[Path]:
    """Holds ``root/.lock`` (the holder's pid) while a command writes ``root``.

    A second writer waits up to ``wait_s`` seconds for the holder, then refuses with a
    ``FileExistsError`` that names the holder. A lock left by a process that no longer runs
    (``kill -9``) is taken over, and the temporary files of that dead writer (``root/.*.tmp``,
    from :func:`atomic_write`) are removed.

    Args:
        root: the output directory (created if missing).
        purpose: what is writing, for the message (e.g. ``"evf-rl train"``).
        wait_s: how long to wait for a live holder (0: refuse at once).
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    lock = root / LOCK_NAME
    deadline = time.monotonic() + wait_s
    attempts = 0
    while attempts < 3:
        try:
            fd = os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except FileExistsError:
            try:
                holder = int(lock.read_text().split()[0])
            except (OSError, ValueError, IndexError):
                holder = None
                if _younger_than(lock, 5.0):  # just created: its holder has not written its pid yet
                    time.sleep(0.05)
                    continue
            if holder is not None and holder != os.getpid() and pid_alive(holder):
                if time.monotonic() < deadline:
                    time.sleep(0.2)
                    continue
                raise FileExistsError(
                    f"{root} is being written by process {holder} (lock {lock}); wait for it to finish or "
                    f"use another output directory ({purpose})") from None
            lock.unlink(missing_ok=True)  # stale: its process is gone
            attempts += 1
            continue
        with os.fdopen(fd, "w") as f:
            f.write(f"{os.getpid()} {purpose}\n")
        break
    else:
        raise FileExistsError(f"{lock}: could not take the lock ({purpose})")
    for tmp in root.glob(".*.tmp"):  # a dead writer's partial files; no live writer can own them now
        tmp.unlink(missing_ok=True)
    try:
        yield root
    finally:
        try:
            if lock.read_text().split()[0] == str(os.getpid()):
                lock.unlink()
        except (OSError, IndexError):
            pass


def atomic_write(path: str | os.PathLike, write: Callable[[IO[Any]], None], *, binary: bool = False) -> Path:
    """Call ``write(file)`` on a temporary sibling of ``path``, then move it into place.

    The file gets the usual permissions (``0666 & ~umask``, not ``mkstemp``'s 0600).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb" if binary else "w") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


def atomic_write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    return atomic_write(path, lambda f: f.write(text))


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> Path:
    """``torch.save(obj)`` to ``path`` atomically."""
    import torch

    return atomic_write(path, lambda f: torch.save(obj, f), binary=True)



def locked_output(purpose: str, arg: str = "out") -> Callable:
    """Decorator: the function holds :func:`directory_lock` on its ``arg`` directory while it runs."""

    def decorate(fn: Callable) -> Callable:
        signature = inspect.signature(fn)

        @functools.wraps(fn)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            out = signature.bind_partial(*args, **kwargs).arguments.get(arg)
            if out is None:
                return fn(*args, **kwargs)
            with directory_lock(out, purpose=purpose):
                return fn(*args, **kwargs)

        return wrapper

    return decorate
