"""``python -m maple_agent.cli``: the same as the ``maple-agent`` script."""

import sys

from maple_agent.cli import main

sys.exit(main())
