import sys

from fmulink.cli import main

sys.exit(main())
