"""``freecap validate SESSION_DIR``: check a session folder and print a summary."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("validate", help="check a session folder and print a summary")
    p.add_argument("session", help="session folder (with session.yaml)")
    p.set_defaults(func=run)


def run(args) -> int:
    from freecap_graph.io.session import read_session, summarize

    session = read_session(args.session)
    print(summarize(session).format())
    print("OK")
    return 0
