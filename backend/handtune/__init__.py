"""handtune: tuning dashboard for modified-Kalman-filter prosthetic-hand decoders."""

__version__ = "0.1.0"
