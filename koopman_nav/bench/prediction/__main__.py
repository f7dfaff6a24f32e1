"""``python -m koopman_nav.bench.prediction``: see :mod:`koopman_nav.bench.prediction.cli`."""

import sys

from koopman_nav.bench.prediction.cli import main

if __name__ == '__main__':
    sys.exit(main())
