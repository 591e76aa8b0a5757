"""The Runs page; its code is in :mod:`dashboards.runs`."""

from dashboards.runs import main

main()
