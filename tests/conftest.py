"""Test-wide configuration: the ``integration`` and ``e2e`` markers, given by where a
test lives and what it uses, so that a new test is marked the same way as its
neighbours without a decorator.

- unit (no marker): one layer's behaviour, in process (flying the simulator counts);
- ``integration``: several layers together in process: the experiments layer
  (runner, report, swarm, avoid) and a PPO training run;
- ``e2e``: a separate process or real sockets: the command line as a subprocess,
  the virtual Crazyflie (sitl) over UDP and ``fly`` against it.

Tests that fit no rule below carry ``@pytest.mark.e2e`` themselves. ``slow`` stays a
per-test marker. Shared helpers live in ``helpers.py`` beside this file."""

from __future__ import annotations

import pytest

# folders (under tests/) whose every test runs the command line in a subprocess
E2E_FOLDERS = frozenset({"cli"})
# tests/hardware fixtures that start a virtual Crazyflie on UDP ports, or a flight against one
E2E_HARDWARE_FIXTURES = frozenset({"server", "idle_sitl", "traj_file"})
INTEGRATION_FOLDERS = frozenset({"experiments"})
INTEGRATION_MODULES = frozenset({"test_train.py"})


def _is_e2e(item, folder: str) -> bool:
    if item.get_closest_marker("e2e") is not None or folder in E2E_FOLDERS:
        return True
    return folder == "hardware" and bool(set(item.fixturenames) & E2E_HARDWARE_FIXTURES)


def pytest_collection_modifyitems(config, items) -> None:
    for item in items:
        folder, module = item.path.parent.name, item.path.name
        if _is_e2e(item, folder):
            item.add_marker(pytest.mark.e2e)
        elif folder in INTEGRATION_FOLDERS or module in INTEGRATION_MODULES:
            item.add_marker(pytest.mark.integration)
