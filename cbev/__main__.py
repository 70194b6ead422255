import sys

from cbev.cli import main

sys.exit(main())
