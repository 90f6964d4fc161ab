"""``freecap view RESULT_DIR [--session SESSION_DIR] [--out DIR]``: recording and figures.

Writes a rerun recording (``recording.rrd``: open it with ``rerun recording.rrd``) and PNG
figures readable without any viewer (``freecap_graph.viz.view`` lists them). The output
folder defaults to ``RESULT_DIR/view``. With ``--session`` the recording also holds the
point clouds, 2D detections, camera frustums and ground truth, and the reprojection and
error figures are drawn. Prints the files, then one path check line per camera (path
length, peak speed, height range; ``freecap_graph.evaluation.plausibility``).
"""

from __future__ import annotations

import sys
from pathlib import Path


def register(sub) -> None:
    p = sub.add_parser("view", help="write a rerun recording and PNG figures of a result")
    p.add_argument("result", help="result folder written by `freecap run`")
    p.add_argument("--session", help="the session folder the run used (detections, "
                                     "intrinsics, scans, ground truth)")
    p.add_argument("--out", help="output folder (default RESULT/view)")
    p.add_argument("--frames", type=int, default=3, metavar="N",
                   help="reprojection figures per camera (default 3)")
    p.add_argument("--no-rrd", action="store_true", help="figures only")
    p.set_defaults(func=run)


def run(args) -> int:
    from freecap_graph.export.result import read_result
    from freecap_graph.io.session import read_session
    from freecap_graph.viz.view import write_view

    if args.frames < 0:
        print("freecap view: error: --frames must be >= 0", file=sys.stderr)
        return 2
    if not args.no_rrd:
        try:
            import rerun  # noqa: F401
        except ModuleNotFoundError:
            print("freecap view: error: the rerun recording needs rerun-sdk: "
                  "pip install rerun-sdk (or pass --no-rrd)", file=sys.stderr)
            return 2
    result = read_result(args.result)
    session = read_session(args.session) if args.session else None
    out = Path(args.out) if args.out else Path(args.result) / "view"
    summary = write_view(result, out, session, args.session, rrd=not args.no_rrd,
                         frames_per_camera=args.frames)
    if summary.rrd is not None:
        print(summary.rrd)
    for f in summary.figures:
        print(f)
    for c in summary.cameras:
        print(c.line())
    return 0
