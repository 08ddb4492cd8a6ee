"""``python -m bench.cli``: the `cablebench` command line."""
import sys

from . import main

sys.exit(main())
