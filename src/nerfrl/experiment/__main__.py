"""`python -m nerfrl.experiment PAYLOAD`: one node in a fresh worker process."""

import sys

from nerfrl.experiment.execute import main

sys.exit(main(sys.argv[1:]))
