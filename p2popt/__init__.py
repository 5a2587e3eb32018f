"""p2popt: from power to precision grasps for multi-fingered hands."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("p2popt")
except PackageNotFoundError:  # running from a source tree that was not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
