import gtsam
import numpy as np
import pytest

from freecap_graph.factors import keys


def test_keys_unique_and_round_trip():
    seen = set()
    for c in range(3):
        for t in (0, 1, 599, 2**31):
            k = keys.camera_key(c, t)
            assert k not in seen
            seen.add(k)
            d = keys.decode(k)
            assert (d.kind, d.c, d.t) == ("camera", c, t)
            kv = keys.camera_velocity_key(c, t)
            assert kv not in seen
            seen.add(kv)
            assert keys.decode(kv)[:2] == ("camera_velocity", c)
    for p in (0, 1, 11, 65535):
        for j in range(24):
            for t in (0, 7, 3000):
                for ctor, kind in ((keys.joint_key, "joint"), (keys.velocity_key, "velocity"),
                                   (keys.landmark_key, "landmark")):
                    k = ctor(p, j, t)
                    assert k not in seen
                    seen.add(k)
                    d = keys.decode(k)
                    assert (d.kind, d.p, d.j, d.t) == (kind, p, j, t)


def test_keys_are_gtsam_symbols():
    k = keys.joint_key(3, 5, 42)
    s = gtsam.Symbol(k)
    assert chr(s.chr()) == "l"
    assert s.index() == (3 << 40) | (5 << 32) | 42
    assert gtsam.Symbol(keys.camera_key(1, 9)).index() == (1 << 32) | 9


def test_key_range_checked():
    with pytest.raises(ValueError):
        keys.joint_key(0, 256, 0)
    with pytest.raises(ValueError):
        keys.camera_key(-1, 0)
    with pytest.raises(ValueError):
        keys.decode(gtsam.symbol("q", 1))


def test_joint_key_table_matches_joint_key_and_checks_ranges():
    t = [0, 5, 17, 2**31]
    table = keys.joint_key_table(7, t)
    assert len(table) == 4 and all(len(r) == 24 for r in table)
    for i, k in enumerate(t):
        for j in range(24):
            assert table[i][j] == keys.joint_key(7, j, k)
    assert keys.joint_key_table(3, []) == []
    with pytest.raises(keys.KeyError_):
        keys.joint_key_table(2**16, [0])
    with pytest.raises(keys.KeyError_):
        keys.joint_key_table(0, [2**32])


def test_landmark_key_table_matches_landmark_key_and_checks_ranges():
    t = np.array([0, 5, 2**20])
    table = keys.landmark_key_table(4, t, 17)
    assert table == [[keys.landmark_key(4, k, int(ti)) for k in range(17)] for ti in t]
    with pytest.raises(keys.KeyError_):
        keys.landmark_key_table(4, [2**32], 17)
    with pytest.raises(keys.KeyError_):
        keys.landmark_key_table(4, [0], 257)
