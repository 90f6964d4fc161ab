"""Fuzzing the BVH reader and the retargeting: a mutated hierarchy, truncated motion or bad
numbers give a result or one ``InputError``, never another exception.

The template is the hand-written full body of ``tests.body.test_bvh_studios`` (CMU names),
so that the retargeting gets far enough to compute with the mutated numbers. The
``@example`` rows are the crashes this fuzzer found before the readers were fixed.
"""

from __future__ import annotations

import functools
import logging

import numpy as np
from hypothesis import example, given
from hypothesis import strategies as st

from freecap_graph.body.model import load_body_model
from freecap_graph.body.retarget import RetargetResult, retarget_bvh
from freecap_graph.io.bvh import BvhMotion, read_bvh, write_bvh
from tests.body.test_bvh_studios import skeleton
from tests.fuzz.helpers import fuzz_settings, mutate_bytes, result_or_input_error, scratch_dir

TEMPLATE = skeleton()

#: tokens that trip a hand-written parser: keywords out of place, braces, numbers that
#: Python reads and numpy does not (or the reverse), Unicode digits, NaN/inf, huge values
TOKENS = st.sampled_from([
    "HIERARCHY", "ROOT", "JOINT", "End", "Site", "OFFSET", "CHANNELS", "MOTION", "Frames:",
    "Frame", "Time:", "{", "}", "{}", "0", "-0", "3", "6", "-1", "99999999999999999999",
    "1e999", "-1e308", "1e308", "nan", "inf", "-inf", "1_0", "0x10", "²", "١", "٣", "1e",
    "", "Xposition", "Zrotation", "xrotation", "Wrotation", "Xposition Xposition", "0.0.0",
    "1,5", "\t", "1e-400", "Infinity", "+5", "١٢",
])


def _text(motion: BvhMotion = TEMPLATE) -> str:
    with scratch_dir() as d:
        write_bvh(d / "t.bvh", motion, decimals=4)
        return (d / "t.bvh").read_text()


TEXT = _text()
LINES = TEXT.splitlines()


@st.composite
def mutated_lines(draw) -> str:
    """The template with 1-3 edits: a token replaced, inserted or removed, a line deleted
    or duplicated, or the file cut after a line."""
    lines = list(LINES)
    for _ in range(draw(st.integers(1, 3))):
        i = draw(st.integers(0, len(lines) - 1))
        tok = lines[i].split()
        how = draw(st.sampled_from(["replace", "insert", "remove", "delete", "dup", "cut"]))
        if how in ("replace", "insert", "remove") and tok:
            k = draw(st.integers(0, len(tok) - 1))
            if how == "replace":
                tok[k] = draw(TOKENS)
            elif how == "insert":
                tok.insert(k, draw(TOKENS))
            else:
                del tok[k]
            lines[i] = " ".join(tok)
        elif how == "delete":
            del lines[i]
        elif how == "dup":
            lines.insert(i, lines[i])
        else:
            lines = lines[:i]
        if not lines:
            break
    return "\n".join(lines) + "\n"


def _read(text: str | bytes):
    with scratch_dir() as d:
        p = d / "clip.bvh"
        if isinstance(text, str):
            p.write_text(text, encoding="utf-8")
        else:
            p.write_bytes(text)
        out = result_or_input_error(read_bvh, p)
        assert out is None or isinstance(out, BvhMotion)
        return out


def _line_with(prefix: str) -> int:
    return next(i for i, ln in enumerate(LINES) if ln.strip().startswith(prefix))


def _replace_line(i: int, new: str) -> str:
    lines = list(LINES)
    lines[i] = new
    return "\n".join(lines) + "\n"


@fuzz_settings(300)
@given(text=mutated_lines())
@example(text=_replace_line(_line_with("CHANNELS"), "CHANNELS ² Xposition Yposition"))
@example(text=_replace_line(_line_with("Frames:"), "Frames: ²"))  # isdigit, int() refuses
@example(text=_replace_line(len(LINES) - 1, " ".join(["1_0"] * len(LINES[-1].split()))))
@example(text=_replace_line(len(LINES) - 1, " ".join(["١"] * len(LINES[-1].split()))))
def test_mutated_hierarchy_and_motion(text):
    _read(text)


@fuzz_settings(80)
@given(data=st.data())
def test_mutated_bytes(data):
    _read(mutate_bytes(TEXT.encode(), data))


@fuzz_settings(30)
@given(depth=st.integers(1, 5000))
@example(depth=5000)  # RecursionError: one nested JOINT per level
def test_deep_nesting(depth):
    head = ["HIERARCHY", "ROOT a", "{", "OFFSET 0 0 0", "CHANNELS 3 Xposition Yposition "
            "Zposition"]
    body = []
    for k in range(depth):
        body += [f"JOINT j{k}", "{", "OFFSET 0 1 0", "CHANNELS 1 Zrotation"]
    tail = ["}"] * (depth + 1) + ["MOTION", "Frames: 1", "Frame Time: 0.1",
                                  " ".join(["0"] * (3 + depth))]
    _read("\n".join(head + body + tail) + "\n")


# --- retargeting ------------------------------------------------------------------------

@functools.cache
def _model():
    """The body model, loaded once (not a fixture: hypothesis would print it in full)."""
    return load_body_model("anny24")


NUMBERS = st.one_of(st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1e300, 1e30, 3.4e38, 1e9,
                                     -1e9, 720.0, 1e15]),
                    st.floats(allow_nan=False, allow_infinity=False))


EDIT = st.tuples(st.sampled_from(["offset", "motion", "offsets*", "motion*", "rows"]),
                st.integers(0, 10**6), st.integers(0, 10**6), NUMBERS)


def _edited(edits: list[tuple[str, int, int, float]]) -> BvhMotion:
    """The template body with offsets and motion values set, scaled or cut: each edit is
    (what, row, column, value)."""
    t = TEMPLATE
    off, mot = t.offsets.copy(), t.motion.copy()
    for what, i, k, v in edits:
        if what == "offset":
            off[i % off.shape[0], k % 3] = v
        elif what == "motion":
            mot[i % mot.shape[0], k % mot.shape[1]] = v
        elif what == "offsets*":
            with np.errstate(over="ignore"):  # inf: the reader refuses it
                off = off * v
        elif what == "motion*":
            with np.errstate(over="ignore"):
                mot = mot * v
        else:
            mot = mot[:1 + i % mot.shape[0]]
    return BvhMotion(t.joint_names, t.parents, off, t.channels, t.frame_time_s, mot,
                     t.end_site_parents, t.end_site_offsets)


def _retarget(motion: BvhMotion | str, **kw):
    with scratch_dir() as d:
        p = d / "clip.bvh"
        if isinstance(motion, str):
            p.write_text(motion)
        else:
            write_bvh(p, motion, decimals=8)
        logging.disable(logging.WARNING)  # "no unit fits" warnings for absurd sizes
        try:
            out = result_or_input_error(retarget_bvh, p, model=_model(), **kw)
        finally:
            logging.disable(logging.NOTSET)
        if out is not None:
            assert isinstance(out, RetargetResult)
            assert np.all(np.isfinite(out.motion.theta)) and np.all(
                np.isfinite(out.motion.trans)), "a retarget result with NaN/inf"
        return out


@fuzz_settings(80)
@given(edits=st.lists(EDIT, min_size=1, max_size=3), fit_beta=st.booleans(),
       scale_by=st.sampled_from(["legs", "height"]))
@example(edits=[("offsets*", 0, 0, 1e300)], fit_beta=False, scale_by="legs")  # LinAlgError
@example(edits=[("motion*", 0, 0, 1e300)], fit_beta=False, scale_by="legs")  # LinAlgError
@example(edits=[("offsets*", 0, 0, 0.0)], fit_beta=False, scale_by="height")
def test_retarget_bad_numbers(edits, fit_beta, scale_by):
    _retarget(_edited(edits), fit_beta=fit_beta, scale_by=scale_by)


@fuzz_settings(60)
@given(text=mutated_lines())
def test_retarget_mutated_text(text):
    _retarget(text)
