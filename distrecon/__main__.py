import sys

from distrecon.cli import main

sys.exit(main())
