"""Typed parameters of PCM (pose-aware cross-sensor matching).

Defaults equal ``configs/matching/pcm.yaml``; load that file with :func:`load_pcm_params`
(an ``InputError`` names the file and the key on a bad value). Every threshold carries its
unit in its name. The core never sees a config dict.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Literal

from freecap_graph.io.config import (
    CONFIG_DIR,
    check_non_negative,
    check_positive,
    load_params,
    require,
)

DEFAULT_CONFIG = CONFIG_DIR / "matching" / "pcm.yaml"


@dataclass(frozen=True)
class TimingParams:
    """Pairing of camera frames with LiDAR frames.

    Attributes:
        max_gap_s: a camera frame is paired with the two LiDAR frames around it and takes
            their linear interpolation; where only one of them has the person, or the frame
            lies outside the LiDAR span, the nearer LiDAR frame is used if it is at most this
            far away, else the person has no LiDAR data at that camera frame.
        max_interp_span_s: two LiDAR frames farther apart than this (dropped sweeps) are
            not interpolated between.
        estimate_offset: estimate the camera clock offset from body poses (``clock.py``);
            False trusts the camera stamps as LiDAR times.
        max_offset_s: the offset is searched within +- this.
        offset_window_s: only the first this many seconds of camera frames are used (so
            that the streaming matcher can fix the offset early).
        offset_step_s: grid step of the search (refined by a parabola).
    """

    max_gap_s: float = 0.06
    max_interp_span_s: float = 0.25
    estimate_offset: bool = True
    max_offset_s: float = 0.35
    offset_window_s: float = 10.0
    offset_step_s: float = 0.0333

    def __post_init__(self) -> None:
        check_non_negative(self, "max_gap_s", "max_interp_span_s", "max_offset_s")
        check_positive(self, "offset_window_s", "offset_step_s")


@dataclass(frozen=True)
class KeypointParams:
    """Which keypoints take part.

    Attributes:
        min_conf_2d: 2D keypoints below this confidence are ignored.
        min_conf_3d: LiDAR keypoints below this confidence are ignored.
        try_flip: also try the left/right-mirrored 2D keypoints of each camera person and
            keep whichever reprojects better (detectors confuse left and right).
    """

    min_conf_2d: float = 0.3
    min_conf_3d: float = 0.05
    try_flip: bool = True

    def __post_init__(self) -> None:
        for n in ("min_conf_2d", "min_conf_3d"):
            v = getattr(self, n)
            require(0.0 <= v <= 1.0, n, f"must be in [0, 1], got {v!r}")


@dataclass(frozen=True)
class SimilarityParams:
    """Sequence-level body-pose similarity (paper Eq. 1) and the initial matching C_init.

    Attributes:
        min_cosine: pairs whose mean cosine similarity is below this stay unmatched.
        min_common_frames: pairs seen together in fewer camera frames stay unmatched.
    """

    min_cosine: float = 0.5
    min_common_frames: int = 5

    def __post_init__(self) -> None:
        require(-1.0 <= self.min_cosine <= 1.0, "min_cosine",
                f"must be in [-1, 1], got {self.min_cosine}")
        check_positive(self, "min_common_frames")


@dataclass(frozen=True)
class AssignmentParams:
    """Sequence-level assignment of tracks.

    Attributes:
        allow_fragments: let a track take a second (third...) partner that does not overlap
            in time with its first: after an id switch one person has two tracks.
        max_fragment_overlap_frames: camera frames two partners of one track may share.
        repair: after the fragment rounds, move pairs to cheaper compatible partners
            (``similarity.assign_tracks``).
        complete: after the matching, score the tracks left over by reprojection under the
            camera poses found, and add the pairs that fit (``pcm.py`` step 5).
    """

    allow_fragments: bool = True
    max_fragment_overlap_frames: int = 3
    repair: bool = True
    complete: bool = True

    def __post_init__(self) -> None:
        check_non_negative(self, "max_fragment_overlap_frames")


@dataclass(frozen=True)
class GateParams:
    """Acceptance test of C_init (the paper's translation-variance gate).

    The paper thresholds "the variance of M_init's translation" at delta = 100 without a
    unit. Our cameras move, so the raw variance of the camera position measures the camera
    motion, not the matching. We therefore take the variance of the camera centre about its
    running median over ``window_frames`` frames (the jitter a wrong matching causes), in
    cm^2, and read the paper's 100 as 100 cm^2 (a 10 cm standard deviation).

    Attributes:
        translation_var_cm2: C_init is accepted when the jitter variance is at most this
            and no C_init pair fails the reprojection rejection test.
        stride_frames: the gate looks at camera frames whose index is a multiple of this
            (a wrong C_init is then rejected at a fraction of the cost of posing every frame).
        window_frames: running-median window, in gate frames (odd).
        enabled: False forces OptMatch on every camera.
    """

    translation_var_cm2: float = 100.0
    stride_frames: int = 5
    window_frames: int = 9
    enabled: bool = True

    def __post_init__(self) -> None:
        check_non_negative(self, "translation_var_cm2")
        check_positive(self, "stride_frames")
        require(self.window_frames >= 3 and self.window_frames % 2 == 1, "window_frames",
                f"must be odd and >= 3, got {self.window_frames}")


@dataclass(frozen=True)
class PnpParams:
    """Camera pose from 2D-3D keypoint pairs.

    Attributes:
        method: OpenCV solver for the initial pose.
        refine_lm: refine with ``cv2.solvePnPRefineLM`` (per-frame trajectory poses only;
            OptMatch proposals use the initial solver alone).
        min_points: fewer valid 2D-3D correspondences give status ``too_few_points``.
        min_pair_points: a single LiDAR-camera pair needs this many common keypoints.
        min_spread_ratio: second over first singular value of the centred 3D points; below
            it the points are (nearly) collinear: status ``degenerate``.
        min_depth_m: a pose that puts the points' centroid closer than this in front of the
            camera (or behind it) is rejected: status ``failed``.
        frame_outlier_m: at one frame, a pair whose mean reprojection error (metres at the
            person's depth, see ``optmatch.py``) is above this is left out of that frame's
            pose (the worst first, while two pairs remain) ...
        max_outlier_drops: ... at most this many times per frame.
        max_pose_err_m: a per-frame trajectory pose whose used pairs have a larger mean
            reprojection error (metres at depth) is marked invalid.
    """

    method: Literal["sqpnp", "epnp"] = "sqpnp"
    refine_lm: bool = True
    min_points: int = 6
    min_pair_points: int = 5
    min_spread_ratio: float = 0.02
    min_depth_m: float = 0.3
    frame_outlier_m: float = 0.6
    max_outlier_drops: int = 2
    max_pose_err_m: float = 0.3

    def __post_init__(self) -> None:
        require(self.min_points >= 4, "min_points", f"must be >= 4 (PnP), got {self.min_points}")
        require(self.min_pair_points >= 4, "min_pair_points",
                f"must be >= 4, got {self.min_pair_points}")
        check_non_negative(self, "min_spread_ratio", "min_depth_m", "max_outlier_drops")
        check_positive(self, "frame_outlier_m", "max_pose_err_m")


@dataclass(frozen=True)
class OptMatchParams:
    """Frame-level refinement (the paper's OptMatch) and the accumulator Q.

    Attributes:
        n_iter: iterations per proposal (PnP on all matched pairs, re-match).
        lambda0: weight of the body-pose error against the reprojection error (both in
            metres at the person's depth, i.e. pixels times depth over focal length).
        stride_frames: OptMatch runs on camera frames whose index is a multiple of this.
        max_proposals: single-pair PnP proposals per frame, most similar body poses first.
        max_refined: distinct proposal matchings (best greedy score first) that are
            iterated and scored in full.
        body_model: body model whose mean shape is posed for the body-pose error.
        min_vote_fraction: after the final Hungarian on Q, a pair is kept only if it won at
            least this fraction of the OptMatch frames in which both tracks were present.
        min_votes: ... and at least this many frames.
        resolve_contested: a pair whose votes do not clearly beat those of a rival (see
            ``contested_z``) is re-decided by which candidate agrees best with the poses of
            the clear pairs, on frames its camera track shares with them.
        contested_z: a pair with v votes is contested by a rival with r votes when
            ``v - r <= contested_z * sqrt(v + r)`` (sign test; 0 = ties only).
        max_rivals: at most this many rivals (most votes first, then most similar body
            pose) are tried per contested pair (one more for a split track).
        contest_frames: a contest is decided on at most this many frames.
    """

    n_iter: int = 2
    lambda0: float = 0.1
    stride_frames: int = 15
    max_proposals: int = 16
    max_refined: int = 3
    body_model: str = "anny24"
    min_vote_fraction: float = 0.3
    min_votes: int = 2
    resolve_contested: bool = True
    contested_z: float = 1.0
    max_rivals: int = 2
    contest_frames: int = 12

    def __post_init__(self) -> None:
        check_non_negative(self, "n_iter", "lambda0", "contested_z")
        check_positive(self, "stride_frames", "min_votes", "max_proposals", "max_refined",
                       "max_rivals", "contest_frames")
        require(0.0 <= self.min_vote_fraction <= 1.0, "min_vote_fraction",
                f"must be in [0, 1], got {self.min_vote_fraction}")


@dataclass(frozen=True)
class RejectionParams:
    """Dropping pairs that do not reproject (a person seen by one sensor only).

    Scale of the numbers: a LiDAR front-end places joints about 0.1 m from the truth in
    the world (LiveHPS J Err (PST) ~ 97 mm, FREECAP.md; the simulator's stand-in likewise),
    with a heavier tail for occluded or far people, while two people are at least ~0.8 m
    apart. A true pair therefore reprojects to ~0.1-0.3 m at depth and a wrong one to
    well above 0.5 m, hence ``max_reproj_m`` = 0.45.

    Attributes:
        max_reproj_m: a pair whose smoothed reprojection error (metres at the person's
            depth; mean over frames of the running median) exceeds this is dropped; also the
            largest cost a pair may have in a frame-level matching, and the cost of leaving
            a person unmatched in OptMatch's score.
        smoothing_window_frames: running-median window over a pair's per-frame errors
            (odd), which tames the high-variance errors of single frames.
        min_frames: a pair needs this many frames with a pose to be judged; with fewer it
            is dropped.
        stride_frames: the first rejection test and the completion step pose every n-th
            camera frame only (the final pairs are tested on every frame). 1 is no slower
            in practice: the refined final poses start from those unrefined ones.
    """

    max_reproj_m: float = 0.45
    smoothing_window_frames: int = 9
    min_frames: int = 3
    stride_frames: int = 1

    def __post_init__(self) -> None:
        check_positive(self, "max_reproj_m", "min_frames", "stride_frames")
        require(self.smoothing_window_frames >= 1 and self.smoothing_window_frames % 2 == 1,
                "smoothing_window_frames",
                f"must be odd and >= 1, got {self.smoothing_window_frames}")


@dataclass(frozen=True)
class StreamingParams:
    """Online (incremental) use.

    Attributes:
        recheck_every_frames: re-decide the associations at least this often ...
        recheck_unmatched_frames: ... and once for each camera track in view without a
            LiDAR partner, when it has been seen for this many frames.
        degrade_m: an associated pair whose reprojection error (metres at depth) stays
            above this ...
        degrade_frames: ... for this many consecutive frames triggers a re-check (so does
            an associated camera track in view without its LiDAR track that long).
        min_recheck_gap_frames: at most one re-check per this many frames.
        recheck_window_frames: an online re-check decides on this many recent frames.
        decision_delay_frames: an online re-check runs in the background (``recheck_in``)
            while the matcher goes on with the associations in force; its result takes
            effect this many frames after it was due (deterministic: it never depends on
            how long the decision took, the matcher waits if it is not back). 0: decide at
            once, in the caller (also with ``recheck_in: process`` where ``os.fork`` is not
            available).
        recheck_in: where a background re-check (and the clock-offset estimate) runs:
            ``thread``, a thread of the matcher's process on a snapshot of its state
            (``PcmCore.snapshot``), or ``process``, a forked child. The results are the
            same; a thread costs no fork (~35 ms per re-check from a process holding a
            session, BENCHMARKS.md), a child runs beside the matcher on another core.
        wait_for_decisions: a re-check not back after ``decision_delay_frames`` frames is
            waited for (True: deterministic output); False: it takes effect at the first
            frame after it is back, so the per-frame path never waits (live capture).
        backlog_frames_per_call: frames that arrived before the clock offset was known
            (a backlog, already late) are taken this many per ``push_*`` call beyond the
            camera frames pushed since the last call, so the matcher catches up over a few
            frames instead of stalling one.
        pose_lidar_frames_only: pose (PnP) only the camera frames nearest to a LiDAR
            frame, the ones a LiDAR-rate consumer uses (a third of the frames for 30 fps
            against 10 Hz); the others get associations but no pose. The final decision
            (``finish``) poses every frame either way.
        retain_all_frames: keep every processed frame, so that ``finish`` can decide on all
            of them (it then equals the batch ``run_pcm``); memory grows with the session.
            False (a live stream): per-frame state older than an online re-check can touch
            (the last ``recheck_window_frames`` frames, freed in steps of a tenth of that)
            and LiDAR frames no camera frame still to come interpolates from are freed as
            the stream goes, so memory stays bounded however long it runs. The online
            output (every ``FrameUpdate``, ``summary``) is the same either way; ``finish``
            then raises (use ``summary``).
    """

    recheck_every_frames: int = 150
    recheck_unmatched_frames: int = 30
    degrade_m: float = 0.45
    degrade_frames: int = 5
    min_recheck_gap_frames: int = 10
    recheck_window_frames: int = 100
    decision_delay_frames: int = 30
    recheck_in: Literal["thread", "process"] = "thread"
    pose_lidar_frames_only: bool = True
    backlog_frames_per_call: int = 6
    wait_for_decisions: bool = True
    retain_all_frames: bool = True

    def __post_init__(self) -> None:
        check_positive(self, "recheck_every_frames", "recheck_unmatched_frames", "degrade_m",
                       "degrade_frames", "min_recheck_gap_frames", "recheck_window_frames",
                       "backlog_frames_per_call")
        check_non_negative(self, "decision_delay_frames")
        require(self.recheck_in in ("thread", "process"), "recheck_in",
                f"must be 'thread' or 'process', got {self.recheck_in!r}")


@dataclass(frozen=True)
class PcmParams:
    """All PCM parameters (see ``configs/matching/pcm.yaml``)."""

    timing: TimingParams = field(default_factory=TimingParams)
    keypoints: KeypointParams = field(default_factory=KeypointParams)
    similarity: SimilarityParams = field(default_factory=SimilarityParams)
    assignment: AssignmentParams = field(default_factory=AssignmentParams)
    gate: GateParams = field(default_factory=GateParams)
    pnp: PnpParams = field(default_factory=PnpParams)
    optmatch: OptMatchParams = field(default_factory=OptMatchParams)
    rejection: RejectionParams = field(default_factory=RejectionParams)
    streaming: StreamingParams = field(default_factory=StreamingParams)


def load_pcm_params(source: str | Path | dict | None = DEFAULT_CONFIG) -> PcmParams:
    """Load :class:`PcmParams` from a YAML file, a dict, or ``None`` (defaults).

    Raises:
        InputError: missing file, invalid YAML, unknown key, wrong type or out-of-range value.
    """
    return load_params(PcmParams, source)


def params_to_dict(params) -> dict:
    """Nested plain dict of a params dataclass (for JSON reports)."""
    out = {}
    for f in fields(params):
        v = getattr(params, f.name)
        out[f.name] = params_to_dict(v) if hasattr(v, "__dataclass_fields__") else v
    return out
