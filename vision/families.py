"""The AprilTag families the bundled C library knows (``vision.detect``: one per detector).

A module of its own, importing nothing, so that the command line can offer the names without
loading the detector (numpy, OpenCV and the C library).
"""

from __future__ import annotations

#: Tag families the bundled C library knows (one per detector).
FAMILIES = (
    "tag16h5",
    "tag25h9",
    "tag36h11",
    "tagCircle21h7",
    "tagCircle49h12",
    "tagCustom48h12",
    "tagStandard41h12",
    "tagStandard52h13",
)
