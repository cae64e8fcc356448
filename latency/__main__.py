import sys

from latency.cli import main

sys.exit(main())
