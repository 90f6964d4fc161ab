"""``freecap simulate``: simulate a session (one LiDAR, moving cameras) with ground truth.

    freecap simulate --scene NAME_OR_YAML [--motion FILE.bvh ...] [--joint-map FILE.yaml]
                     [--persons N] [--cameras C] [--frames F] [--render]
                     [--recording DIR] --seed S --out DIR
"""

from __future__ import annotations

import logging
from pathlib import Path

logger = logging.getLogger(__name__)


def register(sub) -> None:
    p = sub.add_parser("simulate", help="simulate a LiDAR + moving-camera session with ground "
                                        "truth")
    p.add_argument("--scene", required=True,
                   help="preset (tiny, humanm3_like, freemotion_like) or a scene YAML file")
    p.add_argument("--motion", nargs="+", action="extend", default=[], metavar="FILE",
                   help="BVH clip(s) (or AMASS .npz) for the people, handed out in turn")
    p.add_argument("--joint-map", metavar="FILE.yaml",
                   help="explicit BVH joint names for the --motion BVH files, one "
                        "'smpl_joint: BVH joint' per line (e.g. 'left_hip: Thigh_L'); the "
                        "joints it leaves out are matched by name as usual")
    p.add_argument("--persons", type=int, help="override people.count")
    p.add_argument("--cameras", type=int, help="override cameras.count")
    p.add_argument("--frames", type=int, help="override lidar.frames (sweeps)")
    p.add_argument("--render", action="store_true",
                   help="also write preview images cameras/<id>/frames/%%06d.png")
    p.add_argument("--recording", metavar="DIR",
                   help="also write the session as a recording (docs/RECORDING.md) in DIR: "
                        "PCD sweeps and a ROS2 bag, one video per camera, calibration files, "
                        "recording.yaml, and the ground truth in DIR/ground_truth")
    p.add_argument("--window-s", type=float, default=None,
                   help="write a long session as overlapping windows OUT/w000, w001, ... "
                        "(each a session; no raw scans), for 'freecap run OUT --windows'")
    p.add_argument("--overlap-s", type=float, default=5.0, help="window overlap (s)")
    p.add_argument("--seed", type=int, required=True, help="random seed")
    p.add_argument("--out", required=True, help="output session folder")
    p.set_defaults(func=run)


def load_motion(path: str, model, fps: float, joint_map=None):
    """A motion file as a ``Motion`` at ``fps``: BVH (retargeted, with ``joint_map``, a
    ``bvh_mapping.JointMap``, if given) or AMASS ``.npz``."""
    from freecap_graph.body.amass import load_amass_npz
    from freecap_graph.body.retarget import retarget_bvh
    from freecap_graph.io.errors import InputError

    p = Path(path)
    if not p.is_file():
        raise InputError(p, "motion", "file not found")
    try:
        if p.suffix.lower() == ".bvh":
            res = retarget_bvh(p, model=model, fps=fps, joint_map=joint_map)
            logger.info("%s: retargeted (unit %s), mean joint error %.1f mm", p,
                        res.unit_name, 1000 * res.joint_error_m)
            return res.motion
        if p.suffix.lower() == ".npz":
            return load_amass_npz(p, model=model).resample(fps)
    except ValueError as e:
        if isinstance(e, InputError):
            raise
        raise InputError(p, "motion", str(e)) from None
    raise InputError(p, "motion", f"unsupported motion file type {p.suffix!r} (.bvh or .npz)")


def run(args) -> int:
    import cv2
    from tqdm import tqdm

    from freecap_graph.body.model import load_body_model
    from freecap_graph.io.session import summarize, write_session
    from freecap_graph.sim.params import load_scene_params
    from freecap_graph.sim.render import render_camera
    from freecap_graph.sim.simulate import run_simulation

    params = load_scene_params(args.scene).with_overrides(
        persons=args.persons, cameras=args.cameras, frames=args.frames)
    joint_map = None
    if args.joint_map is not None:
        from freecap_graph.body.bvh_mapping import read_joint_map

        joint_map = read_joint_map(args.joint_map)
    model = load_body_model("anny24")
    motions = [load_motion(m, model, params.people.motion_rate_hz, joint_map)
               for m in args.motion]
    if args.window_s is not None:
        return _run_windows(args, params, model, motions)
    if args.recording is not None:
        from freecap_graph.sim.recording import check_recording_target

        check_recording_target(params, args.recording)
    with tqdm(total=1, desc="scene", leave=False, disable=getattr(args, "quiet", False)) as bar:
        current = ["scene"]

        def progress(stage: str, done: int, total: int) -> None:
            if stage != current[0]:
                current[0] = stage
                bar.reset(total=total)
                bar.set_description(stage)
            bar.update(done - bar.n)

        result = run_simulation(params, args.seed, motions=motions, model=model,
                                progress=progress)
    out = write_session(result.session, args.out)
    if args.render:
        for cam in tqdm(result.cameras, desc="render", unit="camera", leave=False,
                        disable=getattr(args, "quiet", False)):
            folder = out / "cameras" / cam.camera_id / "frames"
            folder.mkdir(parents=True, exist_ok=True)
            for k, img in render_camera(result.scene, cam, model, params.render):
                if not cv2.imwrite(str(folder / f"{k:06d}.png"), img):
                    raise OSError(f"could not write {folder / f'{k:06d}.png'}")
    if args.recording is not None:
        _write_recording(args, params, model, result)
    print(summarize(result.session).format())
    print("stages: " + ", ".join(f"{k} {v:.2f} s" for k, v in result.stage_times_s.items()))
    print(f"wrote {out}")
    return 0


def _write_recording(args, params, model, result) -> None:
    import time

    from tqdm import tqdm

    from freecap_graph.sim.recording import write_recording

    quiet = getattr(args, "quiet", False)
    stages = ["lidar files"] + [f"video {c.camera_id}" for c in result.cameras]
    totals = [len(result.session.lidar_people.timestamps_s)] + [len(c.times_s)
                                                               for c in result.cameras]
    bars = {s: tqdm(total=n, desc=s, position=i, leave=False, disable=quiet)
            for i, (s, n) in enumerate(zip(stages, totals))}

    def progress(stage: str, done: int, total: int) -> None:
        bar = bars.get(stage)
        if bar is not None:
            bar.update(done - bar.n)

    t0 = time.perf_counter()
    try:
        rep = write_recording(result, params, args.seed, args.recording, model=model,
                              progress=progress)
    finally:
        for bar in bars.values():
            bar.close()
    frames = sum(rep.camera_frames.values())
    w, h = rep.video_size_px
    print(f"recording: {rep.lidar_sweeps} sweeps, {frames} frames in {len(rep.camera_frames)} "
          f"videos at {w}x{h} (render " + ", ".join(
              f"{c} {1000 * s:.0f} ms" for c, s in rep.render_s_per_frame.items())
          + " per frame); " + ", ".join(f"{k} {v:.1f} s" for k, v in rep.stage_times_s.items())
          + f"; {time.perf_counter() - t0:.1f} s in all")
    print(f"wrote {rep.folder} (stamps start at {rep.time_origin_s:g} s on both clocks)")


def _run_windows(args, params, model, motions) -> int:
    import dataclasses

    from tqdm import tqdm

    from freecap_graph.io.errors import InputError
    from freecap_graph.io.session import write_session
    from freecap_graph.sim.simulate import simulate_windows

    if args.render:
        raise InputError("--render", "--window-s", "windows are written without preview images")
    if args.recording is not None:
        raise InputError("--recording", "--window-s", "a recording is written whole, not in "
                                                      "windows")
    params = dataclasses.replace(params, lidar=dataclasses.replace(params.lidar,
                                                                   save_points="none"))
    out = Path(args.out)
    n = 0
    step = max(args.window_s - args.overlap_s, 1e-9)
    total = max(1, round((params.duration_s - args.overlap_s) / step + 0.499))
    with tqdm(total=total, desc="windows", disable=getattr(args, "quiet", False)) as bar:
        for w in simulate_windows(params, args.seed, args.window_s, args.overlap_s,
                                  motions=motions, model=model):
            write_session(w, out / f"w{n:03d}")
            n += 1
            bar.update(1)
    logger.info("wrote %d windows to %s", n, out)
    return 0
