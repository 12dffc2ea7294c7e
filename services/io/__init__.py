"""Readers and writers: the only place in ``services`` that touches files (besides explicit export functions)."""
