"""freecap_graph must not import torch (torch stays inside learned/)."""

import pkgutil
import subprocess
import sys

import freecap_graph


def test_importing_freecap_graph_does_not_import_torch():
    mods = [m.name for m in pkgutil.walk_packages(freecap_graph.__path__, "freecap_graph.")]
    code = ("import importlib, sys\n"
            f"for m in {mods!r}:\n"
            "    importlib.import_module(m)\n"
            "print('torch' in sys.modules)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"
    assert len(mods) > 3
