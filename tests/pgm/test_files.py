"""pgm.files: atomic writes never replace what is not a regular file, keep the mode, sync,
name the target and clean stale temporaries; reads take regular files only, bounded."""

from __future__ import annotations

import errno
import os
import stat
import subprocess
import sys
import time

import pytest

from pgm.errors import ModelError
from pgm.files import (
    atomic_write,
    check_output,
    open_regular,
    read_bytes,
    same_file,
    stale_temporaries,
)


def _dead_pid() -> int:
    """A process id that no process has now."""
    for pid in range(4_000_000, 3_000_000, -1):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return pid
        except PermissionError:
            continue
    pytest.skip("no free process id found")


def test_a_device_is_refused_and_kept():
    """Regression: renaming the temporary over /dev/null replaced the device (as root)."""
    before = os.stat("/dev/null")
    with pytest.raises(ModelError, match="character device"):
        atomic_write("/dev/null", lambda f: f.write(b"x"))
    after = os.stat("/dev/null")
    assert stat.S_ISCHR(after.st_mode) and after.st_rdev == before.st_rdev


def test_a_fifo_and_a_directory_are_refused(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(ModelError, match="FIFO"):
        atomic_write(fifo, lambda f: f.write(b"x"))
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)
    with pytest.raises(ModelError, match="directory"):
        atomic_write(tmp_path, lambda f: f.write(b"x"))
    assert sorted(os.listdir(tmp_path)) == ["pipe"]


def test_a_link_is_written_through(tmp_path):
    target, link = tmp_path / "real.json", tmp_path / "link.json"
    target.write_bytes(b"old")
    link.symlink_to(target)
    assert atomic_write(link, lambda f: f.write(b"new")) == target.resolve()
    assert link.is_symlink() and target.read_bytes() == b"new"
    (tmp_path / "dev").symlink_to("/dev/null")
    with pytest.raises(ModelError, match="points to it"):
        atomic_write(tmp_path / "dev", lambda f: f.write(b"x"))


def test_the_mode_of_a_replaced_file_is_kept(tmp_path):
    path = tmp_path / "f.json"
    path.write_bytes(b"old")
    os.chmod(path, 0o640)
    atomic_write(path, lambda f: f.write(b"new"))
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o640
    umask = os.umask(0o027)
    try:
        atomic_write(tmp_path / "g.json", lambda f: f.write(b"new"))
    finally:
        os.umask(umask)
    assert stat.S_IMODE(os.stat(tmp_path / "g.json").st_mode) == 0o640


def test_the_data_are_synced_before_the_rename(tmp_path, monkeypatch):
    calls = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(os, "fsync", lambda fd: calls.append("fsync") or real_fsync(fd))
    monkeypatch.setattr(os, "replace", lambda a, b: calls.append("replace") or
                        real_replace(a, b))
    atomic_write(tmp_path / "f", lambda f: f.write(b"data"))
    assert calls[:2] == ["fsync", "replace"]


def test_a_write_error_names_the_target_not_the_temporary(tmp_path):
    def full(f):
        raise OSError(errno.ENOSPC, "No space left on device")

    with pytest.raises(OSError) as info:
        atomic_write(tmp_path / "fit.json", full)
    assert info.value.filename == str(tmp_path / "fit.json")
    assert os.listdir(tmp_path) == []


def test_a_killed_writer_leaves_a_temporary_that_the_next_write_removes(tmp_path):
    """kill -9 during a write leaves .fit.json.PID-XXXX.tmp; the next write of the same
    target removes it (its process is gone), and leaves a live writer's temporary alone."""
    target = tmp_path / "fit.json"
    writer = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from pgm.files import atomic_write\n"
        "atomic_write(sys.argv[1], lambda f: (f.write(b'half'), f.flush(), time.sleep(60)))"),
        str(target)])
    try:
        for _ in range(600):
            if os.listdir(tmp_path):
                break
            time.sleep(0.05)
        writer.kill()
        writer.wait(30)
    finally:
        if writer.poll() is None:
            writer.kill()
    (left,) = os.listdir(tmp_path)
    assert left.startswith(".fit.json.") and left.endswith(".tmp")
    assert stale_temporaries(target) == [tmp_path / left]
    live = tmp_path / f".fit.json.{os.getpid()}-abcd1234.tmp"
    live.write_bytes(b"mine")
    other = tmp_path / f".fit.json.x.{_dead_pid()}-abcd1234.tmp"  # another target's name
    other.write_bytes(b"not ours")
    atomic_write(target, lambda f: f.write(b"done"))
    assert sorted(os.listdir(tmp_path)) == sorted(["fit.json", live.name, other.name])
    assert target.read_bytes() == b"done"


def test_check_output(tmp_path):
    source = tmp_path / "in.npz"
    source.write_bytes(b"data")
    with pytest.raises(ModelError, match="same file as the input"):
        check_output(source, (".npz",), inputs=[source])
    (tmp_path / "alias.npz").symlink_to(source)
    with pytest.raises(ModelError, match="same file as the input"):
        check_output(tmp_path / "alias.npz", inputs=[source])
    with pytest.raises(ModelError, match=r"must end in \.json"):
        check_output(tmp_path / "out.npz", (".json",))
    with pytest.raises(ModelError, match="does not exist"):
        check_output(tmp_path / "nowhere" / "out.json", (".json",))
    with pytest.raises(ModelError, match="character device"):
        check_output("/dev/null")
    assert check_output(tmp_path / "OUT.JSON", (".json",)) == tmp_path / "OUT.JSON"
    assert sorted(os.listdir(tmp_path)) == ["alias.npz", "in.npz"]  # the probe is gone
    assert same_file(tmp_path / "x", tmp_path / "." / "x")


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write to any directory")
def test_check_output_sees_a_read_only_directory(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(ModelError, match="not writable"):
            check_output(folder / "out.json")
    finally:
        folder.chmod(0o755)


def test_reads_take_regular_files_only(tmp_path):
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)  # opening it to read would wait for a writer: refused at once
    with pytest.raises(ModelError, match="FIFO"):
        read_bytes(fifo, 100)
    (tmp_path / "random").symlink_to("/dev/urandom")
    with pytest.raises(ModelError, match="character device"):
        read_bytes(tmp_path / "random", 100)
    with pytest.raises(ModelError, match="no such"):
        open_regular(tmp_path / "missing")
    big = tmp_path / "big"
    big.write_bytes(b"x" * 101)
    with pytest.raises(ModelError, match="larger than"):
        read_bytes(big, 100)
    assert read_bytes(big, 101) == b"x" * 101
