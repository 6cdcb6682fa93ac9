"""What the tests share; ``pytest.ini`` puts ``test/`` on ``sys.path`` for ``support.*``."""
