"""``python -m pmatch_sfm.cli``: the ``pmatch-sfm`` command."""

import sys

from .main import main

sys.exit(main())
