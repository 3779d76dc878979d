import sys

from quadlink.cli.main import main

sys.exit(main())
