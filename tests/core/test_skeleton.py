import numpy as np
import pytest

from freecap_graph.core import skeleton as sk


def test_smpl24_tree():
    assert sk.SMPL24.num_joints == 24
    assert sk.SMPL24.parents[0] == -1
    assert all(p < c for c, p in enumerate(sk.SMPL24.parents) if p >= 0)
    assert len(sk.SMPL24.bones) == 23
    assert sk.SMPL24.joint_names[sk.SMPL24.parents[sk.SMPL24.index("left_wrist")]] == "left_elbow"


@pytest.mark.parametrize("name,n", [("coco17", 17), ("blazepose33", 33), ("openpose_body25", 25)])
def test_sizes_and_flip(name, n):
    s = sk.get_convention(name)
    assert s.num_joints == n
    perm = s.flip_permutation()
    assert sorted(perm) == list(range(n))
    np.testing.assert_array_equal(perm[perm], np.arange(n))  # an involution
    for a, b in s.flip_pairs:
        assert s.joint_names[a].replace("left", "right") == s.joint_names[b]


def test_coco_to_smpl_mapping():
    src, dst = sk.mapping_to_smpl("coco17")
    assert len(src) == 12  # shoulders, elbows, wrists, hips, knees, ankles
    names = [sk.COCO17.joint_names[i] for i in src]
    assert "nose" not in names
    assert sk.SMPL24.joint_names[dst[names.index("left_hip")]] == "left_hip"
    off = sk.mapping_offset_m("coco17")
    assert off.shape == (12,) and np.all(off > 0)
    assert off[names.index("left_hip")] == pytest.approx(0.03)


def test_body25_mapping_includes_neck_and_midhip():
    src, dst = sk.mapping_to_smpl("openpose_body25")
    names = [sk.BODY25.joint_names[i] for i in src]
    assert "neck" in names and "mid_hip" in names
    assert sk.SMPL24.joint_names[dst[names.index("mid_hip")]] == "pelvis"


def test_convert_coco_to_body25_synthesises_neck():
    kp = np.arange(17 * 2, dtype=float).reshape(17, 2)
    out = sk.convert_keypoints(kp, "coco17", "openpose_body25")
    neck = out[sk.BODY25.index("neck")]
    np.testing.assert_allclose(neck, 0.5 * (kp[5] + kp[6]))
    assert np.isnan(out[sk.BODY25.index("left_heel")]).all()
    np.testing.assert_array_equal(out[sk.BODY25.index("right_knee")], kp[14])


def test_unknown_convention():
    with pytest.raises(sk.UnknownConventionError, match="unknown keypoint convention 'h36m'"):
        sk.get_convention("h36m")
