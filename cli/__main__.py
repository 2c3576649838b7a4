"""``python -m totalcap.cli``: the same as the ``totalcap`` command."""
import sys

from totalcap.cli import main

sys.exit(main())
