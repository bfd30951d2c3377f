import sys

from thomas_env.cli import main

sys.exit(main())
