"""``python -m nerfrl`` runs the CLI."""

import sys

from nerfrl.cli import main

sys.exit(main())
