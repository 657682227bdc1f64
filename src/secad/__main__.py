"""`python -m secad ...`, the form torchrun uses."""

import sys

from secad.cli import main

sys.exit(main())
