"""Shared fixtures (the compiled control law, the emulator, PyBullet worlds) and Hypothesis profiles.

The control law (the controller's tick, the bridge's clamp) is compiled by Numba on first use and
cached beside its source; a fresh clone compiles it once (about 20 CPU-seconds). :func:`compiled_law`
does that before a test starts a controller or a bridge, as a process or in this one, which would
otherwise spend its start-up compiling while the test's clock runs. It is not autouse: a file that
starts them asks for it (``pytestmark = pytest.mark.usefixtures("compiled_law")``), so one that does
not (``pytest tests/drivers/ati_netft/test_netft_codec.py``) never compiles the law. The full stack
(``sim_backend.experiments.stack.FullStack``) compiles it itself before it starts the processes.

Hypothesis profiles (tests/fuzz/test_fuzz_decoders.py):

* ``ci`` (the default): a few hundred examples per target, no deadline; the fuzz file runs in well
  under a minute on two cores.
* ``fuzz``: 100 000 examples per target (``FUZZ_EXAMPLES`` changes that), for a long run now and then::

      HYPOTHESIS_PROFILE=fuzz nice -n 19 .venv/bin/python -m pytest -q tests/fuzz/test_fuzz_decoders.py \\
          -p no:cacheprovider --hypothesis-show-statistics

The fuzz tests apply the profile named by ``HYPOTHESIS_PROFILE`` themselves (``settings.get_profile``)
instead of it being loaded for the whole session: some tests (test_orientation.py) use ``@given``
without ``@settings``, and a session-wide profile would change how many examples they run.
"""

from __future__ import annotations

import os

import pytest
from hypothesis import settings


def compile_law() -> None:
    """Compile (or load from the cache) the control law: the controller's tick and the bridge's
    command clamp."""
    from controller.core import CooperativeController
    from controller.safety import CommandClamp

    ctl = CooperativeController()
    m = ctl.model
    CommandClamp(ctl.config.safety, m.velocity_limit, m.acceleration_limit, m.lower, m.upper, ctl.ts)


@pytest.fixture(scope="session")
def compiled_law() -> None:
    """The law compiled once, before the first test of a file that asks for it."""
    compile_law()


# --- two workers (pytest-xdist), as `make test` and `make test-fast` run the suite ------------------

#: Tests that run the cell in real time as processes go to one worker, one after another (the
#: ``xdist_group`` of ``--dist loadgroup``); the other worker takes everything else meanwhile. Two of
#: them side by side would be six real-time processes on two cores, and the full stack's acceptance
#: measures timing.
ONE_AT_A_TIME = ("stack", "ros", "netns")


def pytest_configure(config: pytest.Config) -> None:
    """Under ``-n``, compile the law here, before the workers start: two workers compiling it at once
    on a fresh clone would each pay the 20 CPU-seconds and write Numba's cache side by side."""
    if getattr(config, "workerinput", None) is None and config.getoption("numprocesses", None):
        compile_law()


#: The fixtures that start part of the emulated cell, as processes (the emulator, a router) or in this
#: process (the bridge daemon on the emulated devices: ``compiled_law``'s files). A test that asks for
#: one is marked ``cell`` here, so ``make test-fast`` leaves it out.
CELL_FIXTURES = frozenset({"compiled_law", "emulator", "cell", "emulated_cell", "emulator_process",
                           "emulator_without_web_page", "emulator_master", "joint_states_only_master",
                           "two_robot_router", "secure_port", "cell_keys"})


@pytest.fixture(autouse=True)
def real_time_first(request: pytest.FixtureRequest) -> None:
    """Under ``-n``, a test of the real-time group runs at the normal priority and any other at nice
    10, with what it starts, so that the worker beside a full stack does not starve its emulator
    (a 107 ms gap in the wrench, past the bridge's 100 ms watchdog, stopped identify's end-to-end
    run beside a compiling test). A process may raise its nice value but only root may lower it:
    elsewhere a worker stays at 10 once it has been there, as its neighbour does."""
    if getattr(request.config, "workerinput", None) is not None:
        niceness = 0 if request.node.get_closest_marker("xdist_group") else 10
        try:
            os.setpriority(os.PRIO_PROCESS, 0, niceness)
        except PermissionError:
            pass


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        if CELL_FIXTURES.intersection(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.cell)
        if any(item.get_closest_marker(name) for name in ONE_AT_A_TIME):
            item.add_marker(pytest.mark.xdist_group("real-time"))


settings.register_profile("ci", max_examples=300, deadline=None)
settings.register_profile("fuzz", max_examples=int(os.environ.get("FUZZ_EXAMPLES", "100000")), deadline=None)


# --- fixtures shared by several test files ---------------------------------------------------------


@pytest.fixture
def emulator():
    """``emulator(*args)`` starts ``cotrans emulate`` as a process with every endpoint on a free
    loopback port (:func:`sim_backend.experiments.launch.start_emulator`) and returns (process,
    addresses); each is ended by PID at teardown, the last started first."""
    from sim_backend.experiments.launch import start_emulator, stop_process

    started = []

    def start(*args: str):
        proc, addresses = start_emulator(*args)
        started.append(proc)
        return proc, addresses

    yield start
    for proc in reversed(started):
        stop_process(proc)


@pytest.fixture
def sawyer_world():
    """``sawyer_world(config)`` builds a :class:`sim_backend.world.physics.SawyerWorld` (a PyBullet
    client of its own) from a ``WorldConfig``; every one is closed at teardown."""
    from sim_backend.world.physics import SawyerWorld

    worlds = []

    def make(config):
        world = SawyerWorld(config)
        worlds.append(world)
        return world

    yield make
    for world in worlds:
        world.close()
