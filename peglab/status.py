"""`python -m peglab.status SWEEP_DIR`: where each cell of the sweeps recorded there stands (launches nothing)."""

import sys

from peglab.cli.sweep import status_main

if __name__ == "__main__":
    sys.exit(status_main())
