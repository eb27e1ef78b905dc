"""`python -m ipecd` is the `ipecd` command."""

from ipecd.cli import entry

entry()
