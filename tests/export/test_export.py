"""``freecap export``: BVH against an independent parser and the body model, AMASS, TUM, CSV.

The result folder is built by ``tests/export/synth.py`` from known SMPL parameters and
written by the project's own result writer.
"""

from __future__ import annotations

import csv
import json
import shutil
import subprocess

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from freecap_graph.body.model import load_body_model
from freecap_graph.cli.main import main
from freecap_graph.core.skeleton import SMPL24
from freecap_graph.export.bvh import (
    SMPL_BVH_NAMES,
    W_YUP_FROM_ZUP,
    depth_first_order,
    euler_angles_deg,
    smpl_to_bvh,
)
from freecap_graph.export.exporter import export_result
from freecap_graph.export.result import read_amass, read_result
from freecap_graph.io.errors import InputError
from freecap_graph.pipeline.outputs import read_tum
from tests.export.synth import LIDAR_HZ, TRACK_IDS, make_scene, write_result_dir


@pytest.fixture(scope="module")
def model():
    return load_body_model("anny24")


@pytest.fixture(scope="module")
def scene(model, tmp_path_factory):
    return make_scene(model, tmp_path_factory.mktemp("clips"))


@pytest.fixture(scope="module")
def result_dir(scene, tmp_path_factory):
    """Track 3 has an SMPL fit (amass.npz), track 5 joint positions only."""
    return write_result_dir(scene, tmp_path_factory.mktemp("res") / "res", with_amass=(3,))


# --- BVH ----------------------------------------------------------------------------------

def test_bvh_matches_body_model_through_bvhio(result_dir, scene, model, tmp_path):
    import bvhio  # independent reference parser (dev dependency)

    rc = main(["-q", "export", str(result_dir), "--format", "bvh", "--out", str(tmp_path)])
    assert rc == 0
    path = tmp_path / "track_3.bvh"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["track_3.bvh"]

    container = bvhio.readAsBvh(str(path))
    assert container.FrameTime == pytest.approx(1.0 / LIDAR_HZ, abs=1e-9)
    assert container.FrameCount == scene.joints_w.shape[1]
    root = bvhio.readAsHierarchy(str(path))
    layout = root.layout()
    names = [j.Name for j, _, _ in layout]
    assert len(names) == 24 and names[0] == "Pelvis"
    assert sorted(names) == sorted(SMPL_BVH_NAMES)
    smpl_index = [SMPL_BVH_NAMES.index(n) for n in names]

    a = scene.amass[3]
    ref = model.forward(a["poses"].reshape(-1, 24, 3), a["betas"], a["trans"],
                        return_vertices=False).joints  # z-up world
    assert np.ptp(ref[:, 0], axis=0).max() > 0.3  # the person moves: a real test of trans
    for f in range(container.FrameCount):
        root.loadPose(f)
        bvh_world = np.array([list(j.PositionWorld) for j, _, _ in layout], dtype=np.float64)
        world = bvh_world @ W_YUP_FROM_ZUP  # y-up BVH world -> z-up world
        err = np.linalg.norm(world - ref[f, smpl_index], axis=-1)
        assert err.max() < 1e-3, f"frame {f}: {err.max() * 1e3:.3f} mm"


def test_bvh_rest_offsets_are_the_model_rest_bones(result_dir, scene, model, tmp_path):
    from freecap_graph.io.bvh import read_bvh

    export_result(read_result(result_dir), "bvh", tmp_path)
    m = read_bvh(tmp_path / "track_3.bvh")
    rest = model.rest_joints(scene.amass[3]["betas"])
    order = depth_first_order()
    par = np.asarray(SMPL24.parents)
    want = np.array([rest[j] - rest[par[j]] if par[j] >= 0 else np.zeros(3) for j in order])
    np.testing.assert_allclose(m.offsets, want, atol=1e-6)
    assert m.channels[0][:3] == ("Xposition", "Yposition", "Zposition")
    assert all(len(c) == 3 and all(x.endswith("rotation") for x in c) for c in m.channels[1:])
    # every leaf joint ends in an End Site
    leaves = {SMPL_BVH_NAMES.index(n) for n in ("Head", "L_Foot", "R_Foot", "L_Hand", "R_Hand")}
    assert {order[j] for j in m.end_site_parents} == leaves


def test_bvh_with_no_smpl_fit_exits_2_with_one_line(scene, tmp_path, capsys):
    res = write_result_dir(scene, tmp_path / "res", with_amass=())
    rc = main(["-q", "export", str(res), "--format", "bvh", "--out", str(tmp_path / "o")])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no SMPL fit" in err and "--format csv" in err
    assert not list((tmp_path / "o").glob("*.bvh"))


def test_euler_order_avoids_gimbal_lock_and_reproduces_rotations():
    # A yaw sweep through +-180 deg with 89 deg of pitch about x: ZXY would sit at its
    # singularity; the chosen order must not, and the angles must give back the matrices.
    t = np.linspace(0, 1, 50)
    R = (Rotation.from_euler("y", 400 * t[:, None], degrees=True)
         * Rotation.from_euler("x", 89.0, degrees=True)).as_matrix()
    seq, ang = euler_angles_deg(R)
    assert seq[1] != "X"
    assert np.max(np.abs(ang[:, 1])) < 60.0
    back = Rotation.from_euler(seq, ang, degrees=True).as_matrix()
    np.testing.assert_allclose(back, R, atol=1e-9)
    assert np.max(np.abs(np.diff(ang, axis=0))) < 20.0  # unwrapped: no 360 deg jumps


def test_smpl_to_bvh_rejects_bad_shapes():
    with pytest.raises(ValueError, match="theta_w"):
        smpl_to_bvh(np.zeros((2, 23, 3)), np.zeros((2, 3)), np.zeros((24, 3)), 30.0)
    with pytest.raises(ValueError, match="fps"):
        smpl_to_bvh(np.zeros((2, 24, 3)), np.zeros((2, 3)), np.zeros((24, 3)), 0.0)


# --- AMASS ------------------------------------------------------------------------------

def test_amass_is_validated_and_copied(result_dir, scene, tmp_path):
    summary = export_result(read_result(result_dir), "amass", tmp_path)
    assert [p.name for p in summary.files] == ["track_3_poses.npz"]
    assert any("track 5" in s for s in summary.skipped)
    assert (tmp_path / "track_3_poses.npz").read_bytes() == \
        (result_dir / "people/track_3/amass.npz").read_bytes()
    a = read_amass(tmp_path / "track_3_poses.npz")
    np.testing.assert_array_equal(a.poses.reshape(-1, 72), scene.amass[3]["poses"])
    assert a.fps == LIDAR_HZ and a.model == "anny24" and a.gender == "neutral"


def test_amass_with_a_bad_key_is_an_input_error(result_dir, tmp_path):
    bad = tmp_path / "amass.npz"
    with np.load(result_dir / "people/track_3/amass.npz") as z:
        arrays = {k: z[k] for k in z.files}
    arrays["poses"] = arrays["poses"][:, :69]
    np.savez(bad, **arrays)
    with pytest.raises(InputError, match=r"poses: expected shape \(\*, 72\)"):
        read_amass(bad)
    arrays = {k: v for k, v in arrays.items() if k not in ("poses", "mocap_framerate")}
    arrays["poses"] = np.zeros((len(arrays["trans"]), 72))
    np.savez(bad, **arrays)
    with pytest.raises(InputError, match="mocap_framerate: missing"):
        read_amass(bad)


# --- TUM and CSV --------------------------------------------------------------------------

def test_tum_files_are_copied_and_readable(result_dir, tmp_path):
    rc = main(["-q", "export", str(result_dir), "--format", "tum", "--out", str(tmp_path)])
    assert rc == 0
    result = read_result(result_dir)
    for cam in result.cameras:
        t, wTc = read_tum(tmp_path / f"{cam.camera_id}.tum")
        v = cam.trajectory.valid
        assert len(t) == v.sum() == len(v) - 1
        np.testing.assert_allclose(t, cam.lidar_times_s[v], atol=1e-6)
        np.testing.assert_allclose(wTc, cam.trajectory.wTc[v], atol=1e-6)


def test_csv_round_trips_joints_and_camera_poses(result_dir, tmp_path):
    export_result(read_result(result_dir), "csv", tmp_path)
    result = read_result(result_dir)
    names = {n: j for j, n in enumerate(SMPL24.joint_names)}
    for person in result.people:
        with open(tmp_path / f"track_{person.track_id}_joints.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        assert len(rows) == person.valid.sum() * 24
        back = np.full_like(person.joints_w, np.nan)
        for r in rows:
            back[int(r["frame"]), names[r["joint"]]] = [float(r[k]) for k in ("x_m", "y_m", "z_m")]
            assert float(r["time_s"]) == pytest.approx(person.timestamps_s[int(r["frame"])],
                                                       abs=1e-6)
        np.testing.assert_allclose(back, person.joints_w, atol=1e-6)
    for cam in result.cameras:
        with open(tmp_path / f"camera_{cam.camera_id}.csv", newline="") as fh:
            rows = list(csv.DictReader(fh))
        v = np.flatnonzero(cam.trajectory.valid)
        assert [int(r["frame"]) for r in rows] == v.tolist()
        for r, i in zip(rows, v):
            q = [float(r[k]) for k in ("qx", "qy", "qz", "qw")]
            np.testing.assert_allclose(Rotation.from_quat(q).as_matrix(),
                                       cam.trajectory.wTc[i, :3, :3], atol=1e-8)
            assert float(r["time_s"]) - float(r["camera_time_s"]) == pytest.approx(
                cam.time_offset_s, abs=2e-6)


def test_incomplete_result_without_manifest_exits_2(result_dir, tmp_path, capsys):
    (tmp_path / "people").mkdir()
    rc = main(["-q", "export", str(tmp_path), "--format", "csv"])
    assert rc == 2
    assert "result.json" in capsys.readouterr().err


def test_reader_lists_people_and_cameras(result_dir):
    r = read_result(result_dir)
    assert [p.track_id for p in r.people] == list(TRACK_IDS)
    assert [p.amass_path is not None for p in r.people] == [True, False]
    assert [c.camera_id for c in r.cameras] == ["cam0", "cam1"]
    assert r.associations["cam0"][0].lidar_track == 3


_BLENDER_SCRIPT = r'''
import builtins, json, sys
import bpy
# Debian's Blender 3.4 runs on Python 3.11, whose open() refuses the 'U' mode its BVH
# importer passes; strip it (the importer itself is unchanged).
_open = builtins.open
builtins.open = lambda f, mode="r", *a, **k: _open(f, mode.replace("U", ""), *a, **k)
path, out = sys.argv[sys.argv.index("--") + 1:][:2]
bpy.ops.wm.read_factory_settings(use_empty=True)
res = bpy.ops.import_anim.bvh(filepath=path, axis_forward="-Z", axis_up="Y", global_scale=1.0,
                              update_scene_fps=True)
arm = [o for o in bpy.context.scene.objects if o.type == "ARMATURE"][0]
scene = bpy.context.scene
names = [b.name for b in arm.pose.bones]
pos = []
for f in range(1, int(sys.argv[-1]) + 1):
    scene.frame_set(f)
    pos.append([list(arm.matrix_world @ arm.pose.bones[n].head) for n in names])
json.dump({"result": list(res), "names": names, "fps": scene.render.fps / scene.render.fps_base,
           "pos": pos}, open(out, "w"))
'''


@pytest.mark.skipif(shutil.which("blender") is None, reason="needs a blender binary")
def test_bvh_imports_into_blender(result_dir, scene, model, tmp_path):
    """Blender's own BVH importer, default axes (Forward -Z, Up Y), gives back the world
    joints (z up) of the body model."""
    export_result(read_result(result_dir), "bvh", tmp_path)
    script = tmp_path / "import.py"
    script.write_text(_BLENDER_SCRIPT)
    T = scene.joints_w.shape[1]
    out = tmp_path / "blender.json"
    subprocess.run(["blender", "-b", "--factory-startup", "--python", str(script), "--",
                    str(tmp_path / "track_3.bvh"), str(out), str(T)],
                   check=True, capture_output=True, timeout=120)
    d = json.loads(out.read_text())
    assert d["result"] == ["FINISHED"] and len(d["names"]) == 24
    assert d["fps"] == pytest.approx(LIDAR_HZ)
    a = scene.amass[3]
    ref = model.forward(a["poses"].reshape(-1, 24, 3), a["betas"], a["trans"],
                        return_vertices=False).joints
    idx = [SMPL_BVH_NAMES.index(n) for n in d["names"]]
    err = np.linalg.norm(np.array(d["pos"]) - ref[:, idx], axis=-1)
    assert err.max() < 1e-3
