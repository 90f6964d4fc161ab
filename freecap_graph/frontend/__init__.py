"""Front-ends that turn raw camera images into the session's 2D observations.

- ``detect2d``: BlazePose-33 keypoints per person box with MediaPipe (optional extra
  ``[detect]``, kept in its own venv because it pins numpy < 2).
"""
