"""``python -m tpsm_envs``: the ``tpsm`` command, for an environment whose scripts
directory is not on ``PATH``."""

import sys

from tpsm_envs.cli import main

if __name__ == "__main__":
    sys.exit(main())
