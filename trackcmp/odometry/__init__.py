"""Egomotion: KISS-ICP odometry on recordings, pose files, noise, and evaluation against reference poses."""

from .kiss import FrameOdometry, KissOdometry, OdometryConfig, OdometryFailure, OdometryResult, run_odometry  # noqa: F401
from .poses import (  # noqa: F401
    egomotion_from_se3,
    integrate_egomotion,
    perturb_egomotion,
    poses_to_se2,
    read_pose_file,
    write_kitti,
    write_tum,
)
