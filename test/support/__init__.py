"""
What the tests share: processes and CLI runners (:mod:`support.processes`), rig factories
(:mod:`support.rigs`), the stack simulator of the estimator tests (:mod:`support.stack_sim`).

``pytest.ini`` puts ``test/`` on ``sys.path`` (``pythonpath``), so every test, in
``test/`` or a package's ``test/``, imports ``support.*``; test files import no test file.
"""
