"""``python -m rx90``: the same command line as the ``rx90`` script (for a checkout not installed)."""
from rx90.cli import app

app(prog_name="rx90")
