"""Smart Flash: photometric-stereo capture appliance."""

__version__ = "0.1.0"
