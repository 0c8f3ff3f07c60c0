"""mrairc-rt: a real-time MRAIRC controller service for piezo nanopositioning stages."""

try:
    from importlib.metadata import PackageNotFoundError, version

    __version__ = version("mrairc-rt")
except PackageNotFoundError:  # a source tree that is not installed
    __version__ = "0+unknown"
