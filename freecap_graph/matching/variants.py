"""Names of the matching variants of FreeCap's ablation (kept import-light for the CLI).

See ``baselines.py`` for what each one does.
"""

VARIANTS = ("KPs", "KP", "Pose", "P&K", "P&T", "P&T&K")
PER_FRAME = ("KPs", "KP", "Pose", "P&K")
DESCRIPTIONS = {
    "KPs": "all 3D keypoints x all 2D keypoints, every assignment (per frame)",
    "KP": "one random 3D person x all 2D people (per frame)",
    "Pose": "body pose, single frame",
    "P&K": "body pose + keypoints, single frame (OptMatch on one frame)",
    "P&T": "body pose over the sequence (C_init)",
    "P&T&K": "full PCM: pose + sequence + keypoints",
}
