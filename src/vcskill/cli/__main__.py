"""``python -m vcskill.cli``: the same as the ``vcskill`` command."""

import sys

from vcskill.cli import main

sys.exit(main())
