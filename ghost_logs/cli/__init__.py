"""The ``ghost`` command: one module per command group, each a thin layer over library functions.

The only package that knows about all of ``log``, ``catalog`` and ``ingest``; commands of
``sim``, ``training`` and ``dashboards`` plug in through the ``ghost.commands`` entry points.
"""
