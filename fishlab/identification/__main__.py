"""``python -m fishlab.identification``: identify ``C_D, C_L, C_M, lambda`` (section IV-A)."""

import sys

from fishlab.identification.cli import main

sys.exit(main())
