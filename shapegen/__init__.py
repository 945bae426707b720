"""shapegen: unity-magnitude anti-sway command shaping for quay-side container cranes."""

__version__ = "0.1.0"
