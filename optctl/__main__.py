"""``python -m optctl`` = the ``optctl`` command."""

import sys

from optctl.cli import main

sys.exit(main())
