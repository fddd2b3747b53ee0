"""fmplan's version, read from the installed distribution's metadata (one home; every package re-exports it)."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("fmplan")
except PackageNotFoundError:  # run from a source tree that was never installed
    __version__ = "0+unknown"
