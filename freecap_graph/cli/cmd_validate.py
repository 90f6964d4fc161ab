"""``freecap validate SESSION_DIR``: check a session folder and print a summary."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("validate", help="check a session folder and print a summary")
    p.add_argument("session", help="session folder (with session.yaml)")
    p.add_argument("--allow-outside-paths", action="store_true",
                   help="let the manifest name files outside the session folder ('..', "
                        "absolute paths, symlinks leaving it); refused by default")
    p.set_defaults(func=run)


def run(args) -> int:
    from freecap_graph.io.session import read_session, summarize

    session = read_session(args.session, allow_outside=args.allow_outside_paths)
    print(summarize(session).format())
    print("OK")
    return 0
