"""What every benchmark shares: the seed-list parser (JSON goes through ``io.jsonio``)."""

from __future__ import annotations

from freecap_graph.io.errors import InputError


def parse_seeds(text: str) -> list[int]:
    """``"0-19"``, ``"3"``, ``"0-4,10,12-13"`` -> list of ints (InputError if malformed)."""
    out: list[int] = []
    for part in text.split(","):
        part = part.strip()
        try:
            if "-" in part:
                a, b = part.split("-", 1)
                lo, hi = int(a), int(b)
                if hi < lo:
                    raise ValueError
                out.extend(range(lo, hi + 1))
            else:
                out.append(int(part))
        except ValueError:
            raise InputError("--seeds", part or text, "expected N, A-B or a comma list of "
                             "them (e.g. 0-19)") from None
    if not out:
        raise InputError("--seeds", text, "no seeds")
    return out
