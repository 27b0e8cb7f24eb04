"""The installed package's version (a leaf module: the runner records it in every output)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("dualarm-sim")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"
