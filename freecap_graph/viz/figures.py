"""Matplotlib figures of a run, readable without any viewer.

Figures are built on ``matplotlib.figure.Figure`` with the Agg canvas (no pyplot, no global
backend state) and saved at an exact pixel size: ``pixel_figure(w, h)`` gives a PNG of
``w x h`` pixels. Colours: one per LiDAR track (tab10, in the result's order); ground truth
is grey and dashed.
"""

from __future__ import annotations

import io
import textwrap
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from freecap_graph.core.skeleton import SMPL24, Skeleton
from freecap_graph.io.atomic import atomic_write_bytes
from freecap_graph.viz.geometry import (
    CameraErrorSeries,
    JointErrorSeries,
    ReprojectionFrame,
    skeleton_edges,
)

DPI = 100
GT_COLOR = "0.45"
UNMATCHED_COLOR = "0.6"


def track_color(index: int) -> tuple[float, float, float]:
    """RGB in [0, 1] of the ``index``-th track (tab10, cycled)."""
    from matplotlib import colormaps

    return tuple(colormaps["tab10"](index % 10)[:3])


def pixel_figure(width_px: int, height_px: int, dpi: int = DPI) -> Figure:
    """A figure that saves to exactly ``width_px x height_px`` pixels at its own dpi.

    (Agg truncates the canvas size to whole pixels; the quarter pixel added here keeps a
    size like 3.21 in x 100 dpi from landing on 320.99999.)
    """
    fig = Figure(figsize=((width_px + 0.25) / dpi, (height_px + 0.25) / dpi), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def png_bytes(fig: Figure) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=fig.dpi)
    return buf.getvalue()


def save_png(fig: Figure, path: str | Path) -> Path:
    """Write ``fig`` as a PNG atomically (no ``bbox_inches``: the size stays exact)."""
    atomic_write_bytes(path, png_bytes(fig))
    return Path(path)


# --- top-down trajectories ------------------------------------------------------------------

CAMERA_MARKERS = ("^", "v", "D", "P", "X", "*")
WARNING_COLOR = "#b00020"
_NOTE_WRAP_CHARS = 120


def topdown_figure(people: list[tuple[int, np.ndarray]],
                   cameras: list[tuple[str, np.ndarray]],
                   gt_people: list[tuple[int, np.ndarray]] = (),
                   gt_cameras: list[tuple[str, np.ndarray]] = (),
                   size_px: tuple[int, int] = (1000, 1000),
                   camera_notes: Sequence[tuple[str, bool]] = ()) -> Figure:
    """Trajectories seen from above (world x, y; z is up).

    Estimated tracks are solid in their colours (o start, square end), estimated cameras
    black with one start marker each and their viewing direction (camera z axis) drawn at
    a few frames; ground truth is grey, dashed for people and dotted for cameras. The
    legend sits to the right of the plot, the camera notes under it.

    Args:
        people: (track id, (K, 3) pelvis positions, NaN where unknown) per track.
        cameras: (camera id, (F, 4, 4) wTc at valid frames) per camera.
        gt_people: (person id, (K, 3)) true pelvis paths.
        gt_cameras: (camera id, (F, 4, 4)) true poses.
        size_px: PNG size.
        camera_notes: (line, is_warning) under the plot, e.g. each camera's path check
            (``evaluation.plausibility.CameraPlausibility.line``); warnings in red.
    """
    fig = pixel_figure(*size_px)
    rows = sum(len(textwrap.wrap(t, _NOTE_WRAP_CHARS)) or 1 for t, _ in camera_notes)
    bottom = 0.07 + 0.018 * rows
    ax = fig.add_axes([0.08, bottom, 0.70, 0.93 - bottom])
    for pid, path in gt_people:
        ax.plot(path[:, 0], path[:, 1], ls="--", lw=1.2, color=GT_COLOR)
        ok = np.flatnonzero(np.isfinite(path).all(-1))
        if ok.size:
            ax.plot(*path[ok[0], :2], "o", mfc="none", mec=GT_COLOR, ms=9)
    for cid, T in gt_cameras:
        ax.plot(T[:, 0, 3], T[:, 1, 3], ls=":", lw=2.2, color=GT_COLOR)
    if gt_people:
        ax.plot([], [], ls="--", color=GT_COLOR, label="true people")
    if gt_cameras:
        ax.plot([], [], ls=":", lw=2.2, color=GT_COLOR, label="true cameras")
    for i, (tid, path) in enumerate(people):
        c = track_color(i)
        ax.plot(path[:, 0], path[:, 1], "-", lw=2.0, color=c, label=f"track {tid}")
        ok = np.flatnonzero(np.isfinite(path).all(-1))
        if ok.size:
            ax.plot(*path[ok[0], :2], "o", color=c, ms=6)
            ax.plot(*path[ok[-1], :2], "s", color=c, ms=6)
    span = _span(people, cameras)
    for k, (cid, T) in enumerate(cameras):
        if not len(T):
            continue
        mk = CAMERA_MARKERS[k % len(CAMERA_MARKERS)]
        ax.plot(T[:, 0, 3], T[:, 1, 3], "-", lw=1.5, color="k", alpha=0.8)
        ax.plot(T[0, 0, 3], T[0, 1, 3], mk, color="k", ms=9, label=f"camera {cid} (start)")
        ax.annotate(cid, T[0, :2, 3], textcoords="offset points", xytext=(-8, -16),
                    ha="right", fontsize=10, fontweight="bold",
                    bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none", "pad": 1})
        idx = np.unique(np.linspace(0, len(T) - 1, min(len(T), 6)).round().astype(int))
        d = T[idx, :2, 2]
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        d = np.where(n > 1e-9, d / np.maximum(n, 1e-9), 0.0) * 0.06 * span
        ax.quiver(T[idx, 0, 3], T[idx, 1, 3], d[:, 0], d[:, 1], angles="xy",
                  scale_units="xy", scale=1.0, color="k", width=0.0025)
    if cameras:
        ax.plot([], [], "-", color="k", label="camera paths, arrows:\nviewing direction")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title("Top-down trajectories (world frame, z up); o start, square end")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=9, borderaxespad=0.0)
    y = bottom - 0.055
    for text, warn in camera_notes:
        for line in textwrap.wrap(text, _NOTE_WRAP_CHARS) or [""]:
            fig.text(0.02, y, line, fontsize=9, family="monospace", va="top",
                     color=WARNING_COLOR if warn else "k")
            y -= 0.018
    return fig


def _span(people, cameras) -> float:
    pts = [p[:, :2] for _, p in people] + [T[:, :2, 3] for _, T in cameras if len(T)]
    pts = np.concatenate(pts) if pts else np.zeros((0, 2))
    pts = pts[np.isfinite(pts).all(-1)]
    return float(np.ptp(pts, axis=0).max()) if len(pts) > 1 else 1.0


# --- reprojection ---------------------------------------------------------------------------

def reprojection_figure(frame: ReprojectionFrame, convention: Skeleton, width_px: int,
                        height_px: int, background: np.ndarray | None = None,
                        track_index: dict[int, int] | None = None,
                        frame_bgr: np.ndarray | None = None) -> Figure:
    """Detected keypoints vs projected estimated joints on one frame, ``width_px x height_px``.

    Detections: dots and limbs, coloured by the LiDAR track they are associated with (grey
    when unassociated). Projected SMPL joints: crosses and bones in the track's colour.
    Thin lines join each associated keypoint to the projected joint it maps to.

    Args:
        background: (H, W, 3) RGB image (uint8 or float in [0, 1]), or None for a white canvas.
        track_index: LiDAR track id -> colour index (defaults to the frame's order).
        frame_bgr: the camera's video frame, (h, w, 3) uint8 BGR as OpenCV and PyAV's
            ``bgr24`` decode it, drawn under the overlays (resized to ``width_px x
            height_px`` if its size differs); give this or ``background``, not both.
    """
    from freecap_graph.core.skeleton import mapping_to_smpl

    if frame_bgr is not None:
        if background is not None:
            raise ValueError("give background (RGB) or frame_bgr, not both")
        background = bgr_to_rgb(frame_bgr, width_px, height_px)
    fig = pixel_figure(width_px, height_px)
    ax = fig.add_axes([0, 0, 1, 1])
    if background is not None:
        ax.imshow(background, extent=(0, width_px, height_px, 0), interpolation="nearest")
    else:
        ax.add_patch(_rect(width_px, height_px))
    ax.set_xlim(0, width_px)
    ax.set_ylim(height_px, 0)
    ax.axis("off")
    track_index = track_index or {int(t): i for i, t in enumerate(frame.lidar_track_ids)}
    cam_to_lidar = {ct: lt for lt, ct in frame.pairs}
    lw = max(1.0, width_px / 640)
    # projected estimated joints
    for p, tid in enumerate(frame.lidar_track_ids):
        c = track_color(track_index.get(int(tid), p))
        pj = frame.projected_px[p]
        for a, b in SMPL24.bones:
            if np.isfinite(pj[[a, b]]).all():
                ax.plot(pj[[a, b], 0], pj[[a, b], 1], "-", color=c, lw=lw, alpha=0.6)
        ok = np.isfinite(pj).all(-1)
        ax.plot(pj[ok, 0], pj[ok, 1], "x", color=c, ms=4 * lw, mew=lw)
    # detections
    edges = skeleton_edges(convention)
    src, dst = mapping_to_smpl(convention)
    lidar_row = {int(t): p for p, t in enumerate(frame.lidar_track_ids)}
    for m, ct in enumerate(frame.camera_track_ids):
        kp = frame.keypoints_px[m]
        conf = kp[:, 2] > 0
        lt = cam_to_lidar.get(int(ct))
        c = track_color(track_index[lt]) if lt in track_index else UNMATCHED_COLOR
        for a, b in edges:
            if conf[a] and conf[b]:
                ax.plot(kp[[a, b], 0], kp[[a, b], 1], "-", color=c, lw=1.5 * lw)
        ax.plot(kp[conf, 0], kp[conf, 1], "o", color=c, ms=3 * lw, mec="k", mew=0.5)
        if lt in lidar_row:
            pj = frame.projected_px[lidar_row[lt]]
            for s, d in zip(src, dst):
                if conf[s] and np.isfinite(pj[d]).all():
                    ax.plot([kp[s, 0], pj[d, 0]], [kp[s, 1], pj[d, 1]], "-", color="k",
                            lw=0.8 * lw)
    text = [f"{frame.camera_id} frame {frame.frame}  t = {frame.time_s:.3f} s"
            + ("" if background is not None else "  (no video frame)"),
            "o detections   x projected estimate   - residual",
            "mean residual of the associated tracks:"]
    text += [f"  track {lt}: {r:.1f} px" for lt, r in sorted(frame.residual_px.items())
             if r == r]
    unseen = [str(lt) for lt, r in sorted(frame.residual_px.items()) if r != r]
    if unseen:
        text += textwrap.wrap("  not detected here: tracks " + ", ".join(unseen), 48,
                              subsequent_indent="    ")
    ax.text(0.01 * width_px, 0.02 * height_px, "\n".join(text), va="top", ha="left",
            fontsize=max(6, min(12, width_px / 80)), family="monospace",
            bbox={"facecolor": "white", "alpha": 0.7, "edgecolor": "none"})
    return fig


def bgr_to_rgb(image_bgr: np.ndarray, width_px: int, height_px: int) -> np.ndarray:
    """(h, w, 3) uint8 BGR -> (height_px, width_px, 3) uint8 RGB (area-resized if needed).

    Raises:
        ValueError: not an (h, w, 3) image.
    """
    import cv2

    img = np.asarray(image_bgr)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"frame_bgr: expected an (h, w, 3) image, got shape {img.shape}")
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    if img.shape[:2] != (height_px, width_px):
        img = cv2.resize(img, (width_px, height_px), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img[..., ::-1])


def _rect(w: int, h: int):
    from matplotlib.patches import Rectangle

    return Rectangle((0, 0), w, h, facecolor="white", edgecolor="0.3")


# --- errors over time ---------------------------------------------------------------------

def errors_figure(joints: list[JointErrorSeries], cameras: list[CameraErrorSeries],
                  track_index: dict[int, int] | None = None,
                  size_px: tuple[int, int] = (1200, 900)) -> Figure:
    """Errors against ground truth over time: joints (mm), camera position (cm) and
    camera rotation (deg), one line per track / camera."""
    fig = pixel_figure(*size_px)
    axes = fig.subplots(3, 1, sharex=True)
    fig.subplots_adjust(left=0.08, right=0.97, top=0.95, bottom=0.07, hspace=0.15)
    track_index = track_index or {s.track_id: i for i, s in enumerate(joints)}
    for s in joints:
        axes[0].plot(s.times_s, 1e3 * s.mpjpe_m, ".-", color=track_color(
            track_index.get(s.track_id, 0)), label=f"track {s.track_id} (person {s.person_id})")
    axes[0].set_ylabel("joint error (mm)")
    axes[0].set_title("Error against ground truth (world frame, no alignment)")
    styles = ["-", "--", "-.", ":"]
    for k, s in enumerate(cameras):
        st = styles[k % len(styles)]
        axes[1].plot(s.times_s, 1e2 * s.trans_err_m, st, color="k", label=s.camera_id)
        axes[2].plot(s.times_s, s.rot_err_deg, st, color="k", label=s.camera_id)
    axes[1].set_ylabel("camera position (cm)")
    axes[2].set_ylabel("camera rotation (deg)")
    axes[2].set_xlabel("time (s, LiDAR clock)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
        if ax.lines:
            ax.legend(loc="upper right", fontsize=8)
        else:
            ax.text(0.5, 0.5, "no data", transform=ax.transAxes, ha="center", va="center")
    return fig
