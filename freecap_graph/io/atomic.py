"""Atomic writes: of one file (a temporary file in the same folder, then a rename) and of a
whole output folder (a sibling temporary folder, then a rename into place).

An interrupted run never leaves a half-written file under the final name, and never a
folder that mixes two runs. Files and folders get the modes the umask asks for
(``0o666 & ~umask`` and ``0o777 & ~umask``), as ``open`` and ``mkdir`` would give them.

A whole output folder OUT (``replace_folder``):

- is checked before any work starts (``check_out_folder``): a folder, or a path that can
  become one; not a file, not under a file, not on /proc or /sys, its parent writable; an
  existing OUT (and OUT.prev) holds only names its writer owns, so that a mistyped
  ``--out ~`` is refused instead of moved aside;
- is written by one process at a time: ``folder_lock`` holds ``fcntl.flock`` on the sibling
  ``.OUT.lock`` (re-entrant in one thread; the file stays, the lock dies with its process);
- is written into the sibling ``.OUT.fc-<12 hex>.tmp`` and renamed into place; an existing
  non-empty OUT is kept as OUT.prev (an older OUT.prev is removed). On Linux the two
  folders are swapped atomically (``renameat2(RENAME_EXCHANGE)``), so OUT is at every
  instant the old folder or the new one; elsewhere OUT is briefly absent between two
  renames (the old one is then already at OUT.prev);
- leftovers of a killed writer (its ``.OUT.fc-*.tmp`` folders, ``.*.tmp`` files inside OUT)
  are removed by the next writer, under the lock (``clean_stale_temps``).
"""

from __future__ import annotations

import ctypes
import errno
import fcntl
import io
import logging
import os
import re
import secrets
import shutil
import sys
import tempfile
import threading
from collections.abc import Collection, Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from freecap_graph.io.errors import InputError

log = logging.getLogger(__name__)

PREV_SUFFIX = ".prev"
_TMP_TAG = "fc-"
_PSEUDO_FS = ("/proc", "/sys")
_FILE_TMP_RE = re.compile(r"^\..+\.[A-Za-z0-9_]{8}\.tmp$")  # atomic_write_bytes' strays


# --- modes ---------------------------------------------------------------------------------

def current_umask() -> int:
    """The process umask (read from /proc on Linux: no set-and-restore race)."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def file_mode() -> int:
    """The mode ``open(..., "w")`` would give a new file: ``0o666 & ~umask``."""
    return 0o666 & ~current_umask()


# --- one file ------------------------------------------------------------------------------

def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, file_mode())  # mkstemp makes 0600
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    atomic_write_bytes(path, text.encode("utf-8"))


def npz_bytes(compress: bool = True, **arrays: np.ndarray) -> bytes:
    """The bytes of ``np.savez(_compressed)``. Arrays must not need pickle."""
    buf = io.BytesIO()
    for k, v in arrays.items():
        if np.asarray(v).dtype == object:
            raise TypeError(f"{k}: object arrays would need pickle; refusing to write")
    (np.savez_compressed if compress else np.savez)(buf, **arrays)
    return buf.getvalue()


def atomic_savez(path: str | os.PathLike, compress: bool = True, **arrays: np.ndarray) -> None:
    """``np.savez(_compressed)`` to ``path`` atomically. Arrays must not need pickle."""
    atomic_write_bytes(path, npz_bytes(compress, **arrays))


# --- a whole folder: checks ----------------------------------------------------------------

def _owned(name: str, owned: Collection[str]) -> bool:
    """A name a writer of ``owned`` may find in its folder: one of them, its nested lock
    (``.NAME.lock``), or a stray temporary file or folder (``.*.tmp``)."""
    if name in owned or (name.startswith(".") and name.endswith(".tmp")):
        return True
    return name.startswith(".") and name.endswith(".lock") and name[1:-5] in owned


def _check_contents(path: Path, owned: Collection[str], flag: str) -> None:
    try:
        foreign = sorted(n for n in os.listdir(path) if not _owned(n, owned))
    except OSError as e:
        raise InputError(path, flag, f"cannot list the folder ({e.strerror})") from None
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise InputError(path, flag, f"exists and holds files freecap did not write here "
                                     f"({shown}); move them or choose another folder")


def check_out_folder(out: str | os.PathLike, owned: Collection[str] | None = None,
                     flag: str = "--out") -> Path:
    """Check that ``out`` can take an output folder, before any work; return it absolute.

    Args:
        out: the folder to (re)write.
        owned: the names the writer puts in the folder. When given, an existing ``out``
            and ``out.prev`` must hold only these (a rerun keeps ``out`` as ``out.prev``).
        flag: the option named in errors.

    Raises:
        InputError: one line naming ``out`` and what is wrong.
    """
    if not str(out):
        raise InputError(out, flag, "empty path")
    p = Path(os.path.abspath(out))
    if p.is_symlink():
        p = p.resolve()
    if p.name in ("", ".", ".."):
        raise InputError(p, flag, "choose a folder, not the file system root")
    real = os.path.realpath(p)
    if any(real == fs or real.startswith(fs + "/") for fs in _PSEUDO_FS):
        raise InputError(p, flag, f"is on a kernel pseudo file system ({real.split('/')[1]}); "
                                  "results cannot be written there")
    if p.exists() and not p.is_dir():
        raise InputError(p, flag, "is a file, not a folder")
    anc = p.parent
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise InputError(p, flag, f"is under {anc}, which is a file, not a folder")
    if not os.access(anc, os.W_OK | os.X_OK):
        raise InputError(p, flag, f"cannot create files in {anc} (permission denied)")
    if owned is not None:
        for q in (p, p.with_name(p.name + PREV_SUFFIX)):
            if q.is_dir():
                _check_contents(q, owned, flag)
            elif q.exists() or q.is_symlink():
                raise InputError(q, flag, "is in the way of the folder a rerun keeps as "
                                          f"{p.name}{PREV_SUFFIX}; move it")
    return p


# --- a whole folder: the lock --------------------------------------------------------------

_HELD: dict[str, list[int]] = {}  # lock path -> [thread id, fd, depth]
_HELD_GUARD = threading.Lock()


def _forget_locks_in_child() -> None:
    """A forked child (a worker of ``core.forked``) drops its copies of the lock fds, so a
    child that outlives a killed parent does not keep the folder locked."""
    global _HELD_GUARD
    _HELD_GUARD = threading.Lock()
    for _, fd, _ in _HELD.values():
        try:
            os.close(fd)
        except OSError:
            pass
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_locks_in_child)


def lock_path(out: str | os.PathLike) -> Path:
    """The sibling lock file of an output folder: ``.OUT.lock``."""
    p = Path(os.path.abspath(out))
    return p.parent / f".{p.name}.lock"


@contextmanager
def folder_lock(out: str | os.PathLike, flag: str = "--out") -> Iterator[Path]:
    """Hold the exclusive lock on output folder ``out`` (``flock`` on ``.OUT.lock``).

    Re-entrant in the thread that holds it; another process (or thread) is refused at once.

    Raises:
        InputError: another writer holds the lock, or the lock file cannot be created.
    """
    lock = lock_path(out)
    key, me = str(lock), threading.get_ident()
    with _HELD_GUARD:
        held = _HELD.get(key)
        if held is not None and held[0] == me:
            held[2] += 1
            reentered = True
        else:
            reentered = False
    if reentered:
        try:
            yield lock
        finally:
            with _HELD_GUARD:
                _HELD[key][2] -= 1
        return
    lock.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o666)
    except OSError as e:
        raise InputError(out, flag, f"cannot create the lock file {lock} ({e.strerror})") \
            from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as e:
        owner = os.pread(fd, 32, 0).decode("ascii", "replace").strip()
        os.close(fd)
        if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            raise InputError(out, flag, f"cannot lock {lock} ({e.strerror})") from None
        who = f" (pid {owner})" if owner.isdigit() else ""
        raise InputError(out, flag, f"another freecap process{who} is writing this folder "
                                    f"(it holds {lock.name}); wait for it or choose another "
                                    "folder") from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
    with _HELD_GUARD:
        _HELD[key] = [me, fd, 1]
    try:
        yield lock
    finally:
        with _HELD_GUARD:
            _HELD.pop(key, None)
        os.close(fd)  # releases the flock; the file stays (removing it would race)


# --- a whole folder: writing ---------------------------------------------------------------

def _tmp_re(name: str) -> re.Pattern:
    return re.compile(rf"^\.{re.escape(name)}\.{_TMP_TAG}[0-9a-f]{{12}}\.tmp$")


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        p.unlink(missing_ok=True)


def clean_stale_temps(out: str | os.PathLike) -> list[Path]:
    """Remove what killed writers of ``out`` left: sibling ``.OUT.fc-<hex>.tmp`` folders
    and ``.*.tmp`` files inside OUT. Call it holding ``folder_lock(out)``."""
    p = Path(os.path.abspath(out))
    pat = _tmp_re(p.name)
    gone = [p.parent / n for n in os.listdir(p.parent) if pat.match(n)] \
        if p.parent.is_dir() else []
    if p.is_dir():
        gone += [f for f in p.rglob(".*.tmp") if f.is_file() and _FILE_TMP_RE.match(f.name)]
    for g in gone:
        _remove(g)
    if gone:
        log.info("removed %d temporary file(s) left by an interrupted run: %s", len(gone),
                 ", ".join(str(g) for g in gone[:3]))
    return gone


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where the
    system or the file system cannot."""
    if not sys.platform.startswith("linux"):
        return False
    fn = getattr(ctypes.CDLL(None, use_errno=True), "renameat2", None)
    if fn is None:
        return False
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _commit(tmp: Path, out: Path) -> None:
    """Put the finished ``tmp`` at ``out``; a non-empty old ``out`` becomes ``out.prev``."""
    prev = out.with_name(out.name + PREV_SUFFIX)
    if not out.exists():
        os.rename(tmp, out)
        return
    keep = any(out.iterdir())
    if keep and prev.exists():
        _remove(prev)
    if _exchange(tmp, out):  # out: new, tmp: old
        if keep:
            os.rename(tmp, prev)
        else:
            _remove(tmp)
    else:
        if keep:
            os.rename(out, prev)
        else:
            out.rmdir()
        os.rename(tmp, out)
    if keep:
        log.warning("%s existed: the previous result is kept at %s", out, prev)


@contextmanager
def replace_folder(out: str | os.PathLike, owned: Collection[str] | None = None,
                   flag: str = "--out") -> Iterator[Path]:
    """Write a whole folder: yields an empty sibling temporary folder; on a normal exit it
    replaces ``out`` (an existing non-empty ``out`` is kept as ``out.prev``); on an error it
    is removed and ``out`` is left as it was.

    Holds ``folder_lock(out)`` throughout (re-entrant: a caller may hold it already) and
    first removes what killed writers left (``clean_stale_temps``).

    Args:
        out: the output folder.
        owned: the names the writer puts in it (see ``check_out_folder``).
        flag: the option named in errors.

    Raises:
        InputError: as ``check_out_folder`` and ``folder_lock``.
    """
    p = check_out_folder(out, owned, flag)
    with folder_lock(p, flag):
        clean_stale_temps(p)
        tmp = p.parent / f".{p.name}.{_TMP_TAG}{secrets.token_hex(6)}.tmp"
        os.mkdir(tmp, 0o777)  # mkdir applies the umask
        try:
            yield tmp
            _fsync_dir(tmp)
            _commit(tmp, p)
            _fsync_dir(p.parent)
        except BaseException:
            _remove(tmp)
            raise
