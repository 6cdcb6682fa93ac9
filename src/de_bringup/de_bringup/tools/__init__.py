"""Command-line entry points (one module per executable, named like it)."""
