"""The measurements of ``de_benchmark``, one module each, and their table."""
