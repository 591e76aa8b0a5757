"""The Episodes page; its code is in :mod:`dashboards.episodes`."""

from dashboards.episodes import main

main()
