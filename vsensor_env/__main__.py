"""``python -m vsensor_env``: the ``vsensor`` command line."""

import sys

from vsensor_env.cli import main

if __name__ == "__main__":
    sys.exit(main())
