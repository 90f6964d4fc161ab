"""``freecap export RESULT_DIR --format bvh|amass|tum|csv [--out DIR]``: the field's formats.

Formats (details in ``freecap_graph.export.exporter``): ``bvh`` per person with an SMPL fit
(Y-up, metres, SMPL joint names; imports into Blender with its default axes), ``amass`` the
SMPL fits as AMASS ``.npz``, ``tum`` the camera trajectories (for evo), ``csv`` joints and
camera poses as tables. The output folder defaults to ``RESULT_DIR/export/<format>``.
"""

from __future__ import annotations

from pathlib import Path


def register(sub) -> None:
    from freecap_graph.export import EXPORT_FORMATS

    p = sub.add_parser("export", help="write a result as BVH, AMASS, TUM or CSV")
    p.add_argument("result", help="result folder written by `freecap run`")
    p.add_argument("--format", required=True, choices=EXPORT_FORMATS, dest="fmt")
    p.add_argument("--out", help="output folder (default RESULT/export/<format>)")
    p.add_argument("--body-model", default=None,
                   help="bvh: built-in body model name or SMPL-format .npz (default: the model "
                        "named in each amass.npz, anny24 if none)")
    p.set_defaults(func=run)


def run(args) -> int:
    from freecap_graph.export.exporter import export_result
    from freecap_graph.export.result import read_result

    result = read_result(args.result)
    out = Path(args.out) if args.out else Path(args.result) / "export" / args.fmt
    summary = export_result(result, args.fmt, out, body_model=args.body_model)
    for f in summary.files:
        print(f)
    print(f"wrote {len(summary.files)} {args.fmt} file(s) to {summary.out_dir}"
          + (f"; skipped {len(summary.skipped)} (see warnings)" if summary.skipped else ""))
    return 0
