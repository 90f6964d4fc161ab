"""BVH reader, writer and forward kinematics."""

from __future__ import annotations

import numpy as np
import pytest

from freecap_graph.core.types import ShapeError
from freecap_graph.io.bvh import BvhMotion, read_bvh, write_bvh
from freecap_graph.io.errors import InputError

# A 4-level test skeleton with mixed channel orders, a channel subset, a 0-channel joint
# and a 6-channel joint in mid-chain: (name, parent, offset, channels).
_JOINTS = [
    ("hips", -1, (0.5, 1.0, -0.3),
     ("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation")),
    ("spine", 0, (0.0, 10.0, 0.0), ("Xrotation", "Yrotation", "Zrotation")),
    ("chest", 1, (0.0, 8.0, 1.0), ("Zrotation", "Xrotation", "Yrotation")),
    ("neck", 2, (0.0, 6.0, -0.5), ("Yrotation", "Xrotation", "Zrotation")),
    ("l_arm", 2, (4.0, 5.0, 0.0),
     ("Xrotation", "Yrotation", "Zrotation", "Xposition", "Yposition", "Zposition")),
    ("l_forearm", 4, (6.0, 0.0, 0.0), ("Yrotation",)),
    ("l_hand", 5, (5.0, 0.0, 0.5), ()),
    ("l_leg", 0, (2.0, -1.0, 0.0), ("Xrotation", "Yrotation", "Zrotation")),
    ("l_knee", 7, (0.0, -9.0, 0.3), ("Zrotation", "Yrotation", "Xrotation")),
    ("l_foot", 8, (0.0, -9.0, 0.0), ("Zrotation", "Xrotation")),
]
_END_SITES = {3: (0.0, 3.0, 0.0), 6: (2.0, 0.0, 0.0), 9: (0.0, 0.0, 4.0)}


def _random_motion(rng: np.random.Generator, frames: int) -> np.ndarray:
    cols = []
    for _, _, offset, channels in _JOINTS:
        for ch in channels:
            if ch.endswith("rotation"):
                cols.append(rng.uniform(-180.0, 180.0, frames))
            else:
                axis = "XYZ".index(ch[0])
                cols.append(offset[axis] + rng.normal(0.0, 2.0, frames))
    return np.stack(cols, axis=1)


def _bvh_text(motion: np.ndarray, frame_time: float = 0.0333333) -> str:
    """Write the test skeleton by hand (independently of ``write_bvh``)."""
    lines = ["HIERARCHY"]

    def block(j: int, depth: int) -> None:
        name, parent, offset, channels = _JOINTS[j]
        ind = "  " * depth
        lines.append(f"{ind}{'ROOT' if parent < 0 else 'JOINT'} {name}")
        lines.append(f"{ind}{{")
        lines.append(f"{ind}  OFFSET {offset[0]:.6f} {offset[1]:.6f} {offset[2]:.6f}")
        lines.append(f"{ind}  CHANNELS {len(channels)} {' '.join(channels)}".rstrip())
        for c, (_, p, _, _) in enumerate(_JOINTS):
            if p == j:
                block(c, depth + 1)
        if j in _END_SITES:
            e = _END_SITES[j]
            lines.extend([f"{ind}  End Site", f"{ind}  {{", f"{ind}    OFFSET {e[0]} {e[1]} {e[2]}",
                          f"{ind}  }}"])
        lines.append(f"{ind}}}")

    block(0, 0)
    lines += ["MOTION", f"Frames: {motion.shape[0]}", f"Frame Time: {frame_time}"]
    lines += [" ".join(f"{v:.9f}" for v in row) for row in motion]
    return "\n".join(lines) + "\n"


@pytest.fixture
def bvh_file(tmp_path):
    rng = np.random.default_rng(7)
    motion = _random_motion(rng, 12)
    path = tmp_path / "test.bvh"
    path.write_text(_bvh_text(motion))
    return path, np.round(motion, 9)


def test_reads_hierarchy_and_motion(bvh_file):
    path, motion = bvh_file
    m = read_bvh(path)
    assert m.joint_names == tuple(j[0] for j in _JOINTS)
    np.testing.assert_array_equal(m.parents, [j[1] for j in _JOINTS])
    np.testing.assert_allclose(m.offsets, [j[2] for j in _JOINTS])
    assert m.channels == tuple(j[3] for j in _JOINTS)
    assert m.frame_time_s == pytest.approx(0.0333333)
    np.testing.assert_allclose(m.motion, motion, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(m.end_site_parents, sorted(_END_SITES))
    np.testing.assert_allclose(m.end_site_offsets, [_END_SITES[k] for k in sorted(_END_SITES)])


def test_world_positions_match_bvhio(bvh_file):
    import bvhio  # the independent reference parser (dev dependency)

    path, _ = bvh_file
    m = read_bvh(path)
    pos, rot = m.forward_kinematics()
    root = bvhio.readAsHierarchy(str(path))
    layout = root.layout()
    assert [j.Name for j, _, _ in layout] == list(m.joint_names)
    extent = np.abs(pos).max()
    for f in range(m.num_frames):
        root.loadPose(f)
        ref = np.array([list(j.PositionWorld) for j, _, _ in layout], dtype=np.float64)
        # bvhio computes in float32 (glm.vec3): 1e-6 relative to the skeleton's extent.
        np.testing.assert_allclose(pos[f], ref, rtol=0, atol=1e-6 * extent)
    # global rotations are orthonormal with det +1
    np.testing.assert_allclose(rot @ np.swapaxes(rot, -1, -2),
                               np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0, atol=1e-12)


_TWO_JOINTS = """HIERARCHY
ROOT root
{{
  OFFSET 5 5 5
  CHANNELS {root_channels}
  JOINT child
  {{
    OFFSET 0 1 0
    CHANNELS 0
    End Site
    {{
      OFFSET 0 0 2
    }}
  }}
}}
MOTION
Frames: 1
Frame Time: 0.1
{values}
"""


def _two_joint_fk(tmp_path, root_channels: str, values: str, **kw):
    p = tmp_path / "two.bvh"
    p.write_text(_TWO_JOINTS.format(root_channels=root_channels, values=values))
    return read_bvh(p).forward_kinematics(**kw)


def test_rotation_order_is_intrinsic_in_listed_order(tmp_path):
    # R = Rz(90) @ Rx(90): Rx takes the child offset +y to +z, Rz leaves z alone.
    pos, rot = _two_joint_fk(tmp_path, "2 Zrotation Xrotation", "90 90")
    np.testing.assert_allclose(pos[0, 0], [5, 5, 5], atol=1e-12)
    np.testing.assert_allclose(pos[0, 1], [5, 5, 6], atol=1e-12)
    # The other order, Rx(90) @ Rz(90), takes +y to -x.
    pos, _ = _two_joint_fk(tmp_path, "2 Xrotation Zrotation", "90 90")
    np.testing.assert_allclose(pos[0, 1], [4, 5, 5], atol=1e-12)
    # Rz(90) alone: +x -> +y, +y -> -x.
    _, rot = _two_joint_fk(tmp_path, "1 Zrotation", "90")
    np.testing.assert_allclose(rot[0, 0], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
    np.testing.assert_allclose(rot[0, 1], rot[0, 0])


def test_position_channels_replace_offset_components(tmp_path):
    pos, _ = _two_joint_fk(tmp_path, "2 Xposition Zposition", "1 -2")
    np.testing.assert_allclose(pos[0, 0], [1, 5, -2])
    np.testing.assert_allclose(pos[0, 1], [1, 6, -2])


def test_end_sites_and_scale(tmp_path):
    pos, rot = _two_joint_fk(tmp_path, "1 Xrotation", "-90", include_end_sites=True,
                             scale=0.5)
    # Rx(-90): +y -> -z, +z -> +y; child at (5, 5, 4), end site 2 along +z -> +y.
    np.testing.assert_allclose(pos[0], 0.5 * np.array([[5, 5, 5], [5, 5, 4], [5, 7, 4]]),
                               atol=1e-12)
    assert rot.shape == (1, 3, 3, 3)
    pos_no, _ = _two_joint_fk(tmp_path, "1 Xrotation", "-90")
    assert pos_no.shape == (1, 2, 3)


def test_forward_kinematics_is_per_frame(bvh_file):
    path, _ = bvh_file
    m = read_bvh(path)
    pos, _ = m.forward_kinematics()
    single = BvhMotion(m.joint_names, m.parents, m.offsets, m.channels, m.frame_time_s,
                       m.motion[5:6], m.end_site_parents, m.end_site_offsets)
    np.testing.assert_allclose(single.forward_kinematics()[0][0], pos[5], atol=1e-12)


def test_write_read_round_trip(bvh_file, tmp_path):
    path, _ = bvh_file
    m = read_bvh(path)
    out = tmp_path / "round.bvh"
    write_bvh(out, m, decimals=10)
    m2 = read_bvh(out)
    assert m2.joint_names == m.joint_names and m2.channels == m.channels
    np.testing.assert_array_equal(m2.parents, m.parents)
    np.testing.assert_allclose(m2.motion, m.motion, atol=1e-10)
    np.testing.assert_allclose(m2.offsets, m.offsets, atol=1e-10)
    np.testing.assert_array_equal(m2.end_site_parents, m.end_site_parents)
    np.testing.assert_allclose(m2.forward_kinematics(include_end_sites=True)[0],
                               m.forward_kinematics(include_end_sites=True)[0], atol=1e-8)


def test_brace_on_header_line_and_crlf(tmp_path):
    text = ("HIERARCHY\r\nROOT a {\r\n OFFSET 0 0 0\r\n CHANNELS 1 Yrotation\r\n"
            " JOINT b {\r\n  OFFSET 1 0 0\r\n  CHANNELS 0\r\n  End Site {\r\n"
            "   OFFSET 1 0 0\r\n  }\r\n }\r\n}\r\nMOTION\r\nFrames: 2\r\n"
            "Frame Time: 0.5\r\n90\r\n0\r\n\r\n")
    p = tmp_path / "crlf.bvh"
    p.write_bytes(text.encode())
    m = read_bvh(p)
    pos, _ = m.forward_kinematics()
    np.testing.assert_allclose(pos[:, 1], [[0, 0, -1], [1, 0, 0]], atol=1e-12)


def test_motion_validation():
    with pytest.raises(ShapeError, match="depth-first"):
        # 0, 1(0), 2(1), 3(1), 4(2): joint 4 comes after its parent's subtree closed.
        BvhMotion(("a", "b", "c", "d", "e"), np.array([-1, 0, 1, 1, 2]), np.zeros((5, 3)),
                  ((),) * 5, 0.1, np.zeros((1, 0)))
    with pytest.raises(ShapeError, match="motion"):
        BvhMotion(("a",), np.array([-1]), np.zeros((1, 3)), (("Xrotation",),), 0.1,
                  np.zeros((1, 2)))


# --- malformed files: each names the line ------------------------------------------------

_GOOD = """HIERARCHY
ROOT hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT leg
  {
    OFFSET 1 -2 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 -3 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0083333
0 1 2 10 20 30 1 2 3
0 1 2 10 20 30 1 2 3
0 1 2 10 20 30 1 2 3
"""


def _lines():
    return _GOOD.splitlines()


def _with(lines):
    return "\n".join(lines) + "\n"


def _case_truncated():
    return _with(_lines()[:-1])


def _case_wrong_columns():
    ls = _lines()
    ls[19] = "0 1 2 10 20 30 1 2"
    return _with(ls)


def _case_bad_number():
    ls = _lines()
    ls[20] = "0 1 2 10 20 x30 1 2 3"
    return _with(ls)


def _case_nan():
    ls = _lines()
    ls[19] = "0 1 2 10 nan 30 1 2 3"
    return _with(ls)


def _case_too_many_rows():
    return _with(_lines() + ["0 1 2 10 20 30 1 2 3"])


def _case_no_hierarchy():
    return _with(_lines()[1:])


def _case_no_motion():
    return _with(_lines()[:15])


def _case_bad_channel():
    ls = _lines()
    ls[8] = "    CHANNELS 3 Zrotation Wrotation Xrotation"
    return _with(ls)


def _case_channel_count():
    ls = _lines()
    ls[8] = "    CHANNELS 4 Zrotation Yrotation Xrotation"
    return _with(ls)


def _case_bad_offset():
    ls = _lines()
    ls[7] = "    OFFSET 1 -2"
    return _with(ls)


def _case_unclosed():
    ls = _lines()
    del ls[14]  # the root's closing brace
    return _with(ls)


def _case_frames_not_int():
    ls = _lines()
    ls[16] = "Frames: three"
    return _with(ls)


def _case_frame_time():
    ls = _lines()
    ls[17] = "Frame Time: -0.1"
    return _with(ls)


def _case_repeated_channel():
    ls = _lines()
    ls[8] = "    CHANNELS 3 Zrotation Zrotation Xrotation"
    return _with(ls)


@pytest.mark.parametrize("make, field, reason", [
    (_case_truncated, "line 20", "truncated: 'Frames: 3' but 2 motion rows"),
    (_case_wrong_columns, "line 20", "expected 9 values, got 8"),
    (_case_bad_number, "line 21", "column 6: not a number: 'x30'"),
    (_case_nan, "line 20", "NaN/inf not allowed"),
    (_case_too_many_rows, "line 22", "too many motion rows"),
    (_case_no_hierarchy, "line 1", "expected 'HIERARCHY'"),
    (_case_no_motion, "line 15", "no MOTION section"),
    (_case_bad_channel, "line 9", "unknown channel 'Wrotation'"),
    (_case_channel_count, "line 9", "count says 4, 3 names follow"),
    (_case_bad_offset, "line 8", "OFFSET: expected 3 numbers, got 2"),
    (_case_unclosed, "line 15", "hierarchy ends early"),
    (_case_frames_not_int, "line 17", "Frames: expected a non-negative integer"),
    (_case_frame_time, "line 18", "Frame Time: expected a positive number"),
    (_case_repeated_channel, "line 9", "repeated channel"),
], ids=lambda x: getattr(x, "__name__", None))
def test_malformed_files_raise_input_error_with_line(tmp_path, make, field, reason):
    p = tmp_path / "bad.bvh"
    p.write_text(make())
    with pytest.raises(InputError) as ei:
        read_bvh(p)
    e = ei.value
    assert e.path == str(p)
    assert e.field == field, str(e)
    assert reason in e.reason, str(e)
    assert str(e) == f"{p}: {field}: {e.reason}"


def test_good_file_reads(tmp_path):
    p = tmp_path / "good.bvh"
    p.write_text(_GOOD)
    m = read_bvh(p)
    assert m.num_frames == 3 and m.num_joints == 2 and m.motion.shape == (3, 9)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="file not found"):
        read_bvh(tmp_path / "nope.bvh")


def test_empty_file(tmp_path):
    p = tmp_path / "empty.bvh"
    p.write_text("\n\n")
    with pytest.raises(InputError, match="empty file"):
        read_bvh(p)


def test_input_error_pickles_with_its_fields(tmp_path):
    import pickle

    p = tmp_path / "bad.bvh"
    p.write_text(_case_truncated())
    with pytest.raises(InputError) as ei:
        read_bvh(p)
    e = pickle.loads(pickle.dumps(ei.value))  # e.g. raised in a worker process
    assert isinstance(e, ValueError)
    assert (e.path, e.field, e.reason) == (ei.value.path, ei.value.field, ei.value.reason)
    assert str(e) == str(ei.value)
