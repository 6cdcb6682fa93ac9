"""
Command-line tools: one module per executable, named like it (``de_bag.py`` is ``de_bag``),
and their helpers (``cli``, ``fast_acks``, ``setpoint_stamp``, ``setpoint_delivery``).
``de_run`` lives with the runner (``graph/``), ``de_scenario`` and ``de_reproduce`` with the
scenarios.
"""
