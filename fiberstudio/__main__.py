"""``python -m fiberstudio``: the same as the ``fiberstudio`` command."""

import sys

from fiberstudio.cli import main

sys.exit(main())
