"""``freecap import RECORDING --out SESSION``: a recording (docs/RECORDING.md) as a session.

RECORDING is a ``recording.yaml`` manifest or a folder holding one. The session keeps the
raw sweeps (levelled) and each camera's 2D tracks; its LiDAR people are computed by the
learned front-end when it runs (``freecap run SESSION`` picks it).
"""

from __future__ import annotations

import logging


def register(sub) -> None:
    p = sub.add_parser("import", help="import a recording (LiDAR sweeps + videos, "
                                      "recording.yaml) as a session")
    p.add_argument("recording", help="recording.yaml, or a folder holding one")
    p.add_argument("--out", required=True, help="session folder to write")
    p.set_defaults(func=run)


def run(args) -> int:
    from tqdm import tqdm

    from freecap_graph.io.recording_manifest import read_recording_manifest
    from freecap_graph.io.session import write_session
    from freecap_graph.pipeline.recording import import_recording

    log = logging.getLogger("freecap.import")
    manifest = read_recording_manifest(args.recording)
    quiet = logging.getLogger().level > logging.INFO
    bars: dict[str, tqdm] = {}

    def progress(stage: str, done: int, total: int) -> None:
        bar = bars.get(stage)
        if bar is None:
            bar = bars[stage] = tqdm(total=total, desc=f"import {stage}",
                                     unit="sweep" if stage == "lidar" else "frame",
                                     disable=quiet)
        bar.update(done - bar.n)

    try:
        session, rep = import_recording(manifest, progress)
    finally:
        for b in bars.values():
            b.close()
    out = write_session(session, args.out)
    log.info("LiDAR: %d sweeps at %.2f Hz (%s), %d points; levelled: tilt %.2f deg, sensor "
             "%.2f m above the ground", rep.lidar_sweeps, rep.lidar_rate_hz,
             rep.lidar_time_source, rep.lidar_points, rep.level_tilt_deg, rep.level_height_m)
    for line in rep.cameras:
        log.info("%s", line)
    if any(c.intrinsics_approximate for c in session.recording.cameras):
        log.warning("approximate intrinsics (a field of view): camera poses and joints are "
                    "less certain than the solver's sigmas say")
    log.info("wrote %s; next: freecap run %s --out RESULT", out, out)
    return 0
