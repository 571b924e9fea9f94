"""rx90: dynamic modelling, identification and closed-loop simulation of industrial robots.

Built for off-line programming of robotised laser welding on a Staubli RX90B; see README.md and
``shared/DESIGN.md`` for the layout and the artefact contract.
"""

import os
from importlib.metadata import PackageNotFoundError, version

# One BLAS thread unless the environment asks for more, set before numpy loads its BLAS: the
# numbers must not depend on the thread count (the excitation optimiser's SLSQP path, and with it
# every stage after it, changed with it: 8 % on the line's peak error), and rx90's matrices are
# small (6x6 blocks, 55-column regressors), where threads cost more than they give (the
# excitation design takes 0.68x the time on one thread). Import rx90 before numpy for it to act.
for _name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")

try:
    __version__ = version("rx90")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
