"""Camera statuses (ok / degraded / dropped, with reasons), the drop rule and the tracks'
association confidences, from a result's trajectories and associations."""

from __future__ import annotations

import numpy as np
import pytest

from freecap_graph.core.types import Association, CameraTrajectory
from freecap_graph.evaluation.quality import (
    QualityParams,
    camera_quality,
    cameras_quality,
    drop_reasons,
    median_path,
    track_confidences,
)

RATE_HZ = 30.0


def _walk(n: int, valid_frac: float = 1.0, spikes: int = 0) -> CameraTrajectory:
    """A camera carried along x at 1 m/s, 1.6 m high, turning slowly; the first
    ``valid_frac`` of its frames valid; ``spikes`` single frames 3 m too high."""
    t = np.arange(n) / RATE_HZ
    a = np.linspace(0.0, 1.0, n)
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 0, 3], T[:, 2, 3] = t, 1.6
    c, s = np.cos(a), np.sin(a)
    T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s, s, c
    for k in range(spikes):
        T[(k + 1) * n // (spikes + 1), 2, 3] += 3.0
    valid = np.arange(n) < int(round(valid_frac * n))
    return CameraTrajectory(t, T, valid)


def _a(conf: float, lid: int = 0, cid: int = 0) -> Association:
    return Association(lid, cid, 0.05, conf)


def test_a_good_camera_is_ok():
    q = camera_quality("cam0", _walk(150), (_a(1.0), _a(0.3, 1, 1)))
    assert q.status == "ok" and q.reasons == ()
    assert q.valid_frac == 1.0 and q.confidence == 1.0 and q.associations == 2
    assert q.line() == "cam0: ok"


def test_each_rule_degrades_with_its_reason():
    few = camera_quality("c", _walk(150, valid_frac=0.3), (_a(1.0),))
    assert few.status == "degraded" and len(few.reasons) == 1
    assert few.reasons[0].startswith("too few valid frames (45 of 150")
    weak = camera_quality("c", _walk(150), (_a(0.05), _a(0.1, 1, 1)))
    assert weak.status == "degraded"
    assert weak.reasons == ("low association confidence (best 0.10 < 0.5)",)
    none = camera_quality("c", _walk(150), ())
    assert none.reasons == ("no association",) and none.confidence == 0.0
    jump = _walk(150)
    jump.wTc[75:, 0, 3] += 6.0
    bad = camera_quality("c", jump, (_a(1.0),))
    assert bad.status == "degraded" and bad.plausible is False
    assert bad.reasons[0].startswith("implausible path: peak speed")
    # all at once, in a fixed order
    allr = camera_quality("c", _walk(150, valid_frac=0.3), (_a(0.05),))
    assert [r.split(" ")[0] for r in allr.reasons] == ["too", "low"]
    assert "degraded (too few valid frames" in allr.line()


def test_thresholds_come_from_the_params():
    p = QualityParams(min_valid_frac=0.2, min_confidence=0.01)
    q = camera_quality("c", _walk(150, valid_frac=0.3), (_a(0.05),), p)
    assert q.status == "ok"
    with pytest.raises(ValueError, match="min_confidence"):
        QualityParams(min_confidence=1.5)


def test_a_dropped_camera_keeps_its_reasons_and_has_no_figures():
    qs = cameras_quality(["cam0", "cam1"], {"cam0": _walk(150)}, {"cam0": (_a(1.0),)},
                         dropped={"cam1": ("every association below confidence 0.2",)})
    assert [q.status for q in qs] == ["ok", "dropped"]
    d = qs[1]
    assert d.reasons == ("every association below confidence 0.2",)
    assert np.isnan(d.valid_frac) and np.isnan(d.confidence) and d.plausible is None
    assert d.as_dict()["status"] == "dropped"
    # a camera of the session that the result does not have at all
    assert camera_quality("cam2", None, ()).reasons == ("not solved",)


def test_drop_rule_fires_on_all_low_confidence_associations_only():
    p = QualityParams()
    assert drop_reasons(_walk(150), (_a(0.05), _a(0.19)), p) == (
        "every association below confidence 0.2 (best 0.19)",)
    assert drop_reasons(_walk(150), (_a(0.05), _a(0.9)), p) == ()
    assert drop_reasons(_walk(150), (), p) == ()            # no association: kept
    off = QualityParams(drop_cameras=False)
    assert drop_reasons(_walk(150), (_a(0.05),), off) == ()


def test_pcm_path_rule_is_off_by_default_and_ignores_single_outlier_frames():
    far = _walk(150)
    far.wTc[75:, 0, 3] += 6.0                                 # a 6 m jump that stays
    assert drop_reasons(far, (_a(1.0),)) == ()                # off by default
    on = QualityParams(drop_implausible_pcm_path=True)
    assert drop_reasons(far, (_a(1.0),), on)[0].startswith("implausible PCM path: peak")
    spiky = _walk(150, spikes=3)                              # PnP outlier frames
    assert drop_reasons(spiky, (_a(1.0),), on) == ()
    assert drop_reasons(spiky, (_a(1.0),), QualityParams(
        drop_implausible_pcm_path=True, pcm_path_median_s=0.0))[0].endswith("(over 2 m)")


def test_median_path_removes_spikes_and_keeps_valid_frames_only():
    tr = _walk(90, valid_frac=0.5, spikes=1)
    m = median_path(tr, 1.0)
    assert len(m.timestamps_s) == 45 and m.valid.all()
    np.testing.assert_allclose(m.wTc[:, 2, 3], 1.6)
    np.testing.assert_array_equal(m.wTc[:, :3, :3], tr.wTc[:45, :3, :3])


def test_track_confidences_per_camera():
    assoc = {"cam0": (_a(0.9, 0, 0), _a(0.4, 0, 3), _a(1.0, 2, 1)), "cam1": (_a(0.05, 0, 0),)}
    assert track_confidences(assoc) == {0: {"cam0": 0.9, "cam1": 0.05}, 2: {"cam0": 1.0}}
