"""The vehicle's camera process (`corobot camera`): sources, frame buffer, and placing images by pose.

Cores (no I/O, no clock): :mod:`.frames` (buffer, frame choice, sharpness), :mod:`.pose`
(pose history, interpolation, camera offset), :mod:`.stamps` (a still's time from EXIF/XMP/name).
Shells: :mod:`.sources` (PyAV for RTP/V4L2/files, Pillow for stills), :mod:`.server` (the
query's answer), :mod:`.cli`.
"""
