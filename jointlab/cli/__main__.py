"""``python -m jointlab.cli``: the ``jointlab`` command."""

import sys

from jointlab.cli import main

sys.exit(main())
