"""``python -m calib``: the command line (:func:`calib.cli.main.main`), its exit status the process's."""

import sys

from calib.cli.main import main

sys.exit(main())
