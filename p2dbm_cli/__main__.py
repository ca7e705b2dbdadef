"""`python -m p2dbm_cli ...`: the same as `p2dbm ...`."""
import sys

from p2dbm_cli import main

if __name__ == "__main__":
    sys.exit(main())
