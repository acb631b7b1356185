"""tumblerlab.outputs: one writer per output, stale locks taken over, atomic replacement."""

from __future__ import annotations

import errno
import os
import socket
import subprocess
import sys

import pytest

from tumblerlab.outputs import (OutputLock, OutputLockedError, OutputWriteError, atomic_output,
                                lock_output, lock_path, write_error)

HOLD = """
import sys, time
from tumblerlab.outputs import OutputLock
lock = OutputLock(sys.argv[1]).acquire()
print("locked", flush=True)
if sys.argv[2] == "die":
    import os
    os._exit(0)          # dies holding the lock: the lock file stays behind
time.sleep(60)
"""


def _holder(path, mode):
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(path), mode],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_second_writer_is_refused_naming_the_holder(tmp_path):
    out = tmp_path / "run.h5"
    proc = _holder(out, "hold")
    try:
        with pytest.raises(OutputLockedError) as exc:
            OutputLock(out).acquire()
        msg = str(exc.value)
        assert f"process {proc.pid} on {socket.gethostname()}" in msg
        assert str(lock_path(out)) in msg and "\n" not in msg
        assert not out.exists()   # refused before anything is written
    finally:
        proc.kill()
        proc.wait()
    # the holder is gone: its lock is stale and is taken over
    with lock_output(out) as lock:
        assert lock.took_over == f"process {proc.pid} on {socket.gethostname()}"
        assert lock_path(out).read_text().split() == [str(os.getpid()), socket.gethostname()]


def test_stale_lock_of_a_dead_process_is_taken_over_and_released(tmp_path):
    out = tmp_path / "run.h5"
    proc = _holder(out, "die")
    proc.wait()
    assert lock_path(out).exists()
    lock = OutputLock(out).acquire()
    assert lock.held and lock.took_over == f"process {proc.pid} on {socket.gethostname()}"
    lock.release()
    assert not lock_path(out).exists() and not lock.held
    with lock_output(out) as again:          # a clean lock: nothing to take over
        assert again.took_over is None


def test_same_process_cannot_take_the_lock_twice(tmp_path):
    out = tmp_path / "run.h5"
    with lock_output(out):
        with pytest.raises(OutputLockedError, match="being written by process"):
            OutputLock(out).acquire()


def test_lock_in_a_missing_folder_is_a_write_error(tmp_path):
    with pytest.raises(OutputWriteError, match="cannot create the lock file"):
        OutputLock(tmp_path / "no" / "run.h5").acquire()


def test_atomic_output_replaces_only_when_complete(tmp_path):
    target = tmp_path / "table.csv"
    target.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_output(target) as tmp:
            tmp.write_text("half")
            raise RuntimeError("writer failed")
    assert target.read_text() == "old"
    assert list(tmp_path.iterdir()) == [target]      # no temporary file left
    with atomic_output(target) as tmp:
        assert tmp.parent == target.parent and tmp != target
        tmp.write_text("new")
        assert target.read_text() == "old"          # not before the block ends
    assert target.read_text() == "new" and list(tmp_path.iterdir()) == [target]


def test_atomic_output_disk_full_is_one_line_and_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "table.csv"
    target.write_text("old")

    def full(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OutputWriteError) as exc:
        with atomic_output(target) as tmp:
            tmp.write_text("new")
    assert str(exc.value) == f"{target}: cannot write (no space left on the device)"
    assert target.read_text() == "old" and list(tmp_path.iterdir()) == [target]


def test_write_error_names_a_read_only_folder():
    err = write_error(OSError(errno.EROFS, "Read-only file system"), "/x/run.h5",
                      "write the checkpoint")
    assert str(err) == ("/x/run.h5: cannot write the checkpoint (the folder or file is not "
                        "writable: Read-only file system)")


def test_lock_file_removed_between_open_and_lock_is_retried(tmp_path, monkeypatch):
    """A lock released (file unlinked) just as another writer opened it: the second writer
    must lock the new file, not the unlinked one."""
    import fcntl

    out = tmp_path / "run.h5"
    real_flock = fcntl.flock
    calls = []

    def flock(fd, op):
        real_flock(fd, op)
        if not calls:            # the first holder releases right after our flock
            calls.append(fd)
            os.unlink(lock_path(out))

    monkeypatch.setattr(fcntl, "flock", flock)
    lock = OutputLock(out).acquire()
    monkeypatch.setattr(fcntl, "flock", real_flock)
    assert len(calls) == 1 and lock_path(out).exists()
    with pytest.raises(OutputLockedError):
        OutputLock(out).acquire()
    lock.release()
