"""`python -m peglab.reproduce`: an alias of `peglab reproduce` (peglab.cli.reproduce)."""

import sys

from peglab.cli.reproduce import main

if __name__ == "__main__":
    sys.exit(main())
