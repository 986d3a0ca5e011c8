"""trackcmp: compare probabilistic occupancy trackers head to head on laser and lidar data."""

__version__ = "0.1.0"
