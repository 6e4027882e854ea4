"""``make demo`` (``python -m demo``): the project's end-to-end demonstration."""
