"""``python -m optimize``: see :mod:`optimize.cli`."""
from .cli import entry

entry()
