"""``python -m fetch_tasks.cli``: the same as the ``fetchbench`` command."""

import sys

from fetch_tasks.cli import main

sys.exit(main())
