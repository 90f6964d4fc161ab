"""scripts/build_pose_bundle.py: the PoseLandmarker bundle from the mediapipe wheel's models.

Needs the [detect] extra (``make detect-setup``); skipped without mediapipe.
"""

from __future__ import annotations

import importlib.util
import zipfile
from pathlib import Path

import pytest

pytest.importorskip("mediapipe")

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "build_pose_bundle.py"


def _script():
    spec = importlib.util.spec_from_file_location("build_pose_bundle", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_bundle_holds_both_models_and_loads(tmp_path):
    mod = _script()
    out = mod.build_bundle(tmp_path / "pose.task")
    with zipfile.ZipFile(out) as z:
        assert set(z.namelist()) == {mod.BUNDLE_DETECTOR, mod.BUNDLE_LANDMARKS}
    assert mod.check_bundle(out, num_poses=2) < 30.0
