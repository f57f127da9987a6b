"""python -m wmrsab: the same as the wmrsab command."""

import sys

from wmrsab.cli import main

sys.exit(main())
