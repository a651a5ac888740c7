"""`python -m tacsim.cli ...` = the `tacsim` command."""
import sys

from tacsim.cli import main

sys.exit(main())
