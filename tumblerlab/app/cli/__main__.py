"""``python -m tumblerlab.app.cli``: the ``tumbler`` command."""

import sys

from tumblerlab.app.cli import main

sys.exit(main())
