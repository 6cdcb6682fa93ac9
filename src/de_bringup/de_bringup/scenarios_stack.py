"""
Scenarios of 001_ecc4d4a109eb0710.txt (DE stack, EKF, sliding-mode control).
"""

from __future__ import annotations

from typing import Callable

from de_bringup.scenario_spec import Scenario

SCENARIOS: dict[str, Callable[[], Scenario]] = {}
