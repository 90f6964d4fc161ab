"""Fuzzing ``freecap validate`` on mutated sessions: exit 0, or exit 2 with one error line
on stderr, never a traceback (in process for the hypothesis examples, in a subprocess for
a fixed sample)."""

from __future__ import annotations

import contextlib
import copy
import io
import subprocess
import sys

import numpy as np
import yaml
from hypothesis import given
from hypothesis import strategies as st

from freecap_graph.cli.main import main
from tests.fuzz.helpers import (
    DELETE,
    fuzz_settings,
    leaf_paths,
    npy_claiming,
    scratch_dir,
    set_path,
)
from tests.fuzz.test_fuzz_session import EDITS, NPZ_KEYS, _copy, _rewrite, arrays

PREFIX = "freecap validate: error: "


def _validate_in_process(d) -> tuple[int, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["-q", "validate", str(d)])
    return rc, err.getvalue()


def _assert_clean_exit(rc: int, stderr: str) -> None:
    assert "Traceback" not in stderr, stderr
    if rc == 0:
        return
    assert rc == 2, (rc, stderr)
    errors = [ln for ln in stderr.splitlines() if ln.startswith(PREFIX)]
    assert len(errors) == 1 and stderr.rstrip("\n").endswith(errors[0]), stderr


@fuzz_settings(30)
@given(edits=EDITS)
def test_validate_mutated_manifest(edits):
    with scratch_dir() as scratch:
        d = _copy(scratch)
        m = yaml.safe_load((d / "session.yaml").read_text())
        for path, value in edits:
            if path in leaf_paths(m):
                set_path(m, path, value if value is DELETE else copy.deepcopy(value))
        (d / "session.yaml").write_text(yaml.safe_dump(m, allow_unicode=True))
        _assert_clean_exit(*_validate_in_process(d))


@fuzz_settings(30)
@given(file_key=st.sampled_from(NPZ_KEYS), new=arrays())
def test_validate_mutated_arrays(file_key, new):
    rel, key = file_key
    with scratch_dir() as scratch:
        d = _copy(scratch)
        _rewrite(d / rel, key, new)
        _assert_clean_exit(*_validate_in_process(d))


def _sample_sessions(root):
    """Mutated sessions, one per class of crash the fuzzers found (a PyYAML ValueError,
    a numpy MemoryError)."""
    out = []
    for name, mutate in [
        ("yaml_date", lambda d: (d / "session.yaml").write_text(
            (d / "session.yaml").read_text().replace("name: random", "name: 2001-02-30"))),
        ("huge_npy_header", lambda d: _replace_member(d / "cameras/cam0.npz", "body_pose",
                                                      npy_claiming((10**11, 3), "<f8"))),
    ]:
        d = _copy(root / name)
        mutate(d)
        out.append(d)
    return out


def _replace_member(path, key, raw: bytes):
    import zipfile

    with np.load(path) as z:
        arrs = {k: z[k] for k in z.files if k != key}
    with zipfile.ZipFile(path, "w") as zf:
        for k, a in arrs.items():
            with zf.open(f"{k}.npy", "w") as f:
                np.lib.format.write_array(f, a, allow_pickle=False)
        zf.writestr(f"{key}.npy", raw)


def test_validate_subprocess_sample():
    """The real command line, in its own process: exit 2 and one stderr line each."""
    with scratch_dir() as root:
        for name in ("yaml_date", "huge_npy_header"):
            (root / name).mkdir()
        for d in _sample_sessions(root):
            p = subprocess.run([sys.executable, "-m", "freecap_graph.cli.main", "-q",
                                "validate", str(d)], capture_output=True, text=True,
                               timeout=120)
            assert p.returncode == 2, (d, p.returncode, p.stderr)
            _assert_clean_exit(p.returncode, p.stderr)
