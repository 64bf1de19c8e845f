"""Output folders that are never half-written: one writer at a time, a complete report or the previous one.

A report folder ``out`` is written as a whole:

1. :func:`folder_lock` takes an exclusive lock on ``out`` (``.<name>.skfem-update.lock`` beside it,
   an ``flock`` held by this process, with the pid, host, run id and command in the file). A second
   writer is refused with :class:`FolderBusyError` naming the holder; the lock dies with its
   process, so a lock file left by a killed run is taken over (and said so in a log message).
2. :class:`Staging` writes every file into a temporary sibling folder
   ``.<name>.skfem-update-tmp-<run id>`` (same file system), checks each PNG (complete, ends
   with IEND) and stamps it with the run id (a PNG ``tEXt`` chunk, :data:`PNG_KEY`), flushes
   everything to disk, carries over the files in ``out`` that no report wrote (hard links), and
   then exchanges the two folders in one ``renameat2(RENAME_EXCHANGE)`` call (two renames with
   SIGINT and SIGTERM blocked where the call is missing).
3. Any failure or interrupt before the exchange removes the temporary folder: ``out`` keeps the
   previous report (or stays absent). A write error (disk full, quota, I/O error) is re-raised
   as :class:`ReportWriteError` saying that the previous report is intact.

:func:`verify_report` reads a folder back and checks that the manifest, ``summary.json`` and
every PNG carry one run id. Leftovers of killed runs (temporary or old folders beside ``out``)
are removed by the next writer once it holds the lock.
"""
from __future__ import annotations

import contextlib
import ctypes
import errno
import json
import logging
import os
import secrets
import shutil
import signal
import socket
import sys
import threading
import time
import zlib
from pathlib import Path

__all__ = ["MANIFEST", "PNG_KEY", "WRITE_ERRNOS", "FolderBusyError", "ReportWriteError", "Staging",
           "check_folder", "folder_lock", "holds_lock", "new_run_id", "png_run_id", "previous_files", "stamp_png",
           "verify_report", "write_atomic"]

log = logging.getLogger("skfem_update.report")

#: The manifest every report writes: its run id and files.
MANIFEST = ".skfem-update-manifest.json"
#: Keyword of the PNG text chunk that carries the run id.
PNG_KEY = "skfem-update run"
_TAG = ".skfem-update"
#: errno values that mean "the disk did not take the data" (not a bad path or permission).
WRITE_ERRNOS = {errno.ENOSPC, errno.EDQUOT, errno.EIO, errno.EFBIG, errno.EROFS}
_PNG_SIG = b"\x89PNG\r\n\x1a\n"


class FolderBusyError(BlockingIOError):
    """Another process is writing the report folder (a domain error: exit code 2 in the CLI)."""

    def __str__(self) -> str:
        return str(self.strerror or super().__str__())


class ReportWriteError(OSError):
    """The report could not be written (disk full, I/O error); the previous report is intact."""

    def __str__(self) -> str:
        return str(self.strerror or super().__str__())


def new_run_id() -> str:
    """A run id: UTC time, pid and 8 random hex digits, e.g. ``20261216T171203Z-4242-9f0c1a2b``."""
    return f"{time.strftime('%Y%m%dT%H%M%SZ', time.gmtime())}-{os.getpid()}-{secrets.token_hex(4)}"


# ------------------------------------------------------------------ the lock
_held: dict = {}                  # resolved folder -> [fd, depth, info] of the locks this process holds
_held_guard = threading.Lock()


def _lock_file(out: Path) -> Path:
    return out.parent / f".{out.name}{_TAG}.lock"


def _proc_start(pid: int):
    """Start time of process ``pid`` in clock ticks (Linux), None when unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
        return int(stat.rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def _alive(info: dict) -> bool:
    """Whether the process recorded in a lock file still runs (same host, pid, start time)."""
    try:
        pid = int(info.get("pid"))
    except (TypeError, ValueError):
        return False
    if info.get("host") not in (None, socket.gethostname()):
        return True                                     # cannot tell: assume it runs
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    start = info.get("start")
    return start is None or _proc_start(pid) in (None, start)


def _read_info(path: Path) -> dict:
    try:
        info = json.loads(path.read_text() or "{}")
        return info if isinstance(info, dict) else {}
    except (OSError, ValueError):
        return {}


def _busy_message(out: Path, info: dict) -> str:
    who = f"pid {info.get('pid', '?')}" + (f" on {info['host']}" if info.get("host") else "")
    since = f" since {info['since']}" if info.get("since") else ""
    cmd = f" ({info['command']})" if info.get("command") else ""
    return (f"report folder {out} is being written by another run: {who}{since}{cmd}; wait for it or choose "
            f"another folder (the lock is {_lock_file(out).name} beside the folder)")


def _flock(fd):
    """Exclusive non-blocking lock of an open file: True, False (another process holds it) or None
    (no ``flock`` here, e.g. Windows: the recorded pid decides)."""
    try:
        import fcntl
    except ImportError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return True
    except BlockingIOError:
        return False


def _acquire(out: Path, run_id: str):
    """Take the lock of ``out``: (fd, info); FolderBusyError when a live process holds it."""
    path = _lock_file(out)
    for _ in range(20):
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        locked = _flock(fd)
        if locked is False:
            os.close(fd)
            raise FolderBusyError(errno.EBUSY, _busy_message(out, _read_info(path)))
        try:
            same = os.path.samestat(os.fstat(fd), os.stat(path))
        except FileNotFoundError:
            same = False
        if not same:                                    # unlinked by its releasing holder meanwhile: retry
            os.close(fd)
            continue
        old = _read_info(path)
        if locked is None and old.get("pid") not in (None, os.getpid()) and _alive(old):
            os.close(fd)
            raise FolderBusyError(errno.EBUSY, _busy_message(out, old))
        if old.get("pid") is not None:
            log.warning("report folder %s: took over the lock of pid %s (that run is no longer running)",
                        out, old.get("pid"))
        info = {"pid": os.getpid(), "host": socket.gethostname(), "start": _proc_start(os.getpid()),
                "run_id": run_id, "since": time.strftime("%Y-%m-%d %H:%M:%S"),
                "command": " ".join(Path(sys.argv[0]).name.split() + sys.argv[1:])[:300]}
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(info).encode())
        return fd, info
    raise FolderBusyError(errno.EBUSY, f"report folder {out}: could not take its lock (it keeps changing)")


@contextlib.contextmanager
def folder_lock(out_dir, run_id: str | None = None):
    """Hold the exclusive writer lock of the report folder ``out_dir`` (re-entrant in one process).

    Yields the lock's information (pid, host, run id, start time). Raises
    :class:`FolderBusyError` when another live process holds it and ``PermissionError`` when the
    lock cannot be created beside the folder. Leftovers of killed runs beside the folder
    (temporary and old folders) are removed once the lock is held.
    """
    out = _resolved(out_dir)
    with _held_guard:
        mine = _held.get(out)
        if mine is not None:
            mine[1] += 1
    if mine is not None:
        try:
            yield mine[2]
        finally:
            with _held_guard:
                mine[1] -= 1
        return
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, info = _acquire(out, run_id or new_run_id())
    except FolderBusyError:
        raise
    except OSError as e:
        if e.errno in WRITE_ERRNOS:
            raise ReportWriteError(e.errno, f"cannot write the lock of the report folder {out} ({e.strerror or e}); "
                                            "nothing was changed in it") from e
        raise PermissionError(e.errno, f"cannot lock the report folder {out} (its parent must be a writable "
                                       f"folder): {e.strerror or e}") from e
    with _held_guard:
        _held[out] = [fd, 1, info]
    try:
        _clean_leftovers(out)
        yield info
    finally:
        with _held_guard:
            _held.pop(out, None)
        with contextlib.suppress(OSError):
            os.unlink(_lock_file(out))
        os.close(fd)


def holds_lock(out_dir) -> bool:
    """Whether this process holds the lock of ``out_dir``."""
    with _held_guard:
        return _resolved(out_dir) in _held


def _resolved(out_dir) -> Path:
    out = Path(out_dir).expanduser()
    out = out.resolve() if out.is_symlink() else Path(os.path.abspath(out))
    if out.parent == out:
        raise ValueError(f"report folder {out} has no parent folder (a report replaces its folder as a whole)")
    return out


def _clean_leftovers(out: Path):
    """Restore a folder left aside by a killed two-rename swap, then remove temporary/old leftovers."""
    olds = sorted(out.parent.glob(f".{out.name}{_TAG}-old-*"))
    if not out.exists() and olds:
        os.rename(olds[-1], out)                        # the swap was killed between its two renames
        log.warning("report folder %s: restored the previous report left aside by a killed run", out)
        olds = olds[:-1]
    for p in olds + sorted(out.parent.glob(f".{out.name}{_TAG}-tmp-*")):
        shutil.rmtree(p, ignore_errors=True)


# ------------------------------------------------------------------ PNG run ids
def _chunk(kind: bytes, data: bytes) -> bytes:
    return len(data).to_bytes(4, "big") + kind + data + zlib.crc32(kind + data).to_bytes(4, "big")


def _png_complete(buf: bytes) -> bool:
    return buf.startswith(_PNG_SIG) and len(buf) >= 45 and buf[-12:] == _chunk(b"IEND", b"")


def stamp_png(path, run_id: str):
    """Check that ``path`` is a complete PNG and add the text chunk ``PNG_KEY = run_id`` after its header.

    Raises :class:`ReportWriteError` for a truncated or empty PNG (a writer that lost data).
    """
    p = Path(path)
    buf = p.read_bytes()
    if not _png_complete(buf):
        raise ReportWriteError(errno.EIO, f"{p.name} was written incompletely ({len(buf)} bytes, no PNG end)")
    head = 8 + 8 + int.from_bytes(buf[8:12], "big") + 4              # signature + IHDR chunk
    text = _chunk(b"tEXt", PNG_KEY.encode("latin-1") + b"\0" + run_id.encode("latin-1"))
    _write_bytes(p, buf[:head] + text + buf[head:])


def png_run_id(path) -> str | None:
    """The run id stamped into a PNG by :func:`stamp_png`; None when it has none or is not a complete PNG."""
    buf = Path(path).read_bytes()
    if not _png_complete(buf):
        return None
    k = 8
    key = PNG_KEY.encode("latin-1") + b"\0"
    while k + 8 <= len(buf):
        n = int.from_bytes(buf[k:k + 4], "big")
        kind, data = buf[k + 4:k + 8], buf[k + 8:k + 8 + n]
        if kind == b"tEXt" and data.startswith(key):
            return data[len(key):].decode("latin-1")
        if kind == b"IDAT":
            return None
        k += 12 + n
    return None


# ------------------------------------------------------------------ writing
def _write_bytes(path: Path, data: bytes):
    """Write and flush one file (a fresh inode: never through a hard link of the previous report)."""
    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)


def write_atomic(path, text: str):
    """Replace one file atomically (temporary file beside it, flushed, renamed over it)."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}{_TAG}-tmp-{secrets.token_hex(4)}")
    try:
        _write_bytes(tmp, text.encode("utf-8"))
        os.replace(tmp, p)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise


_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux renameat2); False where the call is not available."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    AT_FDCWD = -100
    if fn(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


@contextlib.contextmanager
def _signals_blocked():
    """SIGINT and SIGTERM held back (delivered afterwards) in the main thread; a no-op elsewhere."""
    sigs = {signal.SIGINT, getattr(signal, "SIGTERM", signal.SIGINT)}
    ok = hasattr(signal, "pthread_sigmask") and threading.current_thread() is threading.main_thread()
    old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs) if ok else None
    try:
        yield
    finally:
        if ok:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _fsync_dir(path: Path):
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def _link_or_copy(src, dst):
    try:
        os.link(src, dst, follow_symlinks=False)
    except OSError:
        shutil.copy2(src, dst, follow_symlinks=False)


def _ours(name: str) -> bool:
    """Lock files and temporary folders of skfem-update (of this folder's children): never carried over."""
    return name.startswith(".") and _TAG in name and name != MANIFEST


def check_folder(out_dir) -> Path:
    """The resolved report folder; ValueError / NotADirectoryError for folders a report cannot replace.

    A report replaces its folder as a whole, so the folder must not be a file, a mount point,
    the current directory or one of its parents, and no report may be being written into a
    subfolder of it (:class:`FolderBusyError`).
    """
    out = _resolved(out_dir)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(errno.ENOTDIR, f"report folder {out} is a file, not a folder")
    cwd = Path.cwd().resolve()
    if out.exists() and (cwd == out.resolve() or out.resolve() in cwd.parents):
        raise ValueError(f"report folder {out} is the current directory or contains it; a report replaces "
                         "its folder as a whole: choose a subfolder")
    if out.is_dir() and os.path.ismount(out):
        raise ValueError(f"report folder {out} is a mount point; a report replaces its folder as a whole: "
                         "choose a subfolder")
    if out.is_dir():
        for lock in out.glob(f".*{_TAG}.lock"):
            try:
                fd = os.open(lock, os.O_RDWR)
            except OSError:
                continue
            try:
                busy = _flock(fd) is False
            finally:
                os.close(fd)
            if busy:
                raise FolderBusyError(errno.EBUSY, f"a report into {out / lock.name[1:-len(_TAG + '.lock')]} "
                                                   f"is being written; {out} cannot be replaced now")
    return out


def previous_files(out_dir) -> list:
    """Files listed in the folder's manifest (written by an earlier report); [] without one."""
    mf = Path(out_dir) / MANIFEST
    try:
        files = json.loads(mf.read_text()).get("files", [])
        return [str(f) for f in files if isinstance(f, str)]
    except (OSError, ValueError, AttributeError):
        return []


class Staging:
    """A report being written: its files go into a temporary sibling folder committed as a whole.

    Use as a context manager inside :func:`folder_lock`. Figures are written to
    ``staging.path(name)`` and stamped with :meth:`stamp`; :meth:`commit` writes the manifest and
    exchanges the folders. Leaving the block without a commit (an error, an interrupt) removes the
    temporary folder and leaves ``out`` as it was; write errors become :class:`ReportWriteError`.
    """

    def __init__(self, out_dir, run_id: str):
        self.out = check_folder(out_dir)
        self.run_id = run_id
        self.dir = self.out.parent / f".{self.out.name}{_TAG}-tmp-{run_id}"
        self.committed = False
        self.sizes: dict = {}

    def __enter__(self) -> Staging:  # noqa: PYI034 - Python 3.10 has no typing.Self
        try:
            os.mkdir(self.dir, 0o777)
            if self.out.is_dir():
                os.chmod(self.dir, self.out.stat().st_mode & 0o7777)
        except OSError as e:
            raise self._error(e) from e
        return self

    def __exit__(self, kind, exc, tb):
        if not self.committed:
            shutil.rmtree(self.dir, ignore_errors=True)
        if isinstance(exc, OSError) and exc.errno in WRITE_ERRNOS and not getattr(exc, "said", False):
            raise self._error(exc) from exc
        return False

    def _error(self, e: OSError) -> OSError:
        """A write error as :class:`ReportWriteError` saying what the folder holds now."""
        if e.errno not in WRITE_ERRNOS:
            return e
        kept = (f"the previous report in {self.out} is intact" if self.out.is_dir()
                else f"no report was written ({self.out} does not exist)")
        err = ReportWriteError(e.errno, f"writing the report failed ({e.strerror or e}); {kept}")
        err.said = True
        return err

    def path(self, name: str) -> Path:
        return self.dir / name

    def stamp(self, name: str):
        """Check the complete PNG ``name`` and stamp the run id into it."""
        stamp_png(self.dir / name, self.run_id)

    def write_text(self, name: str, text: str):
        _write_bytes(self.dir / name, text.encode("utf-8"))

    def commit(self, files, previous=()):
        """Manifest, files the folder held that no report wrote (hard links), flush, exchange."""
        for f in files:
            self.sizes[f] = (self.dir / f).stat().st_size
        manifest = {"tool": "skfem-update report", "run_id": self.run_id, "complete": True,
                    "files": list(files), "sizes": self.sizes}
        self.write_text(MANIFEST, json.dumps(manifest, indent=1))
        self._carry_over(set(files) | set(previous) | {MANIFEST})
        _fsync_dir(self.dir)
        self._swap()

    def _carry_over(self, skip: set):
        if not self.out.is_dir():
            return
        for entry in os.scandir(self.out):
            if entry.name in skip or _ours(entry.name) or (self.dir / entry.name).exists():
                continue
            dst = self.dir / entry.name
            if entry.is_dir(follow_symlinks=False):
                shutil.copytree(entry.path, dst, symlinks=True, copy_function=_link_or_copy)
            else:
                _link_or_copy(entry.path, dst)

    def _swap(self):
        with _signals_blocked():
            if not self.out.exists():
                os.rename(self.dir, self.out)
                self.committed = True
            elif _exchange(self.dir, self.out):
                self.committed = True                   # self.dir now holds the previous report
            else:
                old = self.out.parent / f".{self.out.name}{_TAG}-old-{self.run_id}"
                os.rename(self.out, old)
                os.rename(self.dir, self.out)
                self.committed = True
                self.dir = old
        _fsync_dir(self.out.parent)
        shutil.rmtree(self.dir, ignore_errors=True)


# ------------------------------------------------------------------ reading back
def verify_report(out_dir) -> dict:
    """Read a report folder back: is it one complete report, of which run?

    Returns ``{"run_id", "complete", "problems", "summary", "files"}``: ``complete`` when the
    manifest, ``summary.json``, ``index.html`` and every PNG carry the manifest's run id and every
    listed file has the recorded size. Never raises for a damaged folder (its problems are listed).
    """
    out = Path(out_dir)
    res = {"run_id": None, "complete": False, "problems": [], "summary": None, "files": []}
    if not out.is_dir():
        res["problems"].append("no report folder")
        return res
    try:
        man = json.loads((out / MANIFEST).read_text())
    except (OSError, ValueError) as e:
        res["problems"].append(f"no readable manifest ({type(e).__name__})")
        return res
    run, sizes = man.get("run_id"), man.get("sizes") or {}
    res["run_id"], res["files"] = run, list(man.get("files", []))
    if not run or not man.get("complete"):
        res["problems"].append("the manifest has no run id / is not marked complete")
    for f in res["files"]:
        p = out / f
        if not p.is_file():
            res["problems"].append(f"{f} missing")
        elif f in sizes and p.stat().st_size != sizes[f]:
            res["problems"].append(f"{f}: {p.stat().st_size} bytes, manifest says {sizes[f]}")
        elif f.endswith(".png") and png_run_id(p) != run:
            res["problems"].append(f"{f}: run id {png_run_id(p)!r}, not {run!r}")
        elif f == "index.html" and f'content="{run}"' not in p.read_text(errors="replace"):
            res["problems"].append("index.html is of another run")
    try:
        res["summary"] = json.loads((out / "summary.json").read_text())
        if res["summary"].get("run_id") != run:
            res["problems"].append(f"summary.json is of run {res['summary'].get('run_id')!r}, not {run!r}")
    except (OSError, ValueError) as e:
        res["problems"].append(f"summary.json unreadable ({type(e).__name__})")
    res["complete"] = not res["problems"]
    return res
