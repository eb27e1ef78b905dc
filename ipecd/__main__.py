"""`python -m ipecd` is the `ipecd` command."""

import sys

from ipecd.cli import main

sys.exit(main())
