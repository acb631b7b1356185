"""``python -m tumblerlab.app.cli``: the ``tumbler`` command."""

import sys

from tumblerlab.app.cli import main

if __name__ == "__main__":
    sys.exit(main())
