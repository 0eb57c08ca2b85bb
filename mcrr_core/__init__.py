"""MCRR role studio: simulator, networks, learning, transfer, replay traces."""

__version__ = "0.1.0"
