"""`python -m dtp_pysim <dtp sim flags>`: the simulator peer."""

import sys

from .peer import main

sys.exit(main())
