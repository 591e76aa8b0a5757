"""Synthetic episodes (``episodes``) and catalogs (``catalog``) for tests, this project's and others'.

Not imported by the library itself; uses only the public writer and catalog schema.
"""
