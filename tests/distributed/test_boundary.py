"""Distributed code stays outside the algorithms: only ``freecap_graph/distributed`` names
Dask, ``chunked`` not even there, and importing the pipeline loads no Dask."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import freecap_graph

ROOT = Path(freecap_graph.__file__).parent
DASK = ("dask", "distributed")


def _imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_only_the_distributed_package_imports_dask():
    offenders = []
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT)
        inside = rel.parts[0] == "distributed"
        if not inside and _imported_roots(path) & set(DASK):
            offenders.append(str(rel))
    assert offenders == []
    assert _imported_roots(ROOT / "distributed" / "batch.py") & set(DASK)  # the scan sees it


def test_importing_the_pipeline_loads_no_dask():
    mods = ["freecap_graph.pipeline.stages", "freecap_graph.offline.solve",
            "freecap_graph.offline.chunked", "freecap_graph.distributed.batch",
            "freecap_graph.cli.cmd_batch"]
    code = ("import importlib, sys\n"
            f"for m in {mods!r}:\n"
            "    importlib.import_module(m)\n"
            f"print(sorted(m for m in sys.modules if m.split('.')[0] in {DASK!r}))\n")
    r = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"
