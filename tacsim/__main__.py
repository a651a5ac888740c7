import sys

from tacsim.cli import main

sys.exit(main())
