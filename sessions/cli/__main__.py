"""``python -m handlab.cli``: the ``handlab`` command."""

import sys

from handlab.cli import main

sys.exit(main())
