"""Safe outputs: one writer per output file, and files that appear only when complete.

Two helpers that every command writing a result file uses:

- :class:`OutputLock` (and :func:`lock_output`): a lock file beside the output,
  ``OUT.lock``, holding the writer's process id and host. A second writer of the same
  output is refused with :class:`OutputLockedError` (one line naming the holder). The
  lock is an advisory ``flock`` on the lock file, which the operating system releases
  when its process dies, so a lock left behind by a killed or crashed process is
  recognised as stale and taken over; :attr:`OutputLock.took_over` then names the dead
  holder.
- :func:`atomic_output`: write a file under a temporary name beside it and rename it over
  the target only when the writing finished without an error (after an ``fsync``), so an
  existing file is never truncated or half-replaced. Use it for outputs a run cannot
  resume into (exports, reports, converted tracks); an output that a run resumes into is
  written in place under an :class:`OutputLock`.

A write that fails (disk full, read-only folder, quota) raises
:class:`OutputWriteError`: a :class:`~tumblerlab.errors.TumblerError` whose one-line message
names the file and the operating system's reason.

Examples
--------
>>> import pathlib, tempfile
>>> folder = pathlib.Path(tempfile.mkdtemp())
>>> with lock_output(folder / "run.h5") as lock:
...     with atomic_output(folder / "run.h5") as tmp:
...         _ = tmp.write_text("done")
...     OutputLock(folder / "run.h5").acquire()
Traceback (most recent call last):
...
tumblerlab.outputs.OutputLockedError: ...run.h5: being written by process ... (lock file ...run.h5.lock); wait for it to finish, or write to another file
>>> (folder / "run.h5").read_text(), (folder / "run.h5.lock").exists()
('done', False)
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
from pathlib import Path

from tumblerlab.errors import TumblerError

__all__ = ["OutputLockedError", "OutputWriteError", "OutputLock", "lock_output",
           "lock_path", "atomic_output", "write_error"]


class OutputLockedError(TumblerError):
    """The output is being written by another live process."""


class OutputWriteError(TumblerError):
    """Writing an output failed (disk full, read-only folder, quota, I/O error)."""


def lock_path(path) -> Path:
    """The lock file of an output: ``OUT`` -> ``OUT.lock`` (same folder).

    Parameters
    ----------
    path : str or Path
        The output file.

    Returns
    -------
    Path
    """
    p = Path(path)
    return p.with_name(p.name + ".lock")


def write_error(exc: OSError, path, what: str = "write") -> OutputWriteError:
    """An :class:`OutputWriteError` for an ``OSError`` raised while writing ``path``.

    Parameters
    ----------
    exc : OSError
        The failure (its ``strerror``, or its text, is the reason given).
    path : str or Path
        The file being written.
    what : str
        What was being done, e.g. ``"write the checkpoint"``.

    Returns
    -------
    OutputWriteError
        Message ``"PATH: cannot WHAT (REASON)"``, one line.
    """
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.errno == errno.ENOSPC:
        reason = "no space left on the device"
    elif exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        reason = f"the folder or file is not writable: {exc.strerror or exc}"
    return OutputWriteError(f"{path}: cannot {what} ({' '.join(str(reason).split())})")


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:    # alive, another user's
        return True
    except OSError:
        return False
    return True


class OutputLock:
    """An exclusive lock on an output file, held through ``OUT.lock``.

    Parameters
    ----------
    path : str or Path
        The output file to protect (it need not exist yet).

    Attributes
    ----------
    path : Path
        The output file.
    lock_file : Path
        ``OUT.lock``; it holds ``pid host`` of the writer while the lock is held and is
        removed by :meth:`release`.
    took_over : str or None
        After :meth:`acquire`: ``"process PID on HOST"`` of a dead writer whose stale lock
        was taken over, else None.

    Notes
    -----
    The lock is a non-blocking ``fcntl.flock`` on the lock file: the kernel drops it when
    the holding process exits in any way (``kill -9`` included), so a lock file whose
    ``flock`` can be taken belongs to nobody, whatever it says. Readers do not lock.
    Where ``fcntl`` is missing (Windows), the lock file is created exclusively and a
    stale one is recognised by its process id on this host.
    """

    def __init__(self, path):
        self.path = Path(path)
        self.lock_file = lock_path(self.path)
        self.took_over: str | None = None
        self._fd: int | None = None

    # -------------------------------------------------------------- public
    def acquire(self) -> "OutputLock":
        """Take the lock, or refuse.

        Returns
        -------
        OutputLock
            ``self``.

        Raises
        ------
        OutputLockedError
            Another live process holds it (the message names its pid and host).
        OutputWriteError
            The lock file cannot be created (e.g. a read-only folder).
        """
        if self._fd is not None:
            return self
        try:
            import fcntl
        except ImportError:   # pragma: no cover - not POSIX
            return self._acquire_exclusive()
        for _ in range(20):
            try:
                fd = os.open(self.lock_file, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as exc:
                raise write_error(exc, self.lock_file, "create the lock file") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                holder = _read_holder(fd)
                os.close(fd)
                raise self._locked(holder) from None
            # the file may have been removed (released) between open and flock: retry
            try:
                same = os.fstat(fd).st_ino == os.stat(self.lock_file).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            previous = _read_holder(fd)
            if previous:
                self.took_over = _describe(previous)
            _write_holder(fd)
            self._fd = fd
            return self
        raise OutputLockedError(f"{self.path}: the lock file {self.lock_file} keeps changing; "
                                f"another writer is starting")

    def release(self) -> None:
        """Remove the lock file and drop the lock (nothing if not held)."""
        if self._fd is None:
            return
        try:
            os.unlink(self.lock_file)
        except FileNotFoundError:
            pass
        finally:
            os.close(self._fd)
            self._fd = None

    @property
    def held(self) -> bool:
        """Whether this object holds the lock."""
        return self._fd is not None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()

    # -------------------------------------------------------------- helpers
    def _locked(self, holder):
        who = _describe(holder) if holder else "another process"
        return OutputLockedError(f"{self.path}: being written by {who} (lock file "
                                 f"{self.lock_file}); wait for it to finish, or write to "
                                 f"another file")

    def _acquire_exclusive(self):   # pragma: no cover - not POSIX
        for _ in range(2):
            try:
                fd = os.open(self.lock_file, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o644)
            except FileExistsError:
                with open(self.lock_file, "rb") as fh:
                    holder = _parse_holder(fh.read())
                if holder and holder[1] == socket.gethostname() and not _pid_alive(holder[0]):
                    self.took_over = _describe(holder)
                    os.unlink(self.lock_file)
                    continue
                raise self._locked(holder) from None
            except OSError as exc:
                raise write_error(exc, self.lock_file, "create the lock file") from None
            _write_holder(fd)
            self._fd = fd
            return self
        raise self._locked(None)


def _parse_holder(raw: bytes):
    try:
        pid, host = raw.decode().split(maxsplit=1)
        return int(pid), host.strip()
    except (ValueError, UnicodeDecodeError):
        return None


def _read_holder(fd):
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        return _parse_holder(os.read(fd, 4096))
    except OSError:
        return None


def _write_holder(fd):
    os.ftruncate(fd, 0)
    os.lseek(fd, 0, os.SEEK_SET)
    os.write(fd, f"{os.getpid()} {socket.gethostname()}\n".encode())
    os.fsync(fd)


def _describe(holder):
    pid, host = holder
    return f"process {pid} on {host}"


@contextlib.contextmanager
def lock_output(path):
    """Hold an :class:`OutputLock` on ``path`` for the ``with`` block.

    Parameters
    ----------
    path : str or Path
        The output file.

    Yields
    ------
    OutputLock
        The held lock (see :attr:`OutputLock.took_over`).

    Raises
    ------
    OutputLockedError
        Another live process writes ``path``.
    """
    lock = OutputLock(path).acquire()
    try:
        yield lock
    finally:
        lock.release()


def _tmp_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


@contextlib.contextmanager
def atomic_output(path):
    """Write ``path`` under a temporary name; rename it over ``path`` when complete.

    Parameters
    ----------
    path : str or Path
        The final file. Its folder must exist.

    Yields
    ------
    Path
        The temporary file to write (``.NAME.PID.tmp`` in the same folder, so the rename
        is atomic). It need not be created by the block.

    Raises
    ------
    OutputWriteError
        Writing, syncing or renaming failed with an ``OSError`` (disk full, read-only
        folder); the temporary file is removed and ``path`` is left as it was.

    Notes
    -----
    If the block raises, the temporary file is removed and the exception propagates;
    ``path`` is untouched. On success the temporary file is ``fsync``-ed and renamed with
    ``os.replace``: readers see the old file or the complete new one, never a part.
    """
    path = Path(path)
    tmp = _tmp_name(path)
    try:
        yield tmp
        if tmp.exists():
            with open(tmp, "rb+") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, path)
    except OSError as exc:
        _remove_quietly(tmp)
        raise write_error(exc, path) from None
    except BaseException:
        _remove_quietly(tmp)
        raise


def _remove_quietly(path: Path):
    try:
        os.unlink(path)
    except OSError:
        pass
