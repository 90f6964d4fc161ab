"""Whole-folder atomic writes (``io.atomic``): the --out checks, the lock, the swap into
place with the previous folder kept as .prev, the clean-up of killed writers' leftovers,
and modes that follow the umask."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from contextlib import contextmanager

import pytest

from freecap_graph.io.atomic import (
    atomic_write_text,
    check_out_folder,
    clean_stale_temps,
    folder_lock,
    lock_path,
    replace_folder,
)
from freecap_graph.io.errors import InputError

OWNED = frozenset({"a.txt", "sub"})


@contextmanager
def umask(mask: int):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


@contextmanager
def lock_held_by_another_process(out):
    """A child process that holds ``folder_lock(out)`` until the block ends."""
    code = ("import sys, time\nfrom freecap_graph.io.atomic import folder_lock\n"
            "with folder_lock(sys.argv[1]):\n    print('held', flush=True)\n"
            "    sys.stdin.read()\n")
    p = subprocess.Popen([sys.executable, "-c", code, str(out)], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == "held"
        yield p.pid
    finally:
        p.stdin.close()
        p.wait(timeout=10)


def _write(tmp, text: str) -> None:
    (tmp / "a.txt").write_text(text)
    (tmp / "sub").mkdir()
    (tmp / "sub" / "b.txt").write_text(text)


# --- checks -----------------------------------------------------------------------------

def test_out_checks_refuse_files_paths_under_files_and_pseudo_file_systems(tmp_path):
    f = tmp_path / "file"
    f.write_text("x")
    for bad, words in ((f, "is a file"), (f / "res", "which is a file"),
                       ("/proc/x", "pseudo file system"), ("/sys/x/y", "pseudo file system"),
                       ("/", "root")):
        with pytest.raises(InputError, match=words) as e:
            check_out_folder(bad)
        assert "--out" in str(e.value) and "\n" not in str(e.value)
    assert check_out_folder(tmp_path / "new" / "deeper") == tmp_path / "new" / "deeper"


@pytest.mark.skipif(os.geteuid() == 0, reason="root may write in any folder")
def test_out_check_refuses_an_unwritable_parent(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        with pytest.raises(InputError, match="permission denied"):
            check_out_folder(ro / "res")
    finally:
        ro.chmod(0o755)


def test_out_check_refuses_a_folder_of_someone_elses_files(tmp_path):
    out = tmp_path / "res"
    out.mkdir()
    (out / "a.txt").write_text("ours")
    (out / ".a.txt.Ab12cd_9.tmp").write_text("a stray of ours")
    assert check_out_folder(out, OWNED) == out
    (out / "notes.md").write_text("the user's")
    with pytest.raises(InputError, match=r"holds files freecap did not write here \(notes.md\)"):
        check_out_folder(out, OWNED)
    (out / "notes.md").unlink()
    (tmp_path / "res.prev").write_text("a file in the way")
    with pytest.raises(InputError, match="res.prev"):
        check_out_folder(out, OWNED)


# --- the lock -----------------------------------------------------------------------------

def test_lock_refuses_another_process_and_reenters_in_this_thread(tmp_path):
    out = tmp_path / "res"
    with lock_held_by_another_process(out) as pid:
        with pytest.raises(InputError, match=f"another freecap process \\(pid {pid}\\)"):
            with folder_lock(out):
                pass
        with pytest.raises(InputError, match="another freecap process"):
            with replace_folder(out, OWNED) as tmp:
                _write(tmp, "never")
    assert not out.exists()
    with folder_lock(out), folder_lock(out), replace_folder(out, OWNED) as tmp:
        _write(tmp, "new")
    assert (out / "a.txt").read_text() == "new"
    assert lock_path(out) == tmp_path / ".res.lock" and lock_path(out).is_file()


def test_a_forked_child_does_not_keep_the_lock(tmp_path):
    out = tmp_path / "res"
    r, w = os.pipe()
    ready_r, ready_w = os.pipe()
    with folder_lock(out):
        pid = os.fork()
        if pid == 0:  # the child outlives the lock's holder below
            os.close(w)
            os.write(ready_w, b"x")   # running: the at-fork hook has run in this child
            os.read(r, 1)
            os._exit(0)
        os.read(ready_r, 1)          # (on a loaded machine the child may start late)
    os.close(r)
    os.close(ready_r)
    os.close(ready_w)
    try:
        with folder_lock(out):  # the parent let go; the living child holds nothing
            pass
    finally:
        os.close(w)
        os.waitpid(pid, 0)


# --- writing ------------------------------------------------------------------------------

def test_replace_keeps_the_previous_folder_and_leaves_no_stale_file(tmp_path):
    out = tmp_path / "res"
    with replace_folder(out, OWNED) as tmp:
        _write(tmp, "one")
        (tmp / "sub" / "only_in_one.txt").write_text("stale after a rerun")
        assert not out.exists() and tmp.parent == tmp_path and tmp.name.startswith(".res.fc-")
    with replace_folder(out, OWNED) as tmp:
        _write(tmp, "two")
    assert (out / "a.txt").read_text() == "two"
    assert not (out / "sub" / "only_in_one.txt").exists()
    prev = tmp_path / "res.prev"
    assert (prev / "a.txt").read_text() == "one" and (prev / "sub" / "only_in_one.txt").exists()
    with replace_folder(out, OWNED) as tmp:
        _write(tmp, "three")
    assert (prev / "a.txt").read_text() == "two"  # one level of history
    assert sorted(p.name for p in tmp_path.iterdir()) == [".res.lock", "res", "res.prev"]


def test_an_error_while_writing_leaves_the_old_folder(tmp_path):
    out = tmp_path / "res"
    with replace_folder(out, OWNED) as tmp:
        _write(tmp, "old")
    with pytest.raises(RuntimeError, match="disk on fire"):
        with replace_folder(out, OWNED) as tmp:
            (tmp / "a.txt").write_text("half")
            raise RuntimeError("disk on fire")
    assert (out / "a.txt").read_text() == "old" and not (tmp_path / "res.prev").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [".res.lock", "res"]


def test_killed_writers_leftovers_are_cleaned_by_the_next_writer(tmp_path):
    out = tmp_path / "res"
    with replace_folder(out, OWNED) as tmp:
        _write(tmp, "old")
    ours = [tmp_path / ".res.fc-0123456789ab.tmp", out / "sub" / ".b.txt.k3y_9Zq1.tmp"]
    ours[0].mkdir()
    (ours[0] / "a.txt").write_text("half")
    ours[1].write_text("half")
    others = [tmp_path / ".res.b.fc-0123456789ab.tmp", tmp_path / ".res.fc-mine.tmp"]
    for o in others:
        o.mkdir()  # another folder's (res.b) temporary, and a name we never make
    with folder_lock(out):
        gone = clean_stale_temps(out)
    assert sorted(gone) == sorted(ours) and not any(p.exists() for p in ours)
    assert all(o.exists() for o in others)


def test_modes_follow_the_umask(tmp_path):
    for mask in (0o022, 0o077, 0o002):
        out = tmp_path / f"res{mask:o}"
        with umask(mask):
            atomic_write_text(tmp_path / f"f{mask:o}.txt", "x")
            with replace_folder(out, OWNED) as tmp:
                _write(tmp, "x")
        assert stat.S_IMODE((tmp_path / f"f{mask:o}.txt").stat().st_mode) == 0o666 & ~mask
        assert stat.S_IMODE((out / "a.txt").stat().st_mode) == 0o666 & ~mask
        assert stat.S_IMODE((out / "sub" / "b.txt").stat().st_mode) == 0o666 & ~mask
        assert stat.S_IMODE(out.stat().st_mode) == 0o777 & ~mask
        assert stat.S_IMODE((out / "sub").stat().st_mode) == 0o777 & ~mask
