"""The episode log format: one MCAP file per episode.

Holds the message types (``msg/``, ``messages``), the typed records, the writer and reader,
crash recovery, validation (``check``), summaries (``info``), content digests and the Rerun
export. Imports only ``ghost_logs.errors``, ``ghost_logs.geometry``, ``ghost_logs.subgoals`` and
``ghost_logs.version`` of this package: never the catalog, ingest or the CLI.
"""
