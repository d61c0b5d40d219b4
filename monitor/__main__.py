"""``python -m monitor`` == ``slipmon``."""

import sys

from monitor.cli import main

sys.exit(main())
