"""``python -m exo_gym.cli``: the same as the ``exo-gym`` command."""

import sys

from exo_gym.cli import main

sys.exit(main())
