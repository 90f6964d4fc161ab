"""Evaluation: body-pose metrics and camera-trajectory metrics."""
