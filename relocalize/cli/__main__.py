import sys

from relocalize.cli import main

sys.exit(main())
