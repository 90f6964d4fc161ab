"""``freecap`` starts in an environment without the graph (gtsam) or the other heavy stages.

The detector may run in a lean venv: ``--help`` must list every command there, and a
command whose stage cannot be imported must say which package is missing (exit 2), never
crash with a traceback.
"""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from freecap_graph.cli.main import add_unavailable, is_third_party_missing

# Packages a detector-only venv lacks; the CLI must start without any of them.
HEAVY = ("gtsam", "torch", "rerun", "dask", "distributed", "trimesh", "embreex", "filterpy",
         "matplotlib", "rosbags", "av", "safetensors")


def _run_cli(argv: list[str], blocked: tuple[str, ...]) -> subprocess.CompletedProcess:
    code = ("import sys\n"
            f"for m in {list(blocked)!r}: sys.modules[m] = None\n"
            "from freecap_graph.cli.main import main\n"
            f"sys.exit(main({argv!r}))\n")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)


@pytest.mark.parametrize("blocked", [("gtsam",), HEAVY], ids=["no-gtsam", "no-heavy"])
def test_help_starts_and_lists_detect2d(blocked):
    r = _run_cli(["--help"], blocked)
    assert r.returncode == 0, r.stderr
    assert "Traceback" not in r.stderr
    for name in ("detect2d", "run", "bench", "simulate"):
        assert f"    {name}" in r.stdout


def test_detect2d_help_starts_without_gtsam():
    r = _run_cli(["detect2d", "--help"], ("gtsam",))
    assert r.returncode == 0, r.stderr
    assert "--out" in r.stdout


def test_bench_batch_without_gtsam_names_the_missing_package():
    r = _run_cli(["bench", "--help"], ("gtsam",))
    assert r.returncode == 0, r.stderr
    assert "unavailable here: needs gtsam" in r.stdout
    r = _run_cli(["bench", "batch", "--sessions", "x"], ("gtsam",))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "freecap bench batch" in lines[0] and "'gtsam'" in lines[0]


def test_add_unavailable_takes_any_arguments():
    parser = argparse.ArgumentParser(prog="freecap")
    sub = parser.add_subparsers(dest="command")
    add_unavailable(sub, "view", "rerun")
    args = parser.parse_args(["view", "--help", "result", "-x"])
    assert args.rest == ["--help", "result", "-x"]
    assert args.func(args) == 2


def test_third_party_missing_tells_packages_apart():
    assert is_third_party_missing(ModuleNotFoundError("x", name="gtsam"))
    assert is_third_party_missing(ModuleNotFoundError("x", name="rerun.blueprint"))
    assert not is_third_party_missing(ModuleNotFoundError("x", name="freecap_graph.io.nope"))
    assert not is_third_party_missing(ModuleNotFoundError("x", name=None))
