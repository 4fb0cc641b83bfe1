"""Atomic file writes (a temporary file in the target's folder, fsync, then ``os.replace``) and the
one-writer lock of an output directory.

A reader sees either the old file or the complete new one, never a partial write.
"""

from __future__ import annotations

import contextlib
import functools
import inspect
import os
import socket
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import IO, Any

from filelock import FileLock, Timeout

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


_HELD: dict[tuple[int, str], list] = {}  # (pid, lock path) -> [FileLock, depth]: this process's holds
_HELD_GUARD = threading.Lock()


def _holder_line(purpose: str) -> bytes:
    return f"{os.getpid()} {socket.gethostname()} {purpose}\n".encode()


def _describe_holder(lock: Path) -> str:
    """``process PID on HOST (PURPOSE)`` from the holder's line in ``lock``, read a few times: a
    holder that has just taken the lock writes its line a moment later."""
    for _ in range(10):
        try:
            pid, host, purpose = lock.read_text().split(maxsplit=2)
            return f"process {int(pid)} on {host} ({purpose.strip()})"
        except (OSError, ValueError):
            time.sleep(0.05)
    return "another process (its lock names no holder)"


@contextlib.contextmanager
def directory_lock(root: str | os.PathLike, *, purpose: str, wait_s: float = 0.0) -> Iterator[Path]:
    """Holds ``root/.lock`` while a command writes ``root``: an OS file lock (``flock``, through the
    ``filelock`` package) that the kernel releases when its process dies, however it dies.

    The lock file names its holder (``"PID HOST PURPOSE"``). A second writer waits up to ``wait_s``
    seconds, then refuses with a ``FileExistsError`` that names the holder's process, host and
    purpose and the lock's path. A lock left by a killed process is taken at once (no pid check, so
    neither another host's pids nor a reused pid can fool it); the temporary files of that dead
    writer (``root/.*.tmp``, from :func:`atomic_write`) are then removed. A nested call for the same
    ``root`` in the process that holds it re-enters. On release the lock file is removed.

    Args:
        root: the output directory (created if missing).
        purpose: what is writing, for the message (e.g. ``"evf-rl train"``).
        wait_s: how long to wait for a live holder (0: refuse at once).

    Raises:
        FileExistsError: another process holds the lock (past ``wait_s``).

    Examples:
        >>> import tempfile
        >>> with directory_lock(tempfile.mkdtemp(), purpose="example") as root:
        ...     (root / ".lock").read_text().split()[2]
        'example'
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    lock_path = root / LOCK_NAME
    key = (os.getpid(), str(lock_path.resolve()))
    with _HELD_GUARD:
        held = _HELD.get(key)
        if held is not None:
            held[1] += 1
    if held is None:
        line = _holder_line(purpose)

        def name_the_holder(fd: int) -> None:  # runs while the lock is held, before acquire() returns
            os.ftruncate(fd, 0)
            os.pwrite(fd, line, 0)

        lock = FileLock(lock_path, timeout=max(float(wait_s), 0.0), on_acquired=name_the_holder)
        try:
            lock.acquire()
        except Timeout:
            raise FileExistsError(
                f"{root} is being written by {_describe_holder(lock_path)}, lock {lock_path}; wait for it to "
                f"finish or use another output directory (refused: {purpose})") from None
        held = [lock, 1]
        with _HELD_GUARD:
            _HELD[key] = held
        for tmp in root.glob(".*.tmp"):  # a dead writer's partial files; no live writer can own them now
            tmp.unlink(missing_ok=True)
    try:
        yield root
    finally:
        with _HELD_GUARD:
            held[1] -= 1
            last = held[1] == 0
            if last:
                del _HELD[key]
        if last:
            # unlinked while still locked: a waiter that opened this file sees it gone once it gets the
            # lock and tries again on a new one (filelock checks), so no two holders can coexist
            lock_path.unlink(missing_ok=True)
            held[0].release()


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
