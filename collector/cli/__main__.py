"""``python -m collector.cli``: the same as ``fleet-collector``."""

import sys

from collector.cli.main import main

sys.exit(main())
