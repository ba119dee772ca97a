"""``python -m s2p_gym``: the ``s2p-gym`` command line."""

import sys

from s2p_gym.cli import main

sys.exit(main())
