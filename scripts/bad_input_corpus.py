#!/usr/bin/env python
"""The bad-input corpus of the reliability issue (23), rebuilt as a script.

It simulates small valid sessions in a temporary folder, derives ~100 broken inputs from
them (sessions, pipeline configs, result folders, bad ``--out`` targets, interrupts and
concurrent runs), runs the command a user would (``freecap validate``, then ``run``;
``eval``) in a subprocess with a timeout, and classifies each outcome:

- crash: a traceback on stderr, a timeout, or an exit code other than 0 or 2;
- clear error: exit 2 (130 for Ctrl-C) with one message line on stderr (argparse's usage
  lines aside);
- warned: exit 0 with a WARNING line that the clean session's run does not print;
- correct: exit 0, no new warning, and the output passes the case's check;
- silent wrong: exit 0, no new warning, and either the output fails the check (joints far
  from the ground truth or exactly zero, a camera lost or metres off, a result folder that
  is not whole, files written outside ``--out``, NaN metrics) or the input is one that must
  not pass without a word (impossible values, paths leaving the session, ...).

The code under test is the package at ``--code`` (a checkout; it is put first on
PYTHONPATH), so one script measures any commit::

    git worktree add /tmp/wt_before a1f5b98
    nice -n 10 .venv/bin/python scripts/bad_input_corpus.py --code /tmp/wt_before \
        --json /tmp/corpus_before.json

A flag the old code lacks is its old behaviour (argparse's error, classified as it comes).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

CLASSES = ("clear error", "correct", "warned", "silent wrong", "crash")
TRACEBACK = "Traceback (most recent call last)"
PROGRESS = re.compile(r"\d+%\||\[\d\d:\d\d|\d(?:it|step)/s|\ds/(?:it|step)")
NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?(?:e[-+]?\d+)?")
NO_DAC = ("setpriv", "--bounding-set=-dac_override,-dac_read_search",
          "--inh-caps=-dac_override,-dac_read_search", "--")


@dataclasses.dataclass(frozen=True)
class Cmd:
    """One finished command: its display form, exit code, output and wall time."""

    shown: str
    rc: int
    stdout: str
    stderr: str
    wall_s: float
    timed_out: bool = False


@dataclasses.dataclass(frozen=True)
class Trial:
    """What a case ran and what its check said (``check`` None: nothing to check)."""

    cmds: tuple[Cmd, ...]
    check: tuple[bool, str] | None = None
    must_complain: bool = False
    ref: tuple[str, str] = ("t0", "offline")
    error_rcs: frozenset = frozenset({2})


@dataclasses.dataclass(frozen=True)
class Outcome:
    group: str
    name: str
    klass: str
    note: str
    commands: tuple[str, ...]
    wall_s: float
    stderr_tail: tuple[str, ...] = ()


# ---------------------------------------------------------------------------- running


class Ctx:
    """The code under test, the work folder, the clean sessions and their references."""

    def __init__(self, code: Path, root: Path, timeout_s: float):
        self.code, self.root, self.timeout_s = code, root, timeout_s
        self.env = dict(os.environ, PYTHONPATH=str(code))
        self.base: dict[str, Path] = {}
        self.ref: dict[tuple[str, str], dict] = {}
        self.ref_warnings: dict[tuple[str, str], set[str]] = {}

    def argv(self, *args) -> list[str]:
        return [sys.executable, "-m", "freecap_graph.cli.main", *map(str, args)]

    def show(self, argv: list[str] | str) -> str:
        text = argv if isinstance(argv, str) else shlex.join(argv)
        text = text.replace(shlex.join([sys.executable, "-m", "freecap_graph.cli.main"]),
                            "freecap")
        return text.replace(str(self.root), "$T")

    def cli(self, *args, prefix: tuple[str, ...] = (), shell_tail: str = "",
            umask: int | None = None) -> Cmd:
        argv = [*prefix, *self.argv(*args)]
        cmd: list[str] | str = argv
        if shell_tail:
            cmd = f"set -o pipefail; {shlex.join(argv)} {shell_tail}"
        t0 = time.perf_counter()
        pre = (lambda: os.umask(umask)) if umask is not None else None
        try:
            p = subprocess.run(cmd, shell=bool(shell_tail), executable="/bin/bash"
                               if shell_tail else None, env=self.env, capture_output=True,
                               text=True, errors="replace", timeout=self.timeout_s,
                               cwd=self.root, preexec_fn=pre)
            return Cmd(self.show(cmd), p.returncode, p.stdout, p.stderr,
                       time.perf_counter() - t0)
        except subprocess.TimeoutExpired as e:
            return Cmd(self.show(cmd), -9, str(e.stdout or ""), str(e.stderr or ""),
                       time.perf_counter() - t0, timed_out=True)

    def popen(self, *args) -> tuple[subprocess.Popen, str]:
        argv = self.argv(*args)
        p = subprocess.Popen(argv, env=self.env, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True, errors="replace",
                             cwd=self.root, start_new_session=True)
        return p, self.show(argv)


def finish(p: subprocess.Popen, shown: str, t0: float, timeout_s: float) -> Cmd:
    try:
        out, err = p.communicate(timeout=timeout_s)
        return Cmd(shown, p.returncode, out, err, time.perf_counter() - t0)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        out, err = p.communicate()
        return Cmd(shown, -9, out, err, time.perf_counter() - t0, timed_out=True)


# ---------------------------------------------------------------------------- classifying


def message_lines(stderr: str) -> list[str]:
    """stderr without INFO/DEBUG log lines and progress bars."""
    lines = []
    for raw in re.split(r"[\r\n]+", stderr):
        s = raw.strip()
        while (bar := re.search(r"\[\d\d:\d\d[^\]]*\]", s)) and PROGRESS.search(s[:bar.end()]):
            s = s[bar.end():].strip()  # a tqdm bar, and what was printed after it
        if s and not re.match(r"(INFO|DEBUG) ", s) and not PROGRESS.search(s):
            lines.append(s)
    return lines


def norm_warning(line: str) -> str:
    return NUMBER.sub("#", line)


def warnings_of(cmd: Cmd) -> list[str]:
    return [s for s in message_lines(cmd.stderr) if s.startswith("WARNING")]


def error_lines(cmd: Cmd) -> list[str]:
    lines = [s for s in message_lines(cmd.stderr) if not s.startswith("WARNING")]
    if any(s.startswith("usage:") for s in lines):  # argparse: usage lines + one error line
        lines = [s for s in lines if ": error:" in s]
    return lines


def classify(trial: Trial, baseline: set[str]) -> tuple[str, str]:
    for c in trial.cmds:
        if c.timed_out:
            return "crash", f"timed out: {c.shown}"
        if TRACEBACK in c.stderr:
            block = c.stderr.split(TRACEBACK)[-1].splitlines()[1:]
            exc = next((x for x in block if x.strip() and not x[0].isspace()), "")
            return "crash", f"traceback: {exc[:160]} (exit {c.rc})"
        if c.rc not in trial.error_rcs | {0}:
            return "crash", f"exit {c.rc}: {' | '.join(message_lines(c.stderr))[:160]}"
    last = trial.cmds[-1]
    if last.rc != 0:
        errs = error_lines(last)
        if trial.check is not None and not trial.check[0]:
            return "silent wrong", f"exit {last.rc}, but {trial.check[1]}"
        if len(errs) == 1:
            return "clear error", errs[0][:200]
        return "crash", f"exit {last.rc} with {len(errs)} message lines: {' | '.join(errs)[:160]}"
    new = [w for c in trial.cmds for w in warnings_of(c) if norm_warning(w) not in baseline]
    if new:
        return "warned", new[0][:200]
    if trial.check is not None and not trial.check[0]:
        return "silent wrong", trial.check[1]
    if trial.must_complain:
        return "silent wrong", "accepted without a word"
    return "correct", trial.check[1] if trial.check else ""


# ---------------------------------------------------------------------------- judging


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def folder_whole(out: Path) -> tuple[bool, str]:
    """The result folder is one run's: result.json lists files that exist (and match their
    hashes where it records them), and no track or camera file lies beside them."""
    try:
        meta = json.loads((out / "result.json").read_text())
        files = list(meta["files"])
    except Exception as e:  # noqa: BLE001 - any failure means not whole
        return False, f"result.json unreadable ({type(e).__name__})"
    for f in files:
        if not (out / f).is_file():
            return False, f"{f} listed but missing"
        if f in meta.get("sha256", {}) and sha256(out / f) != meta["sha256"][f]:
            return False, f"{f} differs from its recorded hash"
    listed = set(files)
    for sub in ("people", "cameras"):
        for p in sorted((out / sub).rglob("*")) if (out / sub).is_dir() else []:
            if p.is_file() and str(p.relative_to(out)) not in listed:
                return False, f"stale {p.relative_to(out)} beside the result"
    return True, ""


def load_gt(gt_dir: Path) -> dict:
    g = np.load(gt_dir / "ground_truth.npz")
    t = np.load(gt_dir / "lidar" / "people.npz")["timestamps_s"]
    cams = {str(c): g[f"cam_{c}_wTc"] for c in g["camera_ids"]}
    return {"joints": g["joints_w"], "t": t, "cams": cams}


def read_tracks(out: Path) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    tracks = []
    for f in sorted((out / "people").glob("track_*/joints.npz")):
        z = np.load(f)
        tracks.append((z["timestamps_s"], z["joints_w"], z["valid"].astype(bool)))
    return tracks


def metrics(out: Path, gt_dir: Path) -> dict:
    """Joint error (each ground-truth person's best track, m), coverage, exact-zero joints,
    and each camera's valid fraction and median position error (m)."""
    whole, why = folder_whole(out)
    m = {"whole": whole, "why": why, "err_m": np.inf, "coverage": 0.0, "zeros": False,
         "cams": {}}
    try:
        gt, tracks = load_gt(gt_dir), read_tracks(out)
    except Exception as e:  # noqa: BLE001
        m.update(whole=False, why=f"unreadable result ({type(e).__name__}: {e})"[:120])
        return m
    errs, covs = [], []
    for jp in gt["joints"]:
        best = (np.inf, 0.0)
        for ts, jw, valid in tracks:
            if jw.ndim != 3 or len(ts) == 0:
                continue
            m["zeros"] |= bool(np.any(valid & np.all(jw == 0, axis=(1, 2))))
            idx = np.clip(np.searchsorted(gt["t"], ts), 0, len(gt["t"]) - 1)
            near = np.abs(gt["t"][idx] - ts) < 1e-3
            d = np.linalg.norm(jw - jp[idx], axis=-1).mean(axis=-1)
            ok = near & valid & np.isfinite(d)
            if ok.any() and d[ok].mean() < best[0]:
                best = (float(d[ok].mean()), ok.sum() / max(np.isfinite(jp).all((1, 2)).sum(), 1))
        errs.append(best[0])
        covs.append(best[1])
    if errs:
        m["err_m"], m["coverage"] = float(np.mean(errs)), float(np.mean(covs))
    for cid, wTc in gt["cams"].items():
        f = out / "cameras" / f"{cid}_all.npz"
        if not re.fullmatch(r"[A-Za-z0-9_.-]+", cid) or not f.is_file():
            m["cams"][cid] = (0.0, np.inf)
            continue
        z = np.load(f)
        valid = z["valid"].astype(bool)
        med = np.inf
        if len(z["wTc"]) == len(wTc) and valid.any():
            med = float(np.median(np.linalg.norm(z["wTc"][valid, :3, 3] - wTc[valid, :3, 3],
                                                 axis=-1)))
        m["cams"][cid] = (float(valid.mean()) if valid.size else 0.0, med)
    return m


def compare(m: dict, ref: dict, cameras: bool = True) -> tuple[bool, str]:
    bad = []
    if not m["whole"]:
        bad.append(f"result folder not whole: {m['why']}")
    if m["zeros"]:
        bad.append("joints exactly (0, 0, 0) in valid frames")
    if m["err_m"] > max(2.0 * ref["err_m"], ref["err_m"] + 0.08):
        bad.append(f"joints {m['err_m'] * 1e3:.0f} mm off (clean {ref['err_m'] * 1e3:.0f})")
    if m["coverage"] < 0.5 * ref["coverage"]:
        bad.append(f"joints cover {m['coverage']:.0%} of frames (clean {ref['coverage']:.0%})")
    for cid, (vf, med) in ref["cams"].items() if cameras else ():
        if vf < 0.2:
            continue
        mvf, mmed = m["cams"].get(cid, (0.0, np.inf))
        if mvf < 0.5 * vf:
            bad.append(f"camera {cid} valid in {mvf:.0%} of frames (clean {vf:.0%})")
        elif mmed > max(1.0, 3.0 * med):
            bad.append(f"camera {cid} {mmed:.2f} m off (clean {med:.2f})")
    if bad:
        return False, "; ".join(bad)
    return True, f"joints {m['err_m'] * 1e3:.0f} mm (clean {ref['err_m'] * 1e3:.0f})"


# ---------------------------------------------------------------------------- editing


def copy_base(ctx: Ctx, base: str, d: Path) -> Path:
    s = d / "s"
    shutil.copytree(ctx.base[base], s, symlinks=True)
    return s


def edit_yaml(s: Path, fn: Callable[[dict], None]) -> None:
    m = yaml.safe_load((s / "session.yaml").read_text())
    fn(m)
    (s / "session.yaml").write_text(yaml.safe_dump(m, sort_keys=False))


def edit_npz(path: Path, fn: Callable[[dict], None]) -> None:
    z = dict(np.load(path))
    fn(z)
    with open(path, "wb") as fh:
        np.savez(fh, **z)


def setk(path: str, value) -> Callable[[dict], None]:
    """A YAML edit: set the dotted ``path`` (list indices as numbers) to ``value``; the
    value DELETE removes the key."""
    keys = [int(k) if k.isdigit() else k for k in path.split(".")]

    def fn(m):
        for k in keys[:-1]:
            m = m[k]
        if value is DELETE:
            del m[keys[-1]]
        else:
            m[keys[-1]] = value
    return fn


DELETE = object()
K0 = "cameras.0.intrinsics"


def cut_session(s: Path, t_lo: float, t_hi: float) -> None:
    """Keep the LiDAR frames, scans, camera frames and ground truth in [t_lo, t_hi] s."""
    pp = np.load(s / "lidar/people.npz")
    keep = (pp["timestamps_s"] >= t_lo) & (pp["timestamps_s"] <= t_hi)

    def people(z):
        z["timestamps_s"] = z["timestamps_s"][keep]
        for k in ("keypoints_w", "keypoint_conf", "body_pose", "num_points"):
            z[k] = z[k][:, keep]
    edit_npz(s / "lidar/people.npz", people)
    sc = dict(np.load(s / "lidar/scans.npz"))
    fr = np.flatnonzero(keep)
    pts = np.concatenate([np.arange(sc["offsets"][f], sc["offsets"][f + 1]) for f in fr])
    g = dict(np.load(s / "ground_truth.npz"))
    sizes = np.diff(sc["offsets"])[fr]
    with open(s / "lidar/scans.npz", "wb") as fh:
        np.savez(fh, timestamps_s=sc["timestamps_s"][keep], points_w=sc["points_w"][pts],
                 offsets=np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64),
                 labels=sc["labels"][pts])
    for k in ("joints_w", "smpl_theta", "smpl_trans"):
        g[k] = g[k][:, keep]
    g["point_person_ids"] = g["point_person_ids"][pts]
    for cid in g["camera_ids"]:
        cz = dict(np.load(s / f"cameras/{cid}.npz"))
        ck = (cz["timestamps_s"] >= t_lo - 0.05) & (cz["timestamps_s"] <= t_hi + 0.05)
        cz["timestamps_s"], cz["keypoints_px"] = cz["timestamps_s"][ck], cz["keypoints_px"][:, ck]
        cz["body_pose"] = cz["body_pose"][:, ck]
        with open(s / f"cameras/{cid}.npz", "wb") as fh:
            np.savez(fh, **cz)
        gk = (g[f"cam_{cid}_times_s"] >= t_lo - 0.05) & (g[f"cam_{cid}_times_s"] <= t_hi + 0.05)
        g[f"cam_{cid}_wTc"], g[f"cam_{cid}_times_s"] = (g[f"cam_{cid}_wTc"][gk],
                                                        g[f"cam_{cid}_times_s"][gk])
    with open(s / "ground_truth.npz", "wb") as fh:
        np.savez(fh, **g)


def offset_world(s: Path, offset_m: float) -> None:
    """Move every world coordinate (LiDAR keypoints, ground truth) by ``offset_m`` in x and
    y; the raw scans are left out of the session."""
    d = np.array([offset_m, offset_m, 0.0])
    edit_npz(s / "lidar/people.npz", lambda z: z.update(keypoints_w=z["keypoints_w"] + d))

    def gt(z):
        z["joints_w"] = z["joints_w"] + d
        z["smpl_trans"] = z["smpl_trans"] + d
        z.pop("point_person_ids")
        for cid in z["camera_ids"]:
            w = z[f"cam_{cid}_wTc"].copy()
            w[:, :3, 3] += d
            z[f"cam_{cid}_wTc"] = w
    edit_npz(s / "ground_truth.npz", gt)
    edit_yaml(s, setk("lidar.scans", DELETE))
    (s / "lidar/scans.npz").unlink()


def one_frame_track(s: Path, index: int) -> None:
    """LiDAR track ``index`` kept in its middle present frame only (as the issue's row)."""
    def fn(z):
        present = np.isfinite(z["keypoints_w"][index]).any(axis=(1, 2))
        keep = np.flatnonzero(present)
        gone = np.ones(len(present), bool)
        gone[keep[len(keep) // 2]] = False
        for k, v in (("keypoints_w", np.nan), ("keypoint_conf", 0), ("body_pose", np.nan),
                     ("num_points", 0)):
            a = z[k].copy()
            a[index, gone] = v
            z[k] = a
    edit_npz(s / "lidar/people.npz", fn)


def bad_bytes(n: int, seed: int = 0) -> bytes:
    return np.random.default_rng(seed).integers(0, 256, n, dtype=np.uint8).tobytes()


# ---------------------------------------------------------------------------- flows


def session_flow(ctx: Ctx, d: Path, s: Path, *, base: str = "t0", mode: str = "offline",
                 must_complain: bool = False, gt: Path | None = None, cameras: bool = True,
                 ref: tuple[str, str] | None = None, check: Callable | None = None) -> Trial:
    """validate, then (if it passes) run, then check the result against the ground truth."""
    ref = ref or (base, mode)
    cmds = [ctx.cli("validate", s)]
    if cmds[-1].rc != 0:
        return Trial(tuple(cmds), None, must_complain, ref)
    out = d / "out"
    cmds.append(ctx.cli("run", s, "--mode", mode, "--out", out))
    if cmds[-1].rc != 0:
        return Trial(tuple(cmds), None, must_complain, ref)
    ok = compare(metrics(out, gt or ctx.base[base]), ctx.ref[ref], cameras)
    if check is not None and ok[0]:
        ok = check(d, out)
    return Trial(tuple(cmds), ok, must_complain, ref)


def yaml_case(edit, *, must_complain=False, base="t0", **kw):
    def case(ctx, d):
        s = copy_base(ctx, base, d)
        edit(s)
        return session_flow(ctx, d, s, base=base, must_complain=must_complain, **kw)
    return case


def ymod(*pairs, must_complain=False, **kw):
    """A session whose session.yaml has (dotted key, value) pairs set."""
    def edit(s):
        for k, v in pairs:
            edit_yaml(s, setk(k, v))
    return yaml_case(edit, must_complain=must_complain, **kw)


def fmod(rel: str, fn: Callable[[Path], None], *, must_complain=False, **kw):
    """A session whose file ``rel`` is changed by ``fn(path)``."""
    return yaml_case(lambda s: fn(s / rel), must_complain=must_complain, **kw)


def nmod(rel: str, fn: Callable[[dict], None], *, must_complain=False, **kw):
    """A session whose npz ``rel`` has its arrays changed by ``fn(arrays)``."""
    return yaml_case(lambda s: edit_npz(s / rel, fn), must_complain=must_complain, **kw)


def write(data: bytes | str) -> Callable[[Path], None]:
    def fn(p: Path):
        p.write_bytes(data if isinstance(data, bytes) else data.encode())
    return fn


def truncate(frac: float) -> Callable[[Path], None]:
    def fn(p: Path):
        b = p.read_bytes()
        p.write_bytes(b[: int(len(b) * frac)])
    return fn


def arr(key: str, fn: Callable[[np.ndarray], np.ndarray]) -> Callable[[dict], None]:
    def edit(z):
        z[key] = fn(z[key].copy())
    return edit


def drop(key: str) -> Callable[[dict], None]:
    return lambda z: z.pop(key)


def setv(index, value):
    def fn(a):
        a[index] = value
        return a
    return fn


def nothing_outside(d: Path, out: Path) -> tuple[bool, str]:
    """Every file the run wrote is under ``out`` (the session is d/s, other inputs d/other)."""
    allowed = {d / "s", d / "other", d / "elsewhere", out}
    stray = [p for p in d.rglob("*") if p.is_file()
             and not any(a == p or a in p.parents for a in allowed)]
    return (not stray, f"wrote outside --out: {', '.join(str(p.relative_to(d)) for p in stray)}"
            if stray else "nothing written outside --out")


# ---------------------------------------------------------------------------- session cases


def moved_file(rel: str, new: str, *, absolute: bool = False):
    """The manifest names ``rel`` by a path leaving the session (the file moved to d/other)."""
    def edit(s: Path):
        other = s.parent / "other"
        other.mkdir(exist_ok=True)
        shutil.copy(s / rel, other / Path(rel).name)
        target = str(other / Path(rel).name) if absolute else new
        key = "cameras.1.observations" if rel.startswith("cameras") else "lidar.people"
        edit_yaml(s, setk(key, target))
        (s / rel).unlink()
    return yaml_case(edit, must_complain=True)


def symlinked_cameras():
    def edit(s: Path):
        shutil.move(s / "cameras", s.parent / "elsewhere")
        (s / "cameras").symlink_to(Path("..") / "elsewhere")
    return yaml_case(edit, must_complain=True)


def many_cameras_head(ctx: Ctx, d: Path) -> Trial:
    """validate | head -3, with more output than a pipe holds (3000 cameras)."""
    s = copy_base(ctx, "t0", d)
    m = yaml.safe_load((s / "session.yaml").read_text())
    cam = m["cameras"][0]
    m["cameras"] = []
    for i in range(3000):
        os.link(s / "cameras/cam0.npz", s / f"cameras/c{i}.npz")
        m["cameras"].append(dict(cam, id=f"c{i}", observations=f"cameras/c{i}.npz"))
    m.pop("ground_truth")
    (s / "session.yaml").write_text(yaml.safe_dump(m, sort_keys=False))
    return Trial((ctx.cli("validate", s, shell_tail="| head -3"),))


def plain(ctx, d, *args, check=None, **kw) -> Trial:
    c = ctx.cli(*[str(a).replace("$D", str(d)) for a in args])
    return Trial((c,), check(d) if (check and c.rc == 0) else None, **kw)


def session_cases() -> list[tuple[str, Callable]]:
    nan = float("nan")
    return [
        ("clean tiny session (reference)", yaml_case(lambda s: None)),
        ("session folder does not exist", lambda ctx, d: plain(ctx, d, "validate", d / "nope")),
        ("session path is a file", lambda ctx, d: (d.joinpath("f").write_text("x"),
                                                   plain(ctx, d, "validate", d / "f"))[1]),
        ("session.yaml missing", fmod("session.yaml", lambda p: p.unlink())),
        ("session.yaml empty", fmod("session.yaml", write(""))),
        ("session.yaml garbage bytes", fmod("session.yaml", write(bad_bytes(400)))),
        ("session.yaml non-UTF-8 byte", fmod("session.yaml", lambda p: p.write_bytes(
            p.read_bytes().replace(b"name: tiny", b"name: t\xffny")))),
        ("session.yaml bad YAML syntax", fmod("session.yaml", lambda p: p.write_text(
            p.read_text() + "cameras: [unclosed\n"))),
        ("session.yaml truncated mid-file", fmod("session.yaml", truncate(0.55))),
        ("session.yaml a list, not a mapping", fmod("session.yaml", write("- a\n- b\n"))),
        ("format: other", ymod(("format", "other"))),
        ("schema_version: 99", ymod(("schema_version", 99))),
        ("unknown top-level key", ymod(("extra_key", 1), must_complain=True)),
        ("unknown camera key", ymod(("cameras.0.fps", 30), must_complain=True)),
        ("lidar section missing", ymod(("lidar", DELETE))),
        ("cameras: [] (no camera)", ymod(("cameras", []), cameras=False)),
        ("cameras: a string", ymod(("cameras", "cam0"))),
        ("duplicate camera ids", ymod(("cameras.1.id", "cam0"), must_complain=True)),
        ("empty camera id", ymod(("cameras.0.id", ""), must_complain=True)),
        ("camera id ../../x/cam0 (path escape)", ymod(("cameras.0.id", "../../x/cam0"),
                                                      must_complain=True, cameras=False,
                                                      check=nothing_outside)),
        ("camera id with a slash (sub/cam0)", ymod(("cameras.0.id", "sub/cam0"),
                                                  must_complain=True, cameras=False)),
        ("observations ../other/cam1.npz (outside)", moved_file("cameras/cam1.npz",
                                                                "../other/cam1.npz")),
        ("observations an absolute path outside", moved_file("cameras/cam1.npz", "",
                                                             absolute=True)),
        ("lidar.people ../other/people.npz (outside)", moved_file("lidar/people.npz",
                                                                  "../other/people.npz")),
        ("symlinked cameras/ leaving the folder", symlinked_cameras()),
        ("observations file missing", fmod("cameras/cam0.npz", lambda p: p.unlink())),
        ("observations path is a folder", ymod(("cameras.0.observations", "cameras"))),
        ("lidar.people file missing", fmod("lidar/people.npz", lambda p: p.unlink())),
        ("camera rate_hz: 0", ymod(("cameras.0.rate_hz", 0.0))),
        ("camera rate_hz: -30", ymod(("cameras.0.rate_hz", -30.0))),
        ("camera rate_hz: .nan", ymod(("cameras.0.rate_hz", nan))),
        ("camera rate_hz: 'fast'", ymod(("cameras.0.rate_hz", "fast"))),
        ("camera rate_hz: 1e400 (inf)", fmod("session.yaml", lambda p: p.write_text(
            p.read_text().replace("rate_hz: 30.0", "rate_hz: 1e400", 1)))),
        ("lidar rate_hz: a date (2001-02-30)", fmod("session.yaml", lambda p: p.write_text(
            p.read_text().replace("rate_hz: 10.0", "rate_hz: 2001-02-30", 1)))),
        ("lidar rate_hz 25 contradicts the 10 Hz timestamps",
         ymod(("lidar.rate_hz", 25.0), must_complain=True)),
        ("camera keypoint_convention unknown", ymod(("cameras.0.keypoint_convention", "body99"))),
        ("lidar keypoint_convention coco17", ymod(("lidar.keypoint_convention", "coco17"))),
        ("units.length: mm", ymod(("units.length", "mm"), must_complain=True)),
        ("world_frame: camera", ymod(("world_frame", "camera"), must_complain=True)),
        ("singular K", ymod((K0 + ".K", [[1004.6, 0, 640], [1004.6, 0, 640], [0, 0, 1]]),
                            must_complain=True)),
        ("focal length 1e-9", ymod((K0 + ".K", [[1e-9, 0, 640], [0, 1e-9, 360], [0, 0, 1]]),
                                   must_complain=True)),
        ("NaN distortion", ymod((K0 + ".dist", [nan, 0, 0, 0, 0]), must_complain=True)),
        ("K 2x2", ymod((K0 + ".K", [[1004.6, 0], [0, 1004.6]]))),
        ("distortion of 3 values", ymod((K0 + ".dist", [0.0, 0.0, 0.0]), must_complain=True)),
        ("width_px: -1280", ymod((K0 + ".width_px", -1280), must_complain=True)),
        ("width_px: 0", ymod((K0 + ".width_px", 0), must_complain=True)),
        ("intrinsics missing", ymod((K0, DELETE))),
        # camera observations
        ("cam0.npz truncated", fmod("cameras/cam0.npz", truncate(0.5))),
        ("cam0.npz garbage bytes", fmod("cameras/cam0.npz", write(bad_bytes(3000, 1)))),
        ("cam0.npz empty file", fmod("cameras/cam0.npz", write(b""))),
        ("cam0.npz without keypoints_px", nmod("cameras/cam0.npz", drop("keypoints_px"))),
        ("cam0.npz without timestamps_s", nmod("cameras/cam0.npz", drop("timestamps_s"))),
        ("keypoints_px of shape (T, F, 17, 2)",
         nmod("cameras/cam0.npz", arr("keypoints_px", lambda a: a[..., :2]))),
        ("keypoints_px as strings", nmod("cameras/cam0.npz",
                                         arr("keypoints_px", lambda a: a.astype("U8")))),
        ("keypoints_px a 0-d array", nmod("cameras/cam0.npz",
                                          arr("keypoints_px", lambda a: np.array(1.0)))),
        ("camera timestamps one short", nmod("cameras/cam0.npz",
                                             arr("timestamps_s", lambda a: a[:-1]))),
        ("camera timestamps reversed", nmod("cameras/cam0.npz",
                                            arr("timestamps_s", lambda a: a[::-1].copy()))),
        ("camera timestamps all equal", nmod("cameras/cam0.npz",
                                             arr("timestamps_s", lambda a: np.zeros_like(a)))),
        ("camera timestamp NaN in one frame", nmod("cameras/cam0.npz",
                                                   arr("timestamps_s", setv(3, nan)))),
        ("camera keypoints all NaN", nmod("cameras/cam0.npz", arr(
            "keypoints_px", lambda a: np.concatenate([np.full_like(a[..., :2], nan),
                                                      np.zeros_like(a[..., 2:])], -1)),
            must_complain=True)),
        ("camera confidences of 5", nmod("cameras/cam0.npz", arr(
            "keypoints_px", setv((Ellipsis, 2), 5.0)), must_complain=True)),
        ("camera keypoints +inf in one value", nmod("cameras/cam0.npz", arr(
            "keypoints_px", setv((0, 3, 0, 0), np.inf)))),
        ("camera track_ids duplicated", nmod("cameras/cam0.npz", arr(
            "track_ids", lambda a: np.zeros_like(a)), must_complain=True)),
        ("camera track_ids one too many", nmod("cameras/cam0.npz", arr(
            "track_ids", lambda a: np.arange(len(a) + 1)))),
        ("camera with zero frames", nmod("cameras/cam0.npz", lambda z: z.update(
            timestamps_s=z["timestamps_s"][:0], keypoints_px=z["keypoints_px"][:, :0],
            body_pose=z["body_pose"][:, :0]), must_complain=True)),
        ("cam0.npz holding a pickled object array", nmod("cameras/cam0.npz", arr(
            "track_ids", lambda a: np.array([{"a": 1}, None], dtype=object)))),
        # LiDAR people and scans
        ("people.npz truncated", fmod("lidar/people.npz", truncate(0.5))),
        ("people.npz without keypoints_w", nmod("lidar/people.npz", drop("keypoints_w"))),
        ("keypoints_w with 17 joints", nmod("lidar/people.npz", arr(
            "keypoints_w", lambda a: a[:, :, :17]))),
        ("keypoints_w +inf in one value", nmod("lidar/people.npz", arr(
            "keypoints_w", setv((0, 2, 0, 0), np.inf)))),
        ("keypoints_w 5% NaN", nmod("lidar/people.npz", arr("keypoints_w", lambda a: np.where(
            np.random.default_rng(0).random(a.shape[:3])[..., None] < 0.05, nan, a)))),
        ("LiDAR confidences of 5", nmod("lidar/people.npz", arr(
            "keypoint_conf", lambda a: np.where(a > 0, 5.0, a)), must_complain=True)),
        ("num_points -10", nmod("lidar/people.npz", arr(
            "num_points", lambda a: np.full_like(a, -10)), must_complain=True)),
        ("LiDAR timestamps decreasing", nmod("lidar/people.npz", arr(
            "timestamps_s", lambda a: a[::-1].copy()))),
        ("no LiDAR track at all", nmod("lidar/people.npz", lambda z: z.update(
            {k: z[k][:0] for k in ("track_ids", "keypoints_w", "keypoint_conf", "body_pose",
                                   "num_points")}), must_complain=True)),
        ("people.npz without body_pose", nmod("lidar/people.npz", drop("body_pose"))),
        ("scans.npz truncated", fmod("lidar/scans.npz", truncate(0.5))),
        ("scans offsets past the points", nmod("lidar/scans.npz", arr(
            "offsets", lambda a: a * 2))),
        ("ground_truth.npz garbage (run needs none)", fmod("ground_truth.npz",
                                                           write(bad_bytes(2000, 2)))),
        ("coordinates offset by 1e9 m", lambda ctx, d: offset_case(ctx, d, 1e9)),
        ("coordinates offset by 5e4 m (a projected frame)",
         lambda ctx, d: offset_case(ctx, d, 5e4)),
        ("a LiDAR track present in one frame only", one_frame_track_case),
        ("camera clock +1000 s off", lambda ctx, d: clock_case(ctx, d)),
        ("one-frame session", one_frame_session_case),
        ("4 s session, online", lambda ctx, d: session_flow(
            ctx, d, ctx.base["h"], base="h", mode="online", ref=("h", "offline"))),
        ("validate | head -3 (BrokenPipe; 3000 cameras)", many_cameras_head),
    ]


def offset_case(ctx: Ctx, d: Path, offset_m: float) -> Trial:
    s = copy_base(ctx, "t0", d)
    offset_world(s, offset_m)
    return session_flow(ctx, d, s, gt=s)


def one_frame_track_case(ctx: Ctx, d: Path) -> Trial:
    s = copy_base(ctx, "t100", d)
    one_frame_track(s, 1)
    return session_flow(ctx, d, s, base="t100")


def clock_case(ctx: Ctx, d: Path) -> Trial:
    s = copy_base(ctx, "h", d)
    edit_npz(s / "cameras/cam0.npz", arr("timestamps_s", lambda a: a + 1000.0))
    return session_flow(ctx, d, s, base="h")


def one_frame_session_case(ctx: Ctx, d: Path) -> Trial:
    s = copy_base(ctx, "h", d)
    t = np.load(s / "lidar/people.npz")["timestamps_s"]
    cut_session(s, t[20] - 1e-6, t[20] + 1e-6)
    return session_flow(ctx, d, s, base="h", gt=s, must_complain=True)


# ---------------------------------------------------------------------------- --out, eval


def out_case(kind: str):
    """freecap run with a bad --out; an error found only after the solve is noted."""
    def case(ctx: Ctx, d: Path) -> Trial:
        prefix: tuple[str, ...] = ()
        if kind == "file":
            out = d / "f"
            out.write_text("x")
        elif kind == "under a file":
            (d / "f").write_text("x")
            out = d / "f" / "out"
        elif kind == "proc":
            out = Path("/proc/x")
        else:
            (d / "ro").mkdir()
            (d / "ro").chmod(0o555)
            out, prefix = d / "ro" / "out", NO_DAC
        c = ctx.cli("run", ctx.base["t0"], "--out", out, prefix=prefix)
        if c.rc != 0 and "MPJPE" in c.stderr:
            c = dataclasses.replace(c, shown=f"{c.shown}  # refused after the solve, "
                                             f"{c.wall_s:.0f} s")
        return Trial((c,), folder_whole(out) if c.rc == 0 else None)
    return case


def eval_check(ctx: Ctx, d: Path, stdout: str, limit: bool = True) -> tuple[bool, str]:
    """The metrics eval printed and wrote to d/e.json are finite (and, with ``limit``, near
    the clean tiny run's)."""
    try:
        e = json.loads((d / "e.json").read_text())
        pst = float(e["joints"]["mpjpe_pst_mm"])
        ate = {c: float(v["trans_rmse_cm"]) for c, v in e["cameras"].items()}
        ate.update({f"{c} ({a})": float("nan") if v["trans_rmse_cm"] is None
                    else float(v["trans_rmse_cm"]) for c, per in e.get("camera_ate", {}).items()
                    for a, v in per.items() if isinstance(v, dict)})
    except Exception as ex:  # noqa: BLE001
        return False, f"no metrics ({type(ex).__name__})"
    ref = json.loads((ctx.root / "ref" / "t0_eval.json").read_text())["joints"]["mpjpe_pst_mm"]
    bad = [f"camera {c} ATE {v}" for c, v in ate.items() if not np.isfinite(v)]
    bad += [f"prints {x.strip()!r}" for x in stdout.splitlines() if re.search(r"\bnan\b", x)]
    if not np.isfinite(pst) or (limit and pst > max(2 * ref, ref + 80)):
        bad.append(f"PST {pst:.0f} mm (clean {ref:.0f})")
    return (not bad, "; ".join(bad) if bad else f"PST {pst:.0f} mm (clean {ref:.0f})")


def ref_copy(ctx: Ctx, d: Path, key=("t0", "offline"), name: str = "r") -> Path:
    r = d / name
    shutil.copytree(ctx.root / "ref" / f"{key[0]}_{key[1]}", r)
    return r


def eval_flow(ctx: Ctx, d: Path, r: Path, gt: Path, must_complain: bool = False) -> Trial:
    c = ctx.cli("eval", r, "--gt", gt, "--json", d / "e.json")
    return Trial((c,), eval_check(ctx, d, c.stdout) if c.rc == 0 else None, must_complain)


def wrong_gt_case(ctx: Ctx, d: Path) -> Trial:
    return eval_flow(ctx, d, ref_copy(ctx, d), ctx.base["t1"], must_complain=True)


def invalid_frame_case(ctx: Ctx, d: Path) -> Trial:
    """eval of a result whose camera has invalid frames (humanm3_like: cam0, 2 of 115)."""
    r = ref_copy(ctx, d, ("h", "offline"))
    valid = [np.load(f)["valid"] for f in sorted((r / "cameras").glob("*_all.npz"))]
    if all(v.all() for v in valid):
        raise RuntimeError("the reference result has no invalid camera frame")
    c = ctx.cli("eval", r, "--gt", ctx.base["h"], "--json", d / "e.json")
    return Trial((c,), eval_check(ctx, d, c.stdout, limit=False) if c.rc == 0 else None)


def no_gt_case(ctx: Ctx, d: Path) -> Trial:
    s = copy_base(ctx, "t0", d)
    edit_yaml(s, setk("ground_truth", DELETE))
    (s / "ground_truth.npz").unlink()
    return eval_flow(ctx, d, ref_copy(ctx, d), s, must_complain=True)


# ---------------------------------------------------------------------------- interrupts


def snapshot(d: Path) -> dict[str, tuple[int, int]]:
    snap = {}
    for p in d.rglob("*"):
        try:
            st = p.lstat()
        except OSError:
            continue
        snap[str(p)] = (st.st_mtime_ns, st.st_size)
    return snap


def killed_run(ctx: Ctx, d: Path, s: Path, r: Path) -> str:
    """Start ``run s --out r`` and SIGKILL it at its first write near ``r``."""
    before = snapshot(d)
    p, shown = ctx.popen("run", s, "--out", r)
    t0 = time.perf_counter()
    while p.poll() is None and time.perf_counter() - t0 < ctx.timeout_s:
        if snapshot(d) != before:
            os.killpg(p.pid, signal.SIGKILL)
            p.communicate()
            return f"{shown} SIGKILLed at its first write ({time.perf_counter() - t0:.1f} s)"
        time.sleep(0.002)
    p.communicate()
    return f"{shown} finished before a write was seen (rc {p.returncode})"


def same_result(r: Path, ref: Path) -> bool:
    """Every track's joints in ``r`` equal those of the result ``ref``."""
    try:
        a, b = read_tracks(r), read_tracks(ref)
    except Exception:  # noqa: BLE001
        return False
    return len(a) == len(b) and all(
        x[1].shape == y[1].shape and np.allclose(x[1], y[1], equal_nan=True)
        for x, y in zip(a, b))


def which(r: Path, ctx: Ctx) -> str:
    whole, why = folder_whole(r)
    old = same_result(r, ctx.root / "ref" / "t0_offline")
    new = same_result(r, ctx.root / "ref" / "t1_offline")
    return "old" if whole and old else "new" if whole and new else f"mixed ({why or 'tracks'})"


def killed_rerun_case(ctx: Ctx, d: Path) -> Trial:
    """A rerun over a result killed mid-write, then eval against the new session."""
    r = ref_copy(ctx, d)
    note = killed_run(ctx, d, ctx.base["t1"], r)
    state = which(r, ctx)
    c = ctx.cli("eval", r, "--gt", ctx.base["t1"], "--json", d / "e.json")
    c = dataclasses.replace(c, shown=f"{ctx.show(note)}; {c.shown}")
    if c.rc != 0:
        return Trial((c,), (state in ("old", "new"), f"folder left {state}"))
    ok = eval_check(ctx, d, c.stdout)
    return Trial((c,), (state == "new" and ok[0], f"folder left {state}; {ok[1]}"))


def stray_tmp_case(ctx: Ctx, d: Path) -> Trial:
    """A run killed mid-write, then a complete rerun: no temporary file may remain."""
    r = d / "r"
    note = killed_run(ctx, d, ctx.base["t0"], r)
    c = ctx.cli("run", ctx.base["t0"], "--out", r)
    c = dataclasses.replace(c, shown=f"{ctx.show(note)}; {c.shown}")
    if c.rc != 0:
        return Trial((c,))
    lock = f".{r.name}.lock"  # the lock file a clean run leaves too (HEAD)
    stray = [str(p.relative_to(d)) for p in d.rglob("*") if p.name != lock and (
        "tmp" in p.name.lower() or (p.name.startswith(".") and p.parent == d))]
    whole = folder_whole(r)
    ok = whole[0] and not stray
    return Trial((c,), (ok, f"stray: {', '.join(stray)[:120]}" if stray else whole[1] or "clean"))


def concurrent_case(ctx: Ctx, d: Path) -> Trial:
    """Two runs (sessions t0 and t1) on one --out at once: neither result may be lost."""
    r = d / "r"
    procs = [ctx.popen("run", ctx.base[b], "--out", r) for b in ("t0", "t1")]
    t0 = time.perf_counter()
    cmds = sorted((finish(p, shown, t0, ctx.timeout_s) for p, shown in procs),
                  key=lambda c: c.rc == 0, reverse=True)
    kept = [which(x, ctx) for x in (r, Path(f"{r}.prev")) if x.exists()]
    if all(c.rc == 0 for c in cmds):
        return Trial(tuple(cmds), ({"old", "new"} <= set(kept),
                                   f"both exit 0; kept: {', '.join(kept) or 'nothing'}"))
    return Trial(tuple(cmds), (any(k in ("old", "new") for k in kept), f"kept: {kept}"))


def rerun_case(ctx: Ctx, d: Path) -> Trial:
    """A rerun of another session over a result: the new one whole, the old one kept."""
    r = ref_copy(ctx, d)
    c = ctx.cli("run", ctx.base["t1"], "--out", r)
    if c.rc != 0:
        return Trial((c,))
    prev = Path(f"{r}.prev")
    kept = prev.exists() and which(prev, ctx) == "old"
    state = which(r, ctx)
    ok = state == "new" and kept
    return Trial((c,), (ok, f"result {state}; old result {'kept' if kept else 'lost'}"))


def stale_case(ctx: Ctx, d: Path) -> Trial:
    """A rerun with fewer tracks over a result: no stale track may remain."""
    s = copy_base(ctx, "t0", d)
    edit_npz(s / "lidar/people.npz", lambda z: z.update(
        {k: z[k][:2] for k in ("track_ids", "keypoints_w", "keypoint_conf", "body_pose",
                               "num_points")}))
    r = ref_copy(ctx, d, name="out")
    c = ctx.cli("run", s, "--out", r)
    if c.rc != 0:
        return Trial((c,))
    return Trial((c,), compare(metrics(r, ctx.base["t0"]), ctx.ref[("t0", "offline")]))


def sigint_case(ctx: Ctx, d: Path) -> Trial:
    """Ctrl-C in the solve: exit 130 with one line, nothing half-written."""
    r = d / "r"
    p, shown = ctx.popen("run", ctx.base["t0"], "--out", r)
    t0, err = time.perf_counter(), []

    def read():  # stderr, until the solve's progress bar shows
        while chunk := p.stderr.read(1):
            err.append(chunk)
            if chunk == "]" and "offline graph" in "".join(err[-400:]):
                break
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(ctx.timeout_s)
    at = time.perf_counter() - t0
    os.killpg(p.pid, signal.SIGINT)
    c = finish(p, shown + f" (SIGINT in the solve, at {at:.1f} s)", t0, ctx.timeout_s)
    c = dataclasses.replace(c, stderr="".join(err) + c.stderr)
    if c.rc == 0:
        return Trial((c,), (False, "exit 0: the run went on after Ctrl-C"))
    ok = (not r.exists()) or folder_whole(r)[0]
    return Trial((c,), (ok, "out absent or whole" if ok else f"out left: {folder_whole(r)[1]}"),
                 error_rcs=frozenset({2, 130}))


def umask_case(ctx: Ctx, d: Path) -> Trial:
    r = d / "r"
    c = ctx.cli("run", ctx.base["t0"], "--out", r, umask=0o022)
    if c.rc != 0:
        return Trial((c,))
    modes = {oct(p.stat().st_mode & 0o777) for p in r.rglob("*") if p.is_file()}
    ok = all(int(m, 8) & 0o044 == 0o044 for m in modes)
    return Trial((c,), (ok, f"file modes {sorted(modes)} under umask 022"))


def other_cases() -> list[tuple[str, Callable]]:
    return [
        ("--out is a file", out_case("file")),
        ("--out under a file", out_case("under a file")),
        ("--out /proc/x", out_case("proc")),
        ("--out not writable (no CAP_DAC_OVERRIDE)", out_case("ro")),
        ("eval with the wrong --gt (another seed)", wrong_gt_case),
        ("eval, a camera with invalid frames", invalid_frame_case),
        ("eval, --gt without ground truth", no_gt_case),
        ("eval, result folder missing",
         lambda ctx, d: plain(ctx, d, "eval", d / "nope", "--gt", ctx.base["t0"])),
        ("rerun killed mid-write, then eval", killed_rerun_case),
        ("stray temporary files after a kill", stray_tmp_case),
        ("two runs on one --out at once", concurrent_case),
        ("rerun over an existing result", rerun_case),
        ("rerun with fewer tracks (stale tracks)", stale_case),
        ("Ctrl-C during the solve", sigint_case),
        ("output modes under umask 022", umask_case),
    ]


# ---------------------------------------------------------------------------- configs


def config_case(cfg, *, base: str = "t0", mode: str = "offline", must_complain: bool = True,
                write_file: bool = True):
    def case(ctx: Ctx, d: Path) -> Trial:
        c_path = d / "c.yaml"
        if write_file:
            c_path.write_text(cfg if isinstance(cfg, str) else yaml.safe_dump(cfg))
        out = d / "out"
        c = ctx.cli("run", ctx.base[base], "--mode", mode, "--config", c_path, "--out", out)
        ok = compare(metrics(out, ctx.base[base]), ctx.ref[(base, mode)]) if c.rc == 0 else None
        return Trial((c,), ok, must_complain, (base, mode))
    return case


def config_cases() -> list[tuple[str, Callable]]:
    nan = float("nan")
    g = lambda sec, key, v: {"graph": {sec: {key: v}}}  # noqa: E731
    return [
        ("graph.lidar.sigma_m: .nan (online)", config_case(g("lidar", "sigma_m", nan),
                                                           base="h", mode="online")),
        ("graph.lidar.sigma_m: -0.09", config_case(g("lidar", "sigma_m", -0.09))),
        ("sigma_accel_mps2: -60", config_case(g("joint_smoothness", "sigma_accel_mps2", -60.0))),
        ("reprojection.sigma_px: 0", config_case(g("reprojection", "sigma_px", 0.0))),
        ("solver.max_iterations: -5", config_case(g("solver", "max_iterations", -5))),
        ("online.lag_s: -1 (online)", config_case({"online": {"lag_s": -1.0}}, base="h",
                                                  mode="online")),
        ("pcm.keypoints.min_conf_2d: 2.0", config_case({"pcm": {"keypoints": {
            "min_conf_2d": 2.0}}})),
        ("unknown key graph.lidar.sigma_mm", config_case(g("lidar", "sigma_mm", 0.1))),
        ("solver.max_iterations: 'thirty'", config_case(g("solver", "max_iterations", "thirty"))),
        ("bad YAML syntax", config_case("graph: {lidar: [sigma_m: 1\n")),
        ("section path to a missing file", config_case({"graph": "nope.yaml"})),
        ("--config file missing", config_case("", write_file=False)),
        ("a list, not a mapping", config_case("- 1\n- 2\n")),
        ("empty config file (the defaults)", config_case("", must_complain=False)),
    ]


def result_cases() -> list[tuple[str, Callable]]:
    def mixed(ctx, d):
        r = ref_copy(ctx, d)
        shutil.copy(ctx.root / "ref/t1_offline/people/track_0/joints.npz",
                    r / "people/track_0/joints.npz")
        return eval_flow(ctx, d, r, ctx.base["t0"], must_complain=True)

    def truncated(ctx, d):
        r = ref_copy(ctx, d)
        truncate(0.5)(r / "people/track_1/joints.npz")
        return eval_flow(ctx, d, r, ctx.base["t0"], must_complain=True)

    def garbage(ctx, d):
        r = ref_copy(ctx, d)
        (r / "result.json").write_bytes(bad_bytes(500, 3))
        return eval_flow(ctx, d, r, ctx.base["t0"], must_complain=True)

    return [("a track from another run (mixed folder)", mixed),
            ("a track's joints.npz truncated", truncated),
            ("result.json garbage", garbage)]


# ---------------------------------------------------------------------------- main

BASES = {
    "t0": ("--scene", "tiny", "--seed", "0"),
    "t1": ("--scene", "tiny", "--seed", "1"),
    "h": ("--scene", "humanm3_like", "--persons", "3", "--cameras", "2", "--frames", "40",
          "--seed", "0"),
    "t100": ("--scene", "tiny", "--frames", "100", "--seed", "3"),
}
REFS = (("t0", "offline"), ("t1", "offline"), ("h", "offline"), ("h", "online"),
        ("t100", "offline"))


def setup(ctx: Ctx) -> None:
    """Simulate the clean sessions; run each reference (its metrics and its warnings)."""
    for name, args in BASES.items():
        out = ctx.root / "base" / name
        c = ctx.cli("simulate", *args, "--out", out)
        if c.rc != 0:
            sys.exit(f"simulate {name} failed:\n{c.stderr[-2000:]}")
        ctx.base[name] = out
    for base, mode in REFS:
        out = ctx.root / "ref" / f"{base}_{mode}"
        v = ctx.cli("validate", ctx.base[base])
        r = ctx.cli("run", ctx.base[base], "--mode", mode, "--out", out)
        if r.rc != 0:
            sys.exit(f"reference run {base} {mode} failed:\n{r.stderr[-2000:]}")
        ctx.ref[(base, mode)] = metrics(out, ctx.base[base])
        ctx.ref_warnings[(base, mode)] = {norm_warning(w) for w in warnings_of(v) + warnings_of(r)}
    e = ctx.cli("eval", ctx.root / "ref/t0_offline", "--gt", ctx.base["t0"], "--json",
                ctx.root / "ref/t0_eval.json")
    if e.rc != 0:
        sys.exit(f"reference eval failed:\n{e.stderr[-2000:]}")


def all_cases() -> list[tuple[str, str, Callable]]:
    return ([("session", n, f) for n, f in session_cases() + other_cases()]
            + [("config", n, f) for n, f in config_cases()]
            + [("result", n, f) for n, f in result_cases()])


def run_case(ctx: Ctx, i: int, group: str, name: str, fn: Callable) -> Outcome:
    d = ctx.root / "cases" / f"{i:03d}"
    d.mkdir(parents=True)
    t0 = time.perf_counter()
    try:
        trial = fn(ctx, d)
        klass, note = classify(trial, ctx.ref_warnings[trial.ref])
        shown = tuple(c.shown for c in trial.cmds)
        tail = tuple(ctx.show(s) for s in trial.cmds[-1].stderr.strip().splitlines()[-6:])
    except Exception as e:  # noqa: BLE001 - a broken case must not stop the corpus
        klass, note, shown, tail = "script error", f"{type(e).__name__}: {e}"[:200], (), ()
    return Outcome(group, name, klass, ctx.show(note), shown, time.perf_counter() - t0, tail)


def commit_of(code: Path) -> str:
    p = subprocess.run(["git", "-C", str(code), "rev-parse", "--short", "HEAD"],
                       capture_output=True, text=True)
    return p.stdout.strip() or "unknown"


def report(outcomes: list[Outcome], label: str) -> dict:
    counts = Counter(o.klass for o in outcomes)
    groups = Counter(o.group for o in outcomes)
    print(f"\n{label}: {len(outcomes)} cases ({', '.join(f'{n} {g}' for g, n in groups.items())})")
    print(" | ".join(f"{k} {counts.get(k, 0)}" for k in CLASSES
                     + tuple(sorted(set(counts) - set(CLASSES)))))
    silent = sum(1 for o in outcomes if o.klass == "silent wrong"
                 and o.note == "accepted without a word")
    print(f"(silent wrong: {silent} accepted without a word where a warning or error is due, "
          f"{counts.get('silent wrong', 0) - silent} with output that fails its check)\n")
    w = max(len(o.name) for o in outcomes)
    for o in outcomes:
        print(f"{o.group:7s} {o.name:{w}s}  {o.klass:12s}  {o.note[:110]}")
    return {"counts": {k: counts.get(k, 0) for k in sorted(set(CLASSES) | set(counts))},
            "accepted_without_a_word": silent}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--code", type=Path, default=Path(__file__).resolve().parents[1],
                    help="checkout whose freecap_graph is tested (default: this repository)")
    ap.add_argument("--json", type=Path, help="write the outcomes here")
    ap.add_argument("--only", action="append",
                    help="run the cases whose name contains this (repeatable)")
    ap.add_argument("--keep", action="store_true", help="keep the work folder")
    ap.add_argument("--timeout-s", type=float, default=180.0, help="per command")
    args = ap.parse_args()
    if os.nice(0) < 10:
        os.nice(10 - os.nice(0))
    root = Path(tempfile.mkdtemp(prefix="bad_input_corpus_"))
    ctx = Ctx(args.code.resolve(), root, args.timeout_s)
    label = f"{args.code} @ {commit_of(args.code)}"
    t0 = time.perf_counter()
    try:
        setup(ctx)
        cases = [c for c in all_cases() if not args.only
                 or any(o in c[1] for o in args.only)]
        outcomes = []
        for i, (group, name, fn) in enumerate(cases):
            o = run_case(ctx, i, group, name, fn)
            outcomes.append(o)
            print(f"[{i + 1}/{len(cases)}] {o.klass:12s} {name} ({o.wall_s:.1f} s)",
                  file=sys.stderr, flush=True)
        summary = report(outcomes, label)
        wall = time.perf_counter() - t0
        print(f"\nwall time {wall:.0f} s; work folder {root}{'' if args.keep else ' (removed)'}")
        if args.json:
            args.json.write_text(json.dumps({
                "code": str(args.code), "commit": commit_of(args.code), "wall_s": wall,
                **summary, "cases": [dataclasses.asdict(o) for o in outcomes]}, indent=1))
    finally:
        if not args.keep:
            for p in (root / "cases").rglob("ro") if (root / "cases").exists() else ():
                p.chmod(0o755)
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
