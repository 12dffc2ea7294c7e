"""``python -m services.cli`` runs the ``posetrellis`` command line."""

import sys

from services.cli import main

sys.exit(main())
