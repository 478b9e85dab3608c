"""Grounding: calibrated RGB-D views and an instruction's scene -> 3D keypoints (ReKep style)."""
