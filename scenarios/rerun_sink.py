"""`python -m scenarios.rerun_sink`: the Rerun sink's command (`darwin up` starts it).

The sink lives in the `scenarios.rerun` package: its command line is `scenarios.rerun.cli`, its
service `scenarios.rerun.sink` (docs/rerun.md).
"""

from __future__ import annotations

import sys

from scenarios.rerun.cli import main

if __name__ == "__main__":
    sys.exit(main())
