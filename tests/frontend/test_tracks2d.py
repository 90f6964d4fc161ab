"""2D detection linking: re-link simulated camera observations whose ids were stripped."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from freecap_graph.frontend.lidar.evaluate import FrameHypotheses, mot_counts
from freecap_graph.frontend.tracks2d import (
    Tracks2DParams,
    link_detections,
    link_sequence,
    load_tracks2d_params,
)
from freecap_graph.io.keypoints2d import Detection2D, Keypoints2DSequence

# Stated bound: seed 0 below re-links at MOTA 0.983 with 5 id switches over 419
# detections in two cameras (people crossing and entering at the image edge).
MOTA_MIN = 0.95
MAX_ID_SWITCHES = 10


@pytest.fixture(scope="module")
def sim_cameras():
    """(timestamps_s, keypoints_px (M, F, 17, 3), track_person (M,)) per simulated camera:
    humanm3_like, 8 people, 3 s, a following and an orbiting camera, default (noisy)
    front-end stand-ins (misses, ghosts, keypoint noise)."""
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.simulate import run_simulation

    sp = load_scene_params("humanm3_like").with_overrides(persons=8, frames=30, cameras=2)
    sp = dataclasses.replace(sp, lidar=dataclasses.replace(  # the LiDAR is not used here
        sp.lidar, save_points="none", beams=16, azimuth_steps=256))
    s = run_simulation(sp, 0).session
    return [(c.people.timestamps_s, c.people.keypoints_px,
             s.ground_truth.camera_track_person[c.camera_id]) for c in s.cameras]


def _strip_and_shuffle(kp: np.ndarray, track_person: np.ndarray, rng):
    """Per frame, the detections of all tracks in random order with no track id, and the
    true person of each (-1 for a ghost)."""
    M, F = kp.shape[:2]
    frames, persons = [], []
    for f in range(F):
        dets, who = [], []
        for m in range(M):
            k = kp[m, f]
            vis = k[:, 2] > 0
            if not vis.any():
                continue
            box = np.r_[k[vis, :2].min(0), k[vis, :2].max(0)]
            dets.append(Detection2D(np.where(vis[:, None], k, 0.0), 1.0, -1, box))
            who.append(track_person[m])
        perm = rng.permutation(len(dets))
        frames.append([dets[i] for i in perm])
        persons.append(np.array([who[i] for i in perm], np.int64))
    return frames, persons


def test_relinks_simulated_camera_tracks(sim_cameras):
    rng = np.random.default_rng(0)
    hyp = []
    n_det = 0
    for c, (ts, kp, tp) in enumerate(sim_cameras):
        frames, persons = _strip_and_shuffle(kp, tp, rng)
        r = link_detections(frames, ts, "coco17", Tracks2DParams())
        n_det += r.stats.num_detections
        for tr, pp in zip(r.detection_track, persons):
            # One sequence of frames, camera after camera: track and person ids are made
            # distinct per camera (ghosts stay -1).
            sel = tr >= 0
            pc = np.where(pp >= 0, pp + 1000 * c, -1)
            hyp.append(FrameHypotheses(tr[sel] + 1000 * c, pc[sel], np.ones(sel.sum()),
                                       np.unique(pc[pc >= 0])))
    m = mot_counts(hyp)
    assert n_det > 300
    assert m.mota >= MOTA_MIN, m.as_dict()
    assert m.id_switches <= MAX_ID_SWITCHES, m.as_dict()


def test_output_holds_the_input_keypoints(sim_cameras):
    ts, kp, tp = sim_cameras[0]
    frames, _ = _strip_and_shuffle(kp, tp, np.random.default_rng(1))
    r = link_detections(frames, ts, "coco17", Tracks2DParams())
    people = r.people
    assert people.keypoints_px.shape == (len(people.track_ids), len(ts), 17, 3)
    for f, tr in enumerate(r.detection_track):
        for j, m in enumerate(tr):
            k = frames[f][j].keypoints_px
            vis = k[:, 2] > 0
            if m < 0:
                continue
            np.testing.assert_array_equal(people.keypoints_px[m, f, vis], k[vis])
            assert np.all(np.isnan(people.keypoints_px[m, f, ~vis, :2]))
        # A reported track holds at most the detections assigned to it.
        assert people.present[:, f].sum() == np.count_nonzero(tr >= 0)
    assert r.stats.num_linked == sum(int((t >= 0).sum()) for t in r.detection_track)


def _template(rng):
    """(17, 2) keypoint offsets of a person, in box heights from the box centre."""
    return np.c_[rng.uniform(-0.15, 0.15, 17), np.linspace(-0.5, 0.5, 17)]


def _synthetic_crossing(hidden_frames, n_frames=40):
    """Person A walks right (y 500, 300 px tall), B walks left (y 520, 320 px tall); their
    boxes overlap mid-way, where A's detections are missing in ``hidden_frames``."""
    rng = np.random.default_rng(0)
    tpl = [_template(rng), _template(rng)]
    frames, who = [], []
    for f in range(n_frames):
        dets, ids = [], []
        for p, (x0, vx, y, h) in enumerate([(600, 10.0, 500, 300), (1000, -10.0, 520, 320)]):
            if p == 0 and f in hidden_frames:
                continue
            c = np.array([x0 + vx * f, y])
            k = np.c_[c + tpl[p] * h + rng.normal(0, 1.0, (17, 2)), np.full(17, 0.9)]
            box = np.r_[k[:, :2].min(0), k[:, :2].max(0)]
            dets.append(Detection2D(k, 0.9, -1, box))
            ids.append(p)
        order = rng.permutation(len(dets))
        frames.append([dets[i] for i in order])
        who.append(np.array(ids)[order])
    return frames, who, np.arange(n_frames) / 30.0


def _ids_of(r, who, person):
    return [int(tr[w == person][0]) for tr, w in zip(r.detection_track, who) if
            np.any(w == person)]


def test_id_persists_through_crossing_occlusion():
    hidden = set(range(18, 23))  # A hidden behind B for 5 frames while they cross
    frames, who, ts = _synthetic_crossing(hidden)
    r = link_detections(frames, ts, "coco17", Tracks2DParams())
    assert len(set(_ids_of(r, who, 0))) == 1
    assert len(set(_ids_of(r, who, 1))) == 1
    assert _ids_of(r, who, 0)[0] != _ids_of(r, who, 1)[0]
    # Control: without coasting, A comes back under a new id.
    r0 = link_detections(frames, ts, "coco17", Tracks2DParams(max_coast_frames=0))
    assert len(set(_ids_of(r0, who, 0))) == 2


def test_empty_frames_and_boxless_detections():
    frames, _, ts = _synthetic_crossing(set())
    nan_det = Detection2D(np.zeros((17, 3)), 0.0, -1, np.full(4, np.nan))
    frames = [list(fr) for fr in frames]
    frames[5] = []  # nobody detected
    frames[10] = frames[10] + [nan_det]
    r = link_detections(frames, ts, "coco17", Tracks2DParams())
    assert r.stats.num_no_box == 1
    assert r.detection_track[10][-1] == -1
    assert len(r.detection_track[5]) == 0
    assert len(r.people.track_ids) == 2
    assert not r.people.present[:, 5].any()


def test_link_sequence_matches_link_detections():
    frames, _, _ = _synthetic_crossing(set(), n_frames=12)
    seq = Keypoints2DSequence("coco17", np.arange(100, 112), tuple(tuple(f) for f in frames))
    a = link_sequence(seq, 30.0, Tracks2DParams())
    b = link_detections(frames, np.arange(100, 112) / 30.0, "coco17", Tracks2DParams())
    np.testing.assert_array_equal(a.people.keypoints_px, b.people.keypoints_px)
    np.testing.assert_allclose(a.people.timestamps_s, np.arange(100, 112) / 30.0)


def test_bad_input_rejected():
    frames, _, ts = _synthetic_crossing(set(), n_frames=5)
    with pytest.raises(ValueError, match="timestamps_s"):
        link_detections(frames, ts[:4], "coco17", Tracks2DParams())
    with pytest.raises(ValueError, match="increasing"):
        link_detections(frames, ts[::-1], "coco17", Tracks2DParams())
    with pytest.raises(ValueError, match="keypoints"):
        link_detections(frames, ts, "openpose_body25", Tracks2DParams())
    assert load_tracks2d_params() == Tracks2DParams()
    assert load_tracks2d_params({"max_coast_frames": 3}).max_coast_frames == 3


@pytest.mark.parametrize("key, value", [("min_common_keypoints", 0), ("confirm_hits", 0),
                                        ("gate_growth_frac_per_s", -1.0),
                                        ("max_size_ratio", 0.5), ("meas_sigma_frac", 0.0)])
def test_params_out_of_range_name_the_field(tmp_path, key, value):
    from freecap_graph.io.errors import InputError

    path = tmp_path / "t.yaml"
    path.write_text(f"{key}: {value}\n")
    with pytest.raises(InputError) as e:
        load_tracks2d_params(path)
    assert (e.value.path, e.value.field) == (str(path), key)
    assert e.value.reason.startswith("must be")
