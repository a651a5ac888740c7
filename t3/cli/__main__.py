"""`python -m tacsim.t3.cli ...` = the `t3` command."""
import sys

from tacsim.t3.cli import main

sys.exit(main())
