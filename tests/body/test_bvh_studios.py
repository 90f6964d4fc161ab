"""BVH files from other studios: joint names by words, a root above the hips, End Sites for
a missing Head or toes, length units, an explicit joint map and the failure message.

Every file is a small hand-written hierarchy (a 1.69 m body in a T-pose, a few frames)
written by the test. One motion drives all of them, so a renamed, re-rooted, re-unitised or
trimmed skeleton must retarget to the same SMPL rotations as the CMU-named original.
"""

from __future__ import annotations

import numpy as np
import pytest

from freecap_graph.body.bvh_mapping import JointKey, joint_key, read_joint_map
from freecap_graph.body.model import load_body_model
from freecap_graph.body.retarget import retarget_bvh
from freecap_graph.cli.main import main
from freecap_graph.core.skeleton import SMPL24
from freecap_graph.io.bvh import BvhMotion, write_bvh
from freecap_graph.io.errors import InputError

J = {n: i for i, n in enumerate(SMPL24.joint_names)}

# (role, parent role, offset in cm): y-up, facing +z, the body's left on +x. "l"/"r" roles
# are mirrored in x. End Sites: the toes, the head top and the finger tips.
_CENTRE = [
    ("hips", None, (0, 95, 0)),
    ("spine", "hips", (0, 10, 0)),
    ("spine1", "spine", (0, 12, 0)),
    ("spine2", "spine1", (0, 12, 0)),
    ("neck", "spine2", (0, 15, 0)),
    ("head", "neck", (0, 10, 0)),
]
_LIMB = [
    ("upleg", "hips", (9, -5, 0)),
    ("leg", "upleg", (0, -42, 0)),
    ("foot", "leg", (0, -42, 0)),
    ("toe", "foot", (0, -6, 12)),
    ("clav", "spine2", (3, 10, 0)),
    ("arm", "clav", (14, 0, 0)),
    ("forearm", "arm", (27, 0, 0)),
    ("hand", "forearm", (25, 0, 0)),
]
_END_SITES = {"head": (0, 15, 0), "toe": (0, 0, 5), "hand": (10, 0, 0)}

# Degrees (Z, X, Y) per role and frame; the Head and toes do not turn, so that a skeleton
# whose End Site stands in for them moves alike.
_ROOT_CM = [(0, 95, 0), (5, 94, 3), (10, 93, 6), (14, 93, 9)]
_POSE_DEG = {
    1: {"lleg": (0, 40, 0), "rarm": (60, 0, 0), "spine1": (0, 15, 0), "rupleg": (0, -30, 0)},
    2: {"hips": (0, 0, 30), "lforearm": (0, 0, 40), "larm": (-50, 10, 0), "neck": (5, 10, 0)},
    3: {"lupleg": (10, -45, 5), "rleg": (0, 60, 0), "spine": (8, 0, 12), "rclav": (10, 0, 0),
        "lfoot": (0, 20, 0)},
}

# Studio styles: (centre names, limb part names, side format).
_CMU = ({"hips": "Hips", "spine": "Spine", "spine1": "Spine1", "spine2": "Spine2",
         "neck": "Neck", "head": "Head"},
        {"upleg": "UpLeg", "leg": "Leg", "foot": "Foot", "toe": "ToeBase",
         "clav": "Shoulder", "arm": "Arm", "forearm": "ForeArm", "hand": "Hand"},
        "{Side}{part}")
STYLES = {
    "cmu": _CMU,
    "mixamo": ({k: "mixamorig:" + v for k, v in _CMU[0].items()},
               {k: v for k, v in _CMU[1].items()}, "mixamorig:{Side}{part}"),
    "unity": ({"hips": "Hips", "spine": "Spine", "spine1": "Chest", "spine2": "UpperChest",
               "neck": "Neck", "head": "Head"},
              {"upleg": "UpperLeg", "leg": "LowerLeg", "foot": "Foot", "toe": "Toes",
               "clav": "Shoulder", "arm": "UpperArm", "forearm": "LowerArm", "hand": "Hand"},
              "{part}_{S}"),
    "snake": ({"hips": "pelvis", "spine": "spine_01", "spine1": "spine_02",
               "spine2": "spine_03", "neck": "neck", "head": "head"},
              {"upleg": "thigh", "leg": "shin", "foot": "foot", "toe": "toes",
               "clav": "clavicle", "arm": "upperarm", "forearm": "forearm", "hand": "hand"},
              "{s}_{part}"),
    "blender": ({"hips": "pelvis", "spine": "spine", "spine1": "spine.001", "spine2": "chest",
                 "neck": "neck", "head": "head"},
                {"upleg": "thigh", "leg": "shin", "foot": "foot", "toe": "toe",
                 "clav": "shoulder", "arm": "upper_arm", "forearm": "forearm",
                 "hand": "hand"},
                "{part}.{S}"),
    # SMPL's own rig (our BVH export): L_Foot is the toe below L_Ankle, L_Hand below L_Wrist
    "smpl": ({"hips": "Pelvis", "spine": "Spine1", "spine1": "Spine2", "spine2": "Spine3",
              "neck": "Neck", "head": "Head"},
             {"upleg": "Hip", "leg": "Knee", "foot": "Ankle", "toe": "Foot",
              "clav": "Collar", "arm": "Shoulder", "forearm": "Elbow", "hand": "Wrist"},
             "{S}_{part}"),
    "suffix_words": ({"hips": "Pelvis", "spine": "Spine", "spine1": "Spine1",
                      "spine2": "Chest", "neck": "Neck", "head": "Head"},
                     {"upleg": "Thigh", "leg": "Calf", "foot": "Foot", "toe": "Toe0",
                      "clav": "Clavicle", "arm": "UpperArm", "forearm": "Forearm",
                      "hand": "Hand"},
                     "{part}{Side}"),
}
# SMPL joint -> role that must match it (any style).
EXPECTED = {"pelvis": "hips", "spine1": "spine", "spine2": "spine1", "spine3": "spine2",
            "neck": "neck", "head": "head"}
for _s in ("l", "r"):
    _side = {"l": "left", "r": "right"}[_s]
    EXPECTED.update({f"{_side}_hip": _s + "upleg", f"{_side}_knee": _s + "leg",
                     f"{_side}_ankle": _s + "foot", f"{_side}_foot": _s + "toe",
                     f"{_side}_collar": _s + "clav", f"{_side}_shoulder": _s + "arm",
                     f"{_side}_elbow": _s + "forearm", f"{_side}_wrist": _s + "hand"})


def name_of(style, role: str) -> str:
    centre, limb, fmt = style
    if role in centre:
        return centre[role]
    side, part = role[0], limb[role[1:]]
    return fmt.format(Side={"l": "Left", "r": "Right"}[side], S=side.upper(), s=side,
                      part=part)


def skeleton(style=_CMU, *, unit_per_cm: float = 1.0, root_above: bool = False,
             no_head: bool = False, no_toes: bool = False) -> BvhMotion:
    """The hand-written body in ``style``'s names, 4 frames (the first one the rest pose).

    ``root_above`` puts a ``Root`` joint on the floor above the hips (it carries the
    translation); ``no_head``/``no_toes`` drop those joints and give their parent an End
    Site where the dropped joint was.
    """
    rows = list(_CENTRE)
    for s, sign in (("l", 1), ("r", -1)):
        rows += [(s + r, p if p in ("hips", "spine2") else s + p, (sign * o[0], o[1], o[2]))
                 for r, p, o in _LIMB]
    offset = {r: o for r, _, o in rows}
    parent = {r: p for r, p, _ in rows}
    drop = ({"head"} if no_head else set()) | ({"ltoe", "rtoe"} if no_toes else set())
    roles: list[str] = []

    def visit(role: str) -> None:  # depth-first: children follow their parent
        roles.append(role)
        for r, p, _ in rows:
            if p == role and r not in drop:
                visit(r)

    visit("hips")
    if root_above:
        roles.insert(0, "root")
        offset["root"], parent["root"], parent["hips"] = (0, 0, 0), None, "root"
    names, parents, offsets, channels, es_par, es_off = [], [], [], [], [], []
    for k, role in enumerate(roles):
        names.append("Root" if role == "root" else name_of(style, role))
        parents.append(roles.index(parent[role]) if parent[role] else -1)
        offsets.append(offset[role])
        channels.append(("Xposition", "Yposition", "Zposition") * (k == 0)
                        + ("Zrotation", "Xrotation", "Yrotation"))
        kids = [r for r in rows if r[1] == role]
        dropped = [r for r, _, _ in kids if r in drop]
        base = role[1:] if role[:1] in ("l", "r") and role[1:] in _END_SITES else role
        if dropped:
            es_par.append(k)
            es_off.append(offset[dropped[0]])
        elif not kids and base in _END_SITES:
            sign = -1 if role.startswith("r") and base != role else 1
            x, y, z = _END_SITES[base]
            es_par.append(k)
            es_off.append((sign * x, y, z))
    frames = []
    for f, root_cm in enumerate(_ROOT_CM):
        row = list(np.subtract(root_cm, offset["hips"]) if root_above else root_cm)
        for role in roles:
            row += list(_POSE_DEG.get(f, {}).get(role, (0, 0, 0)))
        frames.append(row)
    motion = np.array(frames, dtype=float)
    motion[:, :3] *= unit_per_cm
    return BvhMotion(tuple(names), np.array(parents), np.array(offsets, float) * unit_per_cm,
                     tuple(channels), 1 / 30, motion, np.array(es_par, np.int64),
                     np.array(es_off, float).reshape(-1, 3) * unit_per_cm)


@pytest.fixture(scope="module")
def model():
    return load_body_model("anny24")


@pytest.fixture(scope="module")
def reference(model, tmp_path_factory):
    path = tmp_path_factory.mktemp("ref") / "cmu.bvh"
    write_bvh(path, skeleton(), decimals=8)
    return retarget_bvh(path, model=model)


def _retarget(model, tmp_path, bvh: BvhMotion, **kw):
    path = tmp_path / "clip.bvh"
    write_bvh(path, bvh, decimals=8)
    return retarget_bvh(path, model=model, **kw)


@pytest.mark.parametrize("name, key", [
    ("LeftUpLeg", ("left", "upleg")), ("mixamorig:RightForeArm", ("right", "forearm")),
    ("UpperLeg_L", ("left", "upperleg")), ("LowerLeg_R", ("right", "lowerleg")),
    ("l_thigh", ("left", "thigh")), ("r_shin", ("right", "shin")),
    ("upper_arm.L", ("left", "upperarm")), ("Bip01 R Calf", ("right", "calf")),
    ("ThighLeft", ("left", "thigh")), ("LThigh", ("left", "thigh")),
    ("lhand", ("left", "hand")), ("LEFTUPLEG", ("left", "upleg")),
    ("Armature|Hips", (None, "hips")), ("Spine1", (None, "spine1")),
    ("LHipJoint", ("left", "hipjoint")), ("Leg", (None, "leg")), ("Root", (None, "root")),
])
def test_joint_names_reduce_to_side_and_part(name, key):
    assert joint_key(name) == JointKey(*key)


def test_reference_maps_every_role(reference):
    names = {s: reference.source_joints[J[s]] for s in EXPECTED}
    assert names == {s: name_of(_CMU, r) for s, r in EXPECTED.items()}
    assert reference.unit_name == "cm" and reference.unit_m == 0.01
    assert reference.bone_angle_error_deg < 3.0  # bones follow the BVH's (a wrong map: tens)
    assert np.abs(reference.motion.theta[1:]).max() > 0.5  # the clip does move


@pytest.mark.parametrize("style", [s for s in STYLES if s != "cmu"])
def test_studio_names_give_the_cmu_retarget(model, reference, tmp_path, style):
    res = _retarget(model, tmp_path, skeleton(STYLES[style]))
    for smpl, role in EXPECTED.items():
        assert res.source_joints[J[smpl]] == name_of(STYLES[style], role), smpl
    assert np.array_equal(res.motion.theta, reference.motion.theta)
    assert np.array_equal(res.motion.trans, reference.motion.trans)


@pytest.mark.parametrize("unit, per_cm, unit_m", [("inch", 1 / 2.54, 0.0254),
                                                  ("m", 0.01, 1.0), ("cm", 1.0, 0.01)])
def test_units_are_detected_from_the_height(model, reference, tmp_path, unit, per_cm, unit_m):
    res = _retarget(model, tmp_path, skeleton(STYLES["unity"], unit_per_cm=per_cm))
    assert res.unit_name == unit and res.unit_m == unit_m
    assert np.allclose(res.motion.theta, reference.motion.theta, atol=1e-6)
    assert np.allclose(res.motion.trans, reference.motion.trans, atol=1e-6)
    given = _retarget(model, tmp_path, skeleton(unit_per_cm=per_cm), unit_m=unit_m)
    assert given.unit_name == "given"


def test_root_above_the_hips(model, reference, tmp_path):
    bvh = skeleton(STYLES["unity"], root_above=True)
    assert bvh.joint_names[:2] == ("Root", "Hips")
    res = _retarget(model, tmp_path, bvh)
    assert res.source_joints[J["pelvis"]] == "Hips"
    assert np.allclose(res.motion.theta, reference.motion.theta, atol=1e-9)
    assert np.allclose(res.motion.trans, reference.motion.trans, atol=1e-9)


def test_root_above_unnamed_hips_is_found_from_the_legs(model, reference, tmp_path):
    """No Hips/Pelvis name at all: the pelvis is the joint above both legs, not the root."""
    style = ({**STYLES["snake"][0], "hips": "body_01"}, *STYLES["snake"][1:])
    res = _retarget(model, tmp_path, skeleton(style, root_above=True))
    assert res.source_joints[J["pelvis"]] == "body_01"
    assert np.allclose(res.motion.theta, reference.motion.theta, atol=1e-9)


def test_neck_without_head_takes_the_end_site(model, reference, tmp_path):
    bvh = skeleton(STYLES["unity"], no_head=True)
    assert "Head" not in bvh.joint_names
    res = _retarget(model, tmp_path, bvh)
    assert res.source_joints[J["head"]] == "Neck End Site"
    assert res.source_joints[J["neck"]] == "Neck"
    assert np.allclose(res.motion.theta, reference.motion.theta, atol=1e-9)


def test_no_toes_take_the_ankle_end_site(model, reference, tmp_path):
    res = _retarget(model, tmp_path, skeleton(STYLES["snake"], no_toes=True))
    assert res.source_joints[J["left_foot"]] == "l_foot End Site"
    assert np.allclose(res.motion.theta, reference.motion.theta, atol=1e-9)


_GERMAN = ({**_CMU[0], "hips": "Becken"}, {**_CMU[1], "leg": "Knie"}, "{part}_{S}")


def test_unmapped_joints_are_named_with_what_they_tried(model, tmp_path):
    with pytest.raises(InputError) as e:
        _retarget(model, tmp_path, skeleton(_GERMAN, no_head=True, root_above=True))
    msg = str(e.value)
    assert "left_knee (tried LeftLeg, LeftKnee, LeftShin, LeftLowerLeg" in msg
    assert "right_knee (tried RightLeg" in msg
    assert "--joint-map" in msg
    assert "joints not matched by name: " in msg and "Knie_L" in msg and "Knie_R" in msg
    # the joints that did map are not listed (the head is the Neck's End Site)
    assert "left_hip" not in msg and "head" not in msg and "ankle" not in msg


def test_unmapped_joints_say_which_candidates_did_not_fit(model, tmp_path):
    """Thigh and shank names swapped: the hip takes "UpLeg" (the knee joint), so "Leg" is
    found above it, not below."""
    swapped = (_CMU[0], {**_CMU[1], "upleg": "Leg", "leg": "UpLeg"}, "{part}_{S}")
    with pytest.raises(InputError) as e:
        _retarget(model, tmp_path, skeleton(swapped))
    assert "left_knee (tried LeftLeg" in str(e.value)
    assert "found Leg_L not below UpLeg_L" in str(e.value)


def test_joint_map_file(model, reference, tmp_path):
    jm = tmp_path / "map.yaml"
    jm.write_text("left_knee: Knie_L\nright_knee: Knie_R\n")
    res = _retarget(model, tmp_path, skeleton(_GERMAN), joint_map=read_joint_map(jm))
    assert res.source_joints[J["left_knee"]] == "Knie_L"
    assert res.source_joints[J["pelvis"]] == "Becken"  # found from the legs
    assert np.allclose(res.motion.theta, reference.motion.theta, atol=1e-9)
    # an explicit entry wins over the name match; an End Site can be named
    jm.write_text("head: Head End Site\n")
    top = _retarget(model, tmp_path, skeleton(), joint_map=read_joint_map(jm))
    assert top.source_joints[J["head"]] == "Head End Site"
    assert top.source_joints[J["neck"]] == "Neck" and top.source_joints[J["spine3"]] == "Spine2"


@pytest.mark.parametrize("text, field, reason", [
    ("left_knees: Knie_L\n", "left_knees", "unknown SMPL joint"),
    ("left_knee: [a, b]\n", "left_knee", "expected a BVH joint name"),
    ("- left_knee\n", "joint map", "expected a mapping"),
])
def test_bad_joint_map_files(tmp_path, text, field, reason):
    jm = tmp_path / "map.yaml"
    jm.write_text(text)
    with pytest.raises(InputError) as e:
        read_joint_map(jm)
    assert e.value.field == field and reason in e.value.reason and e.value.path == str(jm)


def test_joint_map_name_missing_from_the_file(model, tmp_path):
    jm = tmp_path / "map.yaml"
    jm.write_text("left_knee: Knee_L\n")
    with pytest.raises(InputError) as e:
        _retarget(model, tmp_path, skeleton(_GERMAN), joint_map=read_joint_map(jm))
    assert e.value.path == str(jm) and e.value.field == "left_knee"
    assert "no joint 'Knee_L'" in e.value.reason and "Knie_L" in e.value.reason


def test_cli_bad_joint_map_is_one_line_exit_2(tmp_path, capsys):
    clip = tmp_path / "clip.bvh"
    write_bvh(clip, skeleton())
    jm = tmp_path / "map.yaml"
    jm.write_text("elbow: LeftForeArm\n")
    rc = main(["simulate", "--scene", "tiny", "--motion", str(clip), "--joint-map", str(jm),
               "--seed", "0", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1 and "unknown SMPL joint" in err
