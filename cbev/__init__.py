"""cbev: reproduction and benchmark suite for C-BEV cross-view retrieval and 3-DoF pose estimation."""

__version__ = "0.1.0"
