"""``python -m mrairc_rt`` = ``mrairc-rt``."""

import sys

from mrairc_rt.cli import main

sys.exit(main())
