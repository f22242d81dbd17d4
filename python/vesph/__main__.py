"""`python -m vesph ...`: the `vesph` command."""

import sys

from vesph.cli import main

sys.exit(main())
