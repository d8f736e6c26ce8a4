"""Fixtures of the reliability tests: one running FANUC system per module, fuzz settings.

``HANDOVER_RELIABILITY=full`` (set by ``make reliability`` through
``handover bench reliability``) raises every count from the CI subset to the full one and
lets hypothesis pick new random inputs each run; otherwise the inputs are derandomized
(the same every run), so CI is reproducible.
"""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, settings

from handover.bench.reliability import full_run
from reliability.rig import FanucRig


def fuzz_settings(ci_examples: int, full_examples: int) -> settings:
    """Hypothesis settings for a fuzz run of a live system (no deadline: it is I/O)."""
    return settings(max_examples=full_examples if full_run() else ci_examples,
                    deadline=None, database=None, derandomize=not full_run(),
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much,
                                           HealthCheck.function_scoped_fixture],
                    print_blob=True)


@pytest.fixture(scope="module")
def fanuc_rig(tmp_path_factory):
    """The FANUC emulator, the daemon and a person 2.5 m away, shared by one module.

    At the end the daemon must stop cleanly and the emulator must have raised no alarm:
    whatever a module threw at the daemon, the robot never saw a bad command."""
    rig = FanucRig(tmp_path_factory.mktemp("rig"))
    yield rig
    report = rig.close()
    assert report is not None, "the emulator died"
    assert report["alarms"] == [], report["alarms"]
