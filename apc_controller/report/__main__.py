"""``python -m apc_controller.report``: the same as ``apc_report``."""

import sys

from apc_controller.report.cli import main

sys.exit(main())
