"""``python -m fedora_server.cli``: the ``fedora`` console script."""

import sys

from fedora_server.cli import main

sys.exit(main())
