"""Checks made before the HDF5 library sees a study file, and the writer's lock.

* :func:`inspect_file`: the HDF5 signature, the superblock (version, checksum, stored
  end-of-file address, "open for write" flags) and the file size, read with plain
  file I/O.  A truncated or garbled file gets a one-line :class:`DamagedFile` error
  instead of being handed to HDF5, whose SWMR reader retries a damaged file's metadata
  for many minutes.
* :class:`WriterLock`: one writer per file by identity.  The lock is ``<real path>.lock``
  (symlinks resolved), held with ``flock`` for the writer's lifetime and recording the
  writer's PID, host, start time and command; removed when the writer closes.  It also
  holds the writer's *journal* (:class:`Journal`): which scenario rows the write in
  progress touches, so that a resume after a killed writer verifies those rows' chunks
  instead of rereading the whole file.
* :func:`processes_holding`: the local processes that have the file open (by device
  and inode, so any path or link to it counts), read from ``/proc``.
* :func:`probe_open`: opening a file in a subprocess with a time limit, for the one case
  where the HDF5 library could hang (an SWMR read of a file whose writer died).
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import json
import os
import socket
import struct
import subprocess
import sys
import time
import zlib
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

__all__ = ["StoreError", "DamagedFile", "FileHeader", "inspect_file", "lookup3",
           "clear_open_flags", "WriterLock", "LockRecord", "read_lock_record", "writer_alive",
           "processes_holding", "Holder", "probe_open", "PROBE_TIMEOUT_S", "lock_path",
           "lock_is_held", "describe_holders", "Journal", "boot_id"]

SIGNATURE = b"\x89HDF\r\n\x1a\n"
#: seconds an HDF5 open in a probe subprocess may take before the file counts as damaged
PROBE_TIMEOUT_S = 5.0


class StoreError(ValueError):
    """The file cannot be used as asked (message says why and what to do)."""


class DamagedFile(StoreError):
    """The file is not a readable HDF5 file: truncated, garbled or unreadable."""


def _rot(x: int, k: int) -> int:
    return ((x << k) | (x >> (32 - k))) & 0xFFFFFFFF


def lookup3(data: bytes) -> int:
    """Bob Jenkins' lookup3 hashlittle (initval 0): HDF5's metadata checksum."""
    m = 0xFFFFFFFF
    a = b = c = (0xDEADBEEF + len(data)) & m
    n, i = len(data), 0
    while n > 12:
        a = (a + int.from_bytes(data[i:i + 4], "little")) & m
        b = (b + int.from_bytes(data[i + 4:i + 8], "little")) & m
        c = (c + int.from_bytes(data[i + 8:i + 12], "little")) & m
        a = (a - c) & m; a ^= _rot(c, 4); c = (c + b) & m  # noqa: E702
        b = (b - a) & m; b ^= _rot(a, 6); a = (a + c) & m  # noqa: E702
        c = (c - b) & m; c ^= _rot(b, 8); b = (b + a) & m  # noqa: E702
        a = (a - c) & m; a ^= _rot(c, 16); c = (c + b) & m  # noqa: E702
        b = (b - a) & m; b ^= _rot(a, 19); a = (a + c) & m  # noqa: E702
        c = (c - b) & m; c ^= _rot(b, 4); b = (b + a) & m  # noqa: E702
        n -= 12
        i += 12
    if n == 0:
        return c
    tail = data[i:] + bytes(12 - n)
    a = (a + int.from_bytes(tail[0:4], "little")) & m
    b = (b + int.from_bytes(tail[4:8], "little")) & m
    c = (c + int.from_bytes(tail[8:12], "little")) & m
    c ^= b; c = (c - _rot(b, 14)) & m  # noqa: E702
    a ^= c; a = (a - _rot(c, 11)) & m  # noqa: E702
    b ^= a; b = (b - _rot(a, 25)) & m  # noqa: E702
    c ^= b; c = (c - _rot(b, 16)) & m  # noqa: E702
    a ^= c; a = (a - _rot(c, 4)) & m  # noqa: E702
    b ^= a; b = (b - _rot(a, 14)) & m  # noqa: E702
    c ^= b; c = (c - _rot(b, 24)) & m  # noqa: E702
    return c


# ------------------------------------------------------------------------ the header


@dataclass(frozen=True)
class FileHeader:
    """What the superblock says: version, stored end-of-file address, whether a writer
    left the file marked open (consistency flags), and the file's actual size."""

    superblock_version: int
    offset: int
    stored_eof: int
    open_flags: int
    size: int


def _damaged(path: Path, what: str) -> DamagedFile:
    return DamagedFile(f"{path} is damaged: {what}; `fptmpc check {path}` reports what is "
                       f"readable. If it is a copy, copy it again from the original")


def _looks_like_study(head: bytes) -> bool:
    try:
        text = bytes(head).decode("utf-8")
    except UnicodeDecodeError:
        return False
    return "[study]" in text


def inspect_file(path: str | Path) -> FileHeader:
    """Read and validate the HDF5 superblock of ``path`` with plain file I/O.

    Raises :class:`DamagedFile` for a file without the HDF5 signature, with a superblock
    whose checksum fails, or shorter than its stored end-of-file address (truncated);
    :class:`StoreError` if it cannot be read at all (the message says why).
    """
    path = Path(path)
    try:
        size = path.stat().st_size
        with open(path, "rb") as fh:
            offset, head = -1, b""
            for off in (0, 512, 1024, 2048, 4096, 8192):  # HDF5 allows a user block
                if off >= size:
                    break
                fh.seek(off)
                head = fh.read(96)
                if head[:8] == SIGNATURE:
                    offset = off
                    break
    except PermissionError:
        raise StoreError(f"{path}: permission denied reading it; check its permissions "
                         f"(ls -l {path})") from None
    except IsADirectoryError:
        raise StoreError(f"{path}: is a directory; give the .h5 file") from None
    except OSError as exc:
        raise StoreError(f"{path}: cannot read it ({exc.strerror})") from None
    if size == 0:
        raise _damaged(path, "the file is empty (0 bytes)")
    if offset < 0:
        if str(path).endswith(".toml") or _looks_like_study(head):
            raise StoreError(f"{path}: is a study file (TOML text), not a study's results; "
                             f"`fptmpc show {path}` describes it, `fptmpc run {path}` "
                             f"writes its .h5 file")
        raise _damaged(path, f"no HDF5 signature in its first bytes ({size} bytes of "
                             f"something else)")
    version = head[8]
    if version in (2, 3):
        so = head[9]
        if so != 8 or head[10] != 8:
            raise _damaged(path, f"unsupported superblock field sizes ({so}, {head[10]})")
        body = head[:12 + 4 * 8]
        (stored,) = struct.unpack("<I", head[44:48])
        if len(head) < 48 or lookup3(body) != stored:
            raise _damaged(path, "the superblock checksum does not match")
        flags = head[11]
        base, _ext, eof, _root = struct.unpack("<4Q", head[12:44])
    elif version in (0, 1):
        so, sl = head[13], head[14]
        if so != 8 or sl != 8:
            raise _damaged(path, f"unsupported superblock field sizes ({so}, {sl})")
        start = 24 if version == 0 else 28
        (flags,) = struct.unpack("<I", head[20:24])
        base, _free, eof = struct.unpack("<3Q", head[start:start + 24])
    else:
        raise _damaged(path, f"unknown superblock version {version}")
    stored_eof = base + eof  # addresses are relative to the base address
    if size < stored_eof:
        raise _damaged(path, f"truncated at {size} of {stored_eof} bytes")
    return FileHeader(version, offset, stored_eof, int(flags), size)


def clear_open_flags(path: str | Path) -> bool:
    """Clear the "open for (SWMR) write" flags a dead writer left in the superblock
    (what ``h5clear -s`` does).  Only for a superblock of version 2/3 at offset 0 whose
    checksum verifies.  The caller must have verified that no writer is alive
    (:func:`writer_alive`, :func:`processes_holding`).  Returns True if it cleared."""
    with open(path, "r+b") as fh:
        head = fh.read(48)
        if head[:8] != SIGNATURE or head[8] not in (2, 3) or head[9] != 8:
            return False
        size = 12 + 4 * 8
        (stored,) = struct.unpack("<I", head[size:size + 4])
        if lookup3(head[:size]) != stored or head[11] == 0:
            return False
        new = bytearray(head[:size])
        new[11] = 0
        fh.seek(0)
        fh.write(bytes(new) + struct.pack("<I", lookup3(bytes(new))))
        fh.flush()
        os.fsync(fh.fileno())
    return True


# ------------------------------------------------------------------------ processes


@dataclass(frozen=True)
class Holder:
    """A local process that has the file open."""

    pid: int
    command: str
    writing: bool

    def describe(self) -> str:
        how = "for writing" if self.writing else "for reading"
        return f"pid {self.pid} ({self.command}) has it open {how}"


def one_line(text: str, limit: int = 120) -> str:
    """``text`` for a one-line message: control characters (a newline in an argument)
    escaped as in Python literals, cut to ``limit`` characters with "..." after."""
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    return text[:limit] + ("..." if len(text) > limit else "")


def _cmdline(pid: int) -> str:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return "?"
    return one_line(" ".join(p.decode(errors="replace") for p in raw.split(b"\0") if p))


def processes_holding(path: str | Path, exclude_self: bool = True) -> list[Holder] | None:
    """Local processes that have ``path``'s inode open (any name or link), from
    ``/proc/*/fd``; None where ``/proc`` is not available.  Processes of other users
    are seen only when running as root."""
    proc = Path("/proc")
    if not (proc / "self" / "fd").exists():
        return None
    try:
        st = os.stat(path)
    except OSError:
        return []
    me = os.getpid()
    out: list[Holder] = []
    for entry in proc.iterdir():
        if not entry.name.isdigit():
            continue
        pid = int(entry.name)
        if exclude_self and pid == me:
            continue
        try:
            fds = list((entry / "fd").iterdir())
        except OSError:
            continue
        writing = None
        for fd in fds:
            try:
                fst = os.stat(fd)
            except OSError:
                continue
            if (fst.st_dev, fst.st_ino) != (st.st_dev, st.st_ino):
                continue
            try:
                flags = int((entry / "fdinfo" / fd.name).read_text().split("flags:")[1]
                            .split()[0], 8)
            except (OSError, IndexError, ValueError):
                flags = os.O_RDWR
            writing = bool(writing) or bool(flags & (os.O_WRONLY | os.O_RDWR))
        if writing is not None:
            out.append(Holder(pid, _cmdline(pid), writing))
    return out


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _start_ticks(pid: int) -> int | None:
    """Process start time in clock ticks since boot (/proc/PID/stat field 22)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return int(stat.rsplit(")", 1)[1].split()[19])
    except (OSError, IndexError, ValueError):
        return None


# ------------------------------------------------------------------------ the lock


def lock_path(path: str | Path) -> Path:
    """The lock file of ``path``: next to the real file (symlinks resolved)."""
    real = Path(os.path.realpath(path))
    return real.with_name(real.name + ".lock")


@dataclass(frozen=True)
class LockRecord:
    """Who holds (or last held) a study file's lock."""

    pid: int
    host: str
    started: str
    command: str
    start_ticks: int | None = None

    def describe(self) -> str:
        return (f"pid {self.pid} on host {one_line(self.host)}, started "
                f"{one_line(self.started)}: {one_line(self.command, 250)}")


def read_lock_record(lock: Path) -> LockRecord | None:
    """The record in lock file ``lock``, or None if there is none or it is unreadable."""
    try:
        with open(lock, "rb") as fh:
            first = fh.read(JOURNAL_OFFSET).split(b"\n", 1)[0]
        data = json.loads(first.decode() or "null")
        return LockRecord(int(data["pid"]), str(data["host"]), str(data["started"]),
                          str(data.get("command", "")), data.get("start_ticks"))
    except (OSError, ValueError, TypeError, KeyError):
        return None


def _start_epoch(pid: int) -> float | None:
    """Start time of process ``pid`` [s since the epoch], from /proc (None if unknown)."""
    ticks = _start_ticks(pid)
    try:
        btime = next(int(line.split()[1]) for line in Path("/proc/stat").read_text()
                     .splitlines() if line.startswith("btime "))
        hz = os.sysconf("SC_CLK_TCK")
    except (OSError, StopIteration, ValueError, IndexError):
        return None
    return None if ticks is None else btime + ticks / hz


def _same_process(record: LockRecord) -> bool:
    """Whether the live process ``record.pid`` is the writer the record describes: its
    start time (clock ticks, or else the wall-clock start against the record's
    ``started``) and its command line must agree; an unrelated process that got the PID
    later is not the writer."""
    ticks = _start_ticks(record.pid)
    if record.start_ticks is not None and ticks is not None:
        return ticks == record.start_ticks
    began = _start_epoch(record.pid)
    try:
        started = datetime.fromisoformat(record.started).timestamp()
    except (TypeError, ValueError):
        started = None
    if began is not None and started is not None and began > started + 2.0:
        return False  # the process began after the writer recorded itself: a reused PID
    command = _cmdline(record.pid)
    if command != "?" and record.command:
        # the writer is an fptmpc process; a process whose command line names neither
        # fptmpc nor the recorded command's arguments (argv[0] of ``python -m`` differs
        # from /proc's command line) is another program
        args = " ".join(record.command.split()[1:3])
        if "fptmpc" not in command and (not args or args not in command):
            return False
    return True


def writer_alive(record: LockRecord) -> bool | None:
    """True if the recorded writer runs, False if it verifiably does not (same host and
    its PID is gone or belongs to another process: a later start or another program), None
    if this host cannot tell (the writer ran on another host)."""
    if record.host != socket.gethostname():
        return None
    if not _pid_alive(record.pid):
        return False
    return _same_process(record)


def lock_is_held(path: str | Path) -> LockRecord | None:
    """The record of a live writer holding ``path``'s lock (flock), else None.  Never
    creates the lock file."""
    lock = lock_path(path)
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return read_lock_record(lock) or LockRecord(-1, "?", "?", "an unknown process")
    except OSError:
        return None
    finally:
        os.close(fd)
    return None


#: byte offset of the journal in the lock file (its own page: a write of less than a
#: page at a page boundary is never cut short by a kill)
JOURNAL_OFFSET = 4096
#: largest journal entry [bytes]; more row ranges than fit are merged (more rows checked)
JOURNAL_BYTES = 4000


def boot_id() -> str:
    """An identifier of this boot of the machine ("" if unknown): a journal written before
    a reboot may have lost writes that were still in the page cache."""
    try:
        return Path("/proc/sys/kernel/random/boot_id").read_text().strip()
    except OSError:
        try:
            return next(line.split()[1] for line in Path("/proc/stat").read_text()
                        .splitlines() if line.startswith("btime "))
        except (OSError, StopIteration, IndexError):
            return ""


@dataclass(frozen=True)
class Journal:
    """The writer's journal entry: ``state`` is ``"opening"`` (the file is being opened,
    its run recorded: nothing known), ``"idle"`` (every write so far was flushed
    completely) or ``"writing"`` (a write of the scenario rows ``ranges``, half-open
    [lo, hi) index ranges, is in progress: those rows' chunks, and the finished rows
    sharing them, may be inconsistent); ``host`` and ``boot`` of the writer."""

    state: str
    ranges: tuple[tuple[int, int], ...] = ()
    host: str = ""
    boot: str = ""

    def usable_here(self) -> bool:
        """True if this journal can stand for a full reread on this machine: written on
        this host during this boot (so every write the dead writer made is in the file
        or the page cache), in a known state."""
        return self.state in ("idle", "writing") and self.host == socket.gethostname() \
            and bool(self.boot) and self.boot == boot_id()

    def encode(self) -> bytes:
        """One line: the crc32 of the JSON body, the body.  Ranges beyond what fits in
        :data:`JOURNAL_BYTES` are merged across their smallest gaps (a superset)."""
        ranges = [list(r) for r in self.ranges]
        while True:
            body = json.dumps({"state": self.state, "ranges": ranges, "host": self.host,
                               "boot": self.boot}, separators=(",", ":"))
            if len(body) <= JOURNAL_BYTES - 16 or len(ranges) <= 1:
                return f"{zlib.crc32(body.encode()):08x} {body}\n".encode()
            keep = max(1, len(ranges) * (JOURNAL_BYTES - 400) // len(body) // 2)
            gaps = sorted(range(len(ranges) - 1),
                          key=lambda i: ranges[i + 1][0] - ranges[i][1])[-(keep - 1):] \
                if keep > 1 else []
            cuts = sorted(gaps)  # keep the keep - 1 widest gaps, merge across the rest
            merged, start = [], 0
            for i in cuts + [len(ranges) - 1]:
                merged.append([ranges[start][0], ranges[i][1]])
                start = i + 1
            ranges = merged

    @staticmethod
    def decode(raw: bytes) -> Journal | None:
        """The entry in ``raw`` (the lock file from :data:`JOURNAL_OFFSET`), None if there
        is none or it does not verify."""
        line = raw.split(b"\n", 1)[0]
        try:
            crc, body = line.decode().split(" ", 1)
            if int(crc, 16) != zlib.crc32(body.encode()):
                return None
            data = json.loads(body)
            ranges = tuple((int(a), int(b)) for a, b in data["ranges"])
            return Journal(str(data["state"]), ranges, str(data["host"]), str(data["boot"]))
        except (ValueError, KeyError, TypeError, UnicodeDecodeError):
            return None


def index_ranges(index: Any) -> tuple[tuple[int, int], ...]:
    """Sorted scenario indices ``index`` (any order, repeats allowed) as half-open
    ranges of consecutive indices."""
    import numpy as np

    idx = np.unique(np.asarray(index, dtype=np.int64))
    if idx.size == 0:
        return ()
    cuts = np.flatnonzero(np.diff(idx) != 1) + 1
    starts = idx[np.r_[0, cuts]]
    ends = idx[np.r_[cuts - 1, idx.size - 1]] + 1
    return tuple(zip(starts.tolist(), ends.tolist(), strict=True))


class WriterLock:
    """Exclusive writer lock of one study file (see the module docstring).

    ``acquire`` raises :class:`StoreError` naming the holder when a live process holds
    it, or when the directory is not writable.  ``previous`` is the record a dead
    writer left (None if the lock file was new or empty), ``previous_journal`` its
    journal (None if it left none that verifies).  :meth:`journal` records this
    writer's state (see :class:`Journal`).
    """

    def __init__(self, path: str | Path, command: str | None = None) -> None:
        self.path = Path(path)
        self.lock = lock_path(path)
        self.command = command or " ".join(sys.argv)[:200]
        self.fd = -1
        self.previous: LockRecord | None = None
        self.previous_journal: Journal | None = None
        self.created_lock = False
        self._host, self._boot = socket.gethostname(), ""
        self._journal_ok = False

    def acquire(self) -> WriterLock:
        for _ in range(20):
            existed = self.lock.exists()
            try:
                fd = os.open(self.lock, os.O_RDWR | os.O_CREAT, 0o644)
            except PermissionError:
                raise StoreError(self._not_writable()) from None
            except OSError as exc:
                if exc.errno in (errno.EROFS, errno.EACCES):
                    raise StoreError(self._not_writable()) from None
                raise StoreError(f"{self.path}: cannot create its lock file {self.lock} "
                                 f"({exc.strerror})") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                holder = read_lock_record(self.lock)
                who = holder.describe() if holder else "another process"
                raise StoreError(
                    f"{self.path}: another fptmpc run is writing this file ({who}); wait "
                    f"for it to finish (`fptmpc status {self.path}` shows its progress) or "
                    f"stop that process first") from None
            # the file we locked must still be the one at the lock path (a finishing
            # writer unlinks its lock file; then lock the new one)
            try:
                same = os.fstat(fd).st_ino == os.stat(self.lock).st_ino
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            self.fd = fd
            self.created_lock = not existed
            self.previous = read_lock_record(self.lock)
            try:
                self.previous_journal = Journal.decode(os.pread(fd, JOURNAL_BYTES + 64,
                                                                JOURNAL_OFFSET))
            except OSError:
                self.previous_journal = None
            self._boot = boot_id()
            self._write_record()
            return self
        raise StoreError(f"{self.path}: could not take its lock file {self.lock} (it keeps "
                         f"changing); another run may be starting on the same file")

    def _not_writable(self) -> str:
        where = self.lock.parent
        return (f"{self.path}: cannot write in {where} (permission denied or read-only file "
                f"system); choose a writable place with -o DIR/NAME.h5")

    def _write_record(self) -> None:
        rec = {"pid": os.getpid(), "host": socket.gethostname(),
               "started": datetime.now(UTC).isoformat(timespec="seconds"),
               "command": self.command, "start_ticks": _start_ticks(os.getpid())}
        data = json.dumps(rec).encode() + b"\n"
        os.ftruncate(self.fd, 0)
        os.pwrite(self.fd, data[:JOURNAL_OFFSET - 1].ljust(JOURNAL_OFFSET, b" "), 0)
        # the journal's page, allocated now (a later entry never needs new disk space)
        os.pwrite(self.fd, Journal("opening", (), self._host, self._boot).encode()
                  .ljust(JOURNAL_BYTES + 64, b" "), JOURNAL_OFFSET)
        os.fsync(self.fd)
        self._journal_ok = True

    def journal(self, state: str, ranges: tuple[tuple[int, int], ...] = ()) -> None:
        """Record this writer's state (:class:`Journal`) with one small write in the lock
        file's journal page (no fsync: it must survive the writer's death, not the
        machine's; a journal of another boot is not used).  A write that fails leaves
        the entry "opening", which makes the next resume reread every finished row."""
        if self.fd < 0 or not self._journal_ok:
            return
        data = Journal(state, ranges, self._host, self._boot).encode()
        try:
            if os.pwrite(self.fd, data, JOURNAL_OFFSET) != len(data):
                raise OSError("short write")
        except OSError:
            self._journal_ok = False
            with contextlib.suppress(OSError):  # make the entry unusable
                os.pwrite(self.fd, b"x", JOURNAL_OFFSET)

    def release(self, remove: bool = True) -> None:
        """Release the lock; ``remove`` deletes the lock file first (while still held)."""
        if self.fd < 0:
            return
        if remove:
            try:
                os.unlink(self.lock)
            except OSError:
                pass
        os.close(self.fd)
        self.fd = -1


# ------------------------------------------------------------------------ probing

_PROBE = """
import sys, h5py
with h5py.File(sys.argv[1], "r", swmr=True, locking=False) as f:
    def visit(name, obj):
        if isinstance(obj, h5py.Dataset):
            obj.dtype, obj.shape, dict(obj.attrs)
    f.visititems(visit)
    if "scenarios/status" in f:
        f["scenarios/status"][:]
print("ok")
"""


def probe_open(path: str | Path, timeout: float = PROBE_TIMEOUT_S) -> str | None:
    """Open ``path`` as an SWMR reader in a subprocess and walk its metadata; returns
    None if that worked within ``timeout`` seconds, else a short reason."""
    t0 = time.monotonic()
    try:
        res = subprocess.run([sys.executable, "-c", _PROBE, str(path)], capture_output=True,
                             text=True, timeout=timeout, env={**os.environ,
                                                              "HDF5_USE_FILE_LOCKING": "FALSE"})
    except subprocess.TimeoutExpired:
        return f"the HDF5 library did not finish reading its metadata within {timeout:g} s"
    if res.returncode == 0 and res.stdout.strip() == "ok":
        return None
    last = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    msg = last[-1] if last else f"exit code {res.returncode}"
    return f"the HDF5 library cannot read it ({msg[:200]}; {time.monotonic() - t0:.1f} s)"


def describe_holders(holders: list[Holder] | None) -> str:
    if not holders:
        return ""
    return "; ".join(h.describe() for h in holders[:3])
