"""Draw docs/pipeline.png, the README's one-picture overview of the pipeline."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

BOXES = [
    ("LiDAR sweeps\n(10 Hz, world frame)", 0.02, 0.62, "#dbe9f6"),
    ("moving cameras\n(30 fps, own clocks,\nunknown poses)", 0.02, 0.18, "#dbe9f6"),
    ("front-ends\nLiDAR: 3D keypoints + body pose\ncamera: 2D keypoints + body pose", 0.22, 0.40, "#fde9d9"),
    ("PCM\npose-aware matching,\nclock offset, PnP\n-> associations, coarse wTc(t)", 0.45, 0.40, "#e2f0d9"),
    ("factor graph (GTSAM)\nwTc(c,t) + joints(p,j,t)\nreprojection, LiDAR, smoothness,\nbones, landmarks\noffline LM | online fixed-lag", 0.68, 0.40, "#fff2cc"),
    ("SMPL solver\nregressor + fit\n-> theta, beta, T", 0.68, 0.05, "#ead1dc"),
    ("outputs\nAMASS npz, joints, TUM,\nassociations, report,\nBVH, rerun, PNG", 0.88, 0.40, "#d9d2e9"),
]


def main() -> None:
    fig, ax = plt.subplots(figsize=(14, 5), dpi=100)
    ax.set_xlim(0, 1.06)
    ax.set_ylim(0, 1)
    ax.axis("off")
    centres = {}
    for text, x, y, color in BOXES:
        w, h = (0.17 if x < 0.8 else 0.16), 0.3
        ax.add_patch(FancyBboxPatch((x, y), w, h, boxstyle="round,pad=0.01", fc=color, ec="#444"))
        ax.text(x + w / 2, y + h / 2, text, ha="center", va="center", fontsize=7.5)
        centres[text.split("\n")[0]] = (x, y, w, h)

    def arrow(a, b, dy_a=0.5, dy_b=0.5):
        xa, ya, wa, ha = centres[a]
        xb, yb, wb, hb = centres[b]
        ax.add_patch(FancyArrowPatch((xa + wa, ya + ha * dy_a), (xb, yb + hb * dy_b),
                                     arrowstyle="-|>", mutation_scale=14, color="#333"))
    arrow("LiDAR sweeps", "front-ends", 0.5, 0.75)
    arrow("moving cameras", "front-ends", 0.5, 0.25)
    arrow("front-ends", "PCM")
    arrow("PCM", "factor graph (GTSAM)")
    arrow("factor graph (GTSAM)", "outputs")
    xa, ya, wa, ha = centres["factor graph (GTSAM)"]
    xs, ys, ws, hs = centres["SMPL solver"]
    ax.add_patch(FancyArrowPatch((xa + wa / 2, ya), (xs + ws / 2, ys + hs), arrowstyle="-|>",
                                 mutation_scale=14, color="#333"))
    ax.add_patch(FancyArrowPatch((xs + ws, ys + hs / 2), (0.88, 0.45), arrowstyle="-|>",
                                 mutation_scale=14, color="#333"))
    ax.set_title("freecap-graph: calibration-free multi-person capture from one LiDAR + moving cameras")
    out = Path(__file__).resolve().parent.parent / "docs" / "pipeline.png"
    fig.savefig(out, bbox_inches="tight")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
