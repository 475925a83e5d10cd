"""``python -m fokd_pyg.cli``: the ``fokd`` command."""

import sys

from fokd_pyg.cli import main

sys.exit(main())
