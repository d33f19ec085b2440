"""`python -m surgvil_label ...` is `surgvil-label ...`."""

import sys

from surgvil_label.cli import main

sys.exit(main())
