"""Readers of recordings and label files, one module per format."""

# Recordings (lidar clouds and laser scans), streamed frame by frame; see source.open_source.
from .base import Frame, Reader, SourceError  # noqa: E402,F401
from .source import READERS, open_source, recording_kind  # noqa: E402,F401
