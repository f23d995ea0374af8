"""fabkit: turn C-meshes into workshop data (strip DXFs, hinge layouts, spherical panels).

The command line lives in :mod:`fabkit.cli`; the geometry comes from :mod:`solver`.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("fabkit")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
