"""The Splits page; its code is in :mod:`dashboards.splits`."""

from dashboards.splits import main

main()
