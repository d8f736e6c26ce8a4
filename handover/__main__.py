"""``python -m handover`` is the ``handover`` command."""

import sys

from handover.clients.cli.main import main

sys.exit(main())
