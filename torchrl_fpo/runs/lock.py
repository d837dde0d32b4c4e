"""The run-folder lock: one process writes a run folder at a time."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["RunLock", "RunLockedError"]


class RunLockedError(RuntimeError):
    """Another process is training in the run folder."""


class RunLock:
    """An exclusive lock on a run folder (``<folder>/.lock``, through ``filelock``), held while a process trains
    there; the holder's PID is written to ``<folder>/.lock.owner`` for the message a second process gets.

    The operating system releases it when the process ends, however it ends
    (SIGKILL included), so a stale lock never blocks a resume. A second process
    (or a second lock in the same process) gets :class:`RunLockedError` naming the holder's PID.
    """

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self._lock = None

    def acquire(self) -> "RunLock":
        from filelock import FileLock, Timeout

        self.folder.mkdir(parents=True, exist_ok=True)
        lock = FileLock(self.folder / ".lock", timeout=0, thread_local=False)
        try:
            lock.acquire()
        except Timeout:
            owner = self.folder / ".lock.owner"
            holder = owner.read_text(errors="replace").strip() if owner.is_file() else ""
            raise RunLockedError(
                f"run folder {self.folder} is in use by another process (PID {holder or 'unknown'}); "
                "wait for it to finish or stop it"
            ) from None
        (self.folder / ".lock.owner").write_text(f"{os.getpid()}\n")
        self._lock = lock
        return self

    def release(self) -> None:
        if self._lock is not None:
            self._lock.release()
            self._lock = None

    def __enter__(self) -> "RunLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()
