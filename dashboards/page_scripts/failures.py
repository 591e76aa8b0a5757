"""The Failure analysis page; its code is in :mod:`dashboards.failures`."""

from dashboards.failures import main

main()
