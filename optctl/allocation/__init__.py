"""Force allocation (package form of the former ``optctl/allocation.py``)."""

from optctl.allocation.allocator import *  # noqa: F401,F403
from optctl.allocation.allocator import __all__, _QPData  # noqa: F401
