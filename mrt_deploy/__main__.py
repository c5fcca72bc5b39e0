"""``python -m mrt_deploy`` = the ``mrt-deploy`` command."""

import sys

from mrt_deploy.cli import main

sys.exit(main())
