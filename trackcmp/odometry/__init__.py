"""Egomotion: scan registration (KISS-ICP for clouds, point-to-line for 2D scans), the recording's own
odometry, pose files, noise, and evaluation against reference poses and relations."""

from .egomotion import METHODS as EGOMOTION_METHODS, Egomotion, PoseTrack, make_registration  # noqa: F401
from .base import FrameOdometry, OdometryConfig, OdometryFailure  # noqa: F401
from .kiss import KissOdometry  # noqa: F401
from .poses import (  # noqa: F401
    egomotion_from_se3,
    integrate_egomotion,
    perturb_egomotion,
    poses_to_se2,
    read_pose_file,
    write_kitti,
    write_tum,
)
from .relations import read_relations, relation_errors, relations_from_poses, write_relations  # noqa: F401
from .run import OdometryResult, run_odometry  # noqa: F401
from .scan2d import ScanRegistration2D  # noqa: F401
