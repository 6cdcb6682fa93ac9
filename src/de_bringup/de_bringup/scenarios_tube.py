"""
Scenarios of 000_5ecb031110125d4a.txt (tubular DEA, FFT self-sensing, PI).
"""

from __future__ import annotations

from typing import Callable

from de_bringup.scenario_spec import Scenario

SCENARIOS: dict[str, Callable[[], Scenario]] = {}
