"""The vision front end: camera frames in, image features out (decision side).

It sees images only -- never the simulator's model, intrinsics or geometry (the import
contract in pyproject.toml forbids ``uvsopt.sim`` here).
"""

from uvsopt.vision.apriltag import AprilTagTracker, AprilTagTrackerSettings, quad_centre
from uvsopt.vision.blobs import BlobTracker, BlobTrackerSettings, detect_blobs
from uvsopt.vision.capture import VideoCamera
from uvsopt.vision.tags import TagDetection, detect_tag_list, detect_tags
from uvsopt.vision.tracker import FeatureTracker

__all__ = [
    "AprilTagTracker",
    "AprilTagTrackerSettings",
    "BlobTracker",
    "BlobTrackerSettings",
    "FeatureTracker",
    "TagDetection",
    "VideoCamera",
    "detect_blobs",
    "detect_tag_list",
    "detect_tags",
    "quad_centre",
]
