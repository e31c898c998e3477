"""`python -m peglab.status DIR` (= `peglab status DIR`): where each cell of every sweep recorded at or below DIR
stands (launches nothing)."""

import sys

from peglab.cli.sweep import status_main

if __name__ == "__main__":
    sys.exit(status_main())
