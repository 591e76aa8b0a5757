"""One folder per policy: ``hi``, ``lo``, ``dp``, ``mimicplay`` (``config.py`` + ``model.py`` each)."""
