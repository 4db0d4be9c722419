import os
from pathlib import Path

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


def pytest_addoption(parser):
    parser.addini("workers", "test processes when -n is not given (pytest-xdist, --dist loadfile); "
                  "0, -n 0 or -p no:xdist run the tests in this process", default="0")


@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config):
    """The ini's ``workers`` as ``-n`` when the command line gives none and more than one test file
    may run (whole files go to a worker: one file gains nothing). Not ``addopts = "-n 2"``:
    ``-p no:xdist`` must keep working, and xdist's options are unknown without it."""
    if not config.pluginmanager.hasplugin("xdist") or hasattr(config, "workerinput"):
        return                                  # no xdist, or inside one of its workers
    if config.option.numprocesses is not None or config.option.tx or config.option.collectonly \
            or config.getoption("usepdb", False):
        return
    files = {arg.split("::")[0] for arg in config.args}
    if len(files) == 1 and os.path.isfile(next(iter(files))):
        return
    workers = int(config.getini("workers"))
    if workers > 0:
        config.option.numprocesses = workers
        if config.option.dist == "no":
            config.option.dist = "loadfile"


ROOT = Path(__file__).resolve().parents[1]
PROBLEMS = ROOT / "problems"
PAPER_PROBLEM = PROBLEMS / "zhang2015_shoulder.toml"

#: seconds after which a wait gives up: only so that a broken test fails instead of hanging the suite,
#: never a measure of speed (tests synchronise on events: a pipe, a file, a process's exit)
HANG_S = 900.0


@pytest.fixture(scope="session")
def fast_run_problem(tmp_path_factory) -> Path:
    """The paper's problem with one configuration in the selection's closed loop (default 4), for tests of
    the main job's mechanics (interrupts, a full disk) that need every stage but not the drive search:
    the loop still runs, a quarter as long. In a folder of its own (the tests check their tmp_path)."""
    folder = tmp_path_factory.mktemp("fast_run_problem")
    path = folder / "zhang2015_shoulder_fast.toml"
    path.write_text(PAPER_PROBLEM.read_text() + "\n[selection]\nclosed_loop_candidates = 1\n")
    return path


@pytest.fixture(scope="session")
def paper_problem():
    import shoulder_ctrl
    return shoulder_ctrl.load_problem(PAPER_PROBLEM)


@pytest.fixture(scope="session")
def paper_model(paper_problem):
    return paper_problem.model


@pytest.fixture(scope="session")
def loaded_model(paper_problem):
    """The paper mechanism with rotor inertia, friction and a payload: every term non-zero."""
    from dataclasses import replace

    import numpy as np

    import shoulder_ctrl
    from shoulder_ctrl.mechanism import RigidBody
    mech = paper_problem.mechanism
    act = replace(mech.actuators, rotor_inertia=np.array([2e-6, 3e-6, 4e-6]), gear_ratio=np.array([10.0, 12.0, 8.0]),
                  viscous_friction=np.array([1e-3, 2e-3, 1.5e-3]), coulomb_friction=np.array([5e-3, 4e-3, 6e-3]))
    arm = RigidBody("arm", 0.8, [0.01, -0.02, -0.12],
                    [[4e-3, 1e-4, 2e-4], [1e-4, 3.5e-3, -1e-4], [2e-4, -1e-4, 1e-3]])
    return shoulder_ctrl.build_model(mech.with_actuators(act).with_payload(arm))
