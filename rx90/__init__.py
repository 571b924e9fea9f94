"""rx90: dynamic modelling, identification and closed-loop simulation of industrial robots.

Built for off-line programming of robotised laser welding on a Staubli RX90B; see README.md and
``shared/DESIGN.md`` for the layout and the artefact contract.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("rx90")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
