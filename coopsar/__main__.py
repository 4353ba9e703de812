import sys

from coopsar.cli.main import main

sys.exit(main())
