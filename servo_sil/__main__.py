"""``python -m servo_sil``: same as the ``servo-sil`` console script."""

import sys

from servo_sil.cli import main

sys.exit(main())
