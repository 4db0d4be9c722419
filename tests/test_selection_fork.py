"""The selection's closed loop on both cores (issue 20, the speed aim): this process and a child forked
from it each evaluate a static share of the configurations (the parent jobs 0, 2, ..., the child 1, 3,
...); the same decision as one process, the child's artifacts usable here; a job's exception raised in
job order; a dead child's jobs evaluated in this process. Interrupts: tests/test_interrupts.py."""

import dataclasses
import math
import os
import pickle

import numpy as np
import pytest

from shoulder_ctrl import forked
from shoulder_ctrl import selection_loop as sl
from shoulder_ctrl.blas import BlasThreads
from shoulder_ctrl.errors import InputError
from shoulder_ctrl.selection_loop import ClosedLoopCandidate, LoopSettings, closed_loop_selection

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork (Linux)")


def _numbers(c: ClosedLoopCandidate) -> dict:
    s = c.summary()
    s.pop("elapsed_s")
    return s


def _leaves(a, b, path=""):
    """Pairs of numbers at the same place in two summaries (the rest compared for equality)."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            yield from _leaves(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            yield from _leaves(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        yield path, a, b
    else:
        assert a == b, (path, a, b)


# ------------------------------------------------------------------------ the motion-only study (no plan)
@pytest.fixture(scope="module")
def motion_runs(paper_problem):
    """The paper's problem without [path] (the closed loop tunes and simulates the motion: nothing depends
    on an earlier job), two configurations: one process, two processes, two with the child dying."""
    from shoulder_ctrl.motors import stage_study, study_settings
    p = dataclasses.replace(paper_problem, raw={k: v for k, v in paper_problem.raw.items() if k != "path"})
    res = stage_study(p, study_settings(p, cycles=["motion"], dt=5e-3))
    settings = LoopSettings(candidates=2)
    one = closed_loop_selection(p, res, settings, workers=1, dt=5e-3)
    two = closed_loop_selection(p, res, settings, workers=2, dt=5e-3)
    os.environ[forked.TEST_CHILD_EXIT_ENV] = "1"
    try:
        dead = closed_loop_selection(p, res, settings, workers=2, dt=5e-3)
    finally:
        del os.environ[forked.TEST_CHILD_EXIT_ENV]
    return p, one, two, dead


def test_forked_run_gives_the_sequential_numbers(motion_runs):
    """Without a plan no job depends on another's state: every number and verdict is equal."""
    _, one, two, _ = motion_runs
    assert one.backend == "local (1 process)" and two.backend == "local (2 processes, fork)"
    assert len(two.candidates) == 2
    for a, b in zip(one.candidates, two.candidates):
        assert _numbers(a) == _numbers(b) and a.drives == b.drives       # with every verdict (NaN as None)
        assert math.isfinite(a.max_error_deg) and a.margins and a.gains
    assert (one.selected, one.message, one.runner_up) == (two.selected, two.message, two.runner_up)


def test_the_childs_artifacts_are_usable_here(motion_runs):
    """Job 1 came from the child, pickled: its problem builds its model here, its runs are the sequential
    run's sample for sample."""
    _, one, two, _ = motion_runs
    a, b = one.candidates[1], two.candidates[1]
    qa, qb = a.artifacts["problem"], b.artifacts["problem"]
    assert qb is not qa and "model" not in qb.__dict__          # shipped without its compiled model ...
    rng = np.random.default_rng(20)
    psi, dpsi, ddpsi = rng.uniform(-0.4, 0.4, (7, 3)), rng.uniform(-2, 2, (7, 3)), rng.uniform(-30, 30, (7, 3))
    assert np.array_equal(qb.model.np.inverse_dynamics(psi, dpsi, ddpsi),     # ... built again on first use
                          qa.model.np.inverse_dynamics(psi, dpsi, ddpsi))
    t = np.linspace(0.0, qa.motion.duration, 333)
    assert all(np.array_equal(x, y) for x, y in zip(qb.motion.sample(t), qa.motion.sample(t)))
    ra, rb = a.artifacts["simulation"].results[0], b.artifacts["simulation"].results[0]
    assert np.array_equal(ra.theta, rb.theta) and np.array_equal(ra.t, rb.t)
    # the pick's problem is the candidate's own: the later stages test its identity with the timing's
    assert [d.label for d in qb.drives] == [d.label for d in b.drives]


def test_a_dead_child_s_jobs_are_evaluated_here(motion_runs):
    """The child ends (os._exit(3)) before its first job: this process evaluates it, the same decision."""
    _, one, _, dead = motion_runs
    assert dead.backend == ("local (2 processes, fork; the child ended with exit code 3: its 1 missing job "
                            "evaluated in this process)")
    for a, b in zip(one.candidates, dead.candidates):
        assert _numbers(a) == _numbers(b)
    assert (one.selected, one.message) == (dead.selected, dead.message)


# ------------------------------------------------------------------------ the paper's problem (planned)
@pytest.fixture(scope="module")
def paper_runs(paper_problem):
    """Two configurations of the paper's problem, one process then two, each from the same continuation
    memory (the smooth planner's last solutions, as the sizing left them)."""
    from shoulder_ctrl.motors import stage_study, study_settings
    from shoulder_ctrl.timing import smooth
    st = study_settings(paper_problem)
    res = stage_study(paper_problem, st)
    settings = LoopSettings(candidates=2)
    saved = dict(smooth._MEMORY)
    one = closed_loop_selection(paper_problem, res, settings, workers=1, dt=st.dt, dwell=st.dwell)
    smooth._MEMORY.clear()
    smooth._MEMORY.update(saved)
    two = closed_loop_selection(paper_problem, res, settings, workers=2, dt=st.dt, dwell=st.dwell)
    return one, two


def test_forked_plans_give_the_sequential_decision(paper_runs):
    """Job 0 runs here from the same state: equal. Job 1 runs in the child, whose smooth plan starts from
    the problem's own plan (stretched) instead of job 0's: both are IPOPT optima to its tolerance (1e-7 on
    the scaled problem, the nodes re-expanded until they move by < 1e-3 in s). The duration is stationary
    at the optimum: it agrees to about 1e-6 (measured 7e-7; tests/test_selection_loop.py's continuation
    against a cold start: rel 1e-6), asserted to 1e-5. The profile itself only to about 1e-5 of its scale
    (the sampled jerk), and what is a maximum over the ticks of a quantised loop driven by it (the tracking
    error, the margins on the own cycle) moves more: measured 3e-4 relative at most (the max tracking
    error), asserted to 3e-3. Statuses, verdicts' names and statuses, the gains (a function of the plant),
    the pick: equal."""
    one, two = paper_runs
    assert two.backend == "local (2 processes, fork)" and len(two.candidates) == 2
    a0, b0 = one.candidates[0], two.candidates[0]
    assert _numbers(a0) == _numbers(b0)
    a, b = one.candidates[1], two.candidates[1]
    assert b.cycle_s == pytest.approx(a.cycle_s, rel=1e-5) and a.cycle_s != b.cycle_s   # started elsewhere
    for path, x, y in _leaves({k: v for k, v in _numbers(a).items() if k != "reason"},
                              {k: v for k, v in _numbers(b).items() if k != "reason"}):
        assert y == pytest.approx(x, rel=3e-3), path
    assert [(v.name, v.status) for v in a.verdicts] == [(v.name, v.status) for v in b.verdicts]
    assert (a.status, a.gains) == (b.status, b.gains)
    assert one.selected == two.selected and one.success == two.success
    assert one.runner_up.split(":")[0] == two.runner_up.split(":")[0]
    # the child's plan is usable here: its trajectory samples as the child's own evaluation of it would
    timing = b.artifacts["timing"]
    t = np.linspace(0.0, timing.duration_s, 501)
    psi = timing.trajectory.sample(t)[0]
    ref = a.artifacts["timing"].trajectory.sample(t * a.cycle_s / b.cycle_s)[0]
    assert np.abs(psi - ref).max() <= 1e-4 * np.abs(ref).max()     # the same motion (6e-6 of it measured)


# ------------------------------------------------------------------------ the job's exceptions, pickling
def _fake_cand(rank):
    return ClosedLoopCandidate(rank=rank, candidates=(rank,) * 3, labels=(f"drive{rank}",) * 3, drives=(),
                               mass_kg=1.0 + rank, cost=math.nan, status="pass", artifacts={"pid": os.getpid()})


def _fake_jobs(n):
    return [dict(rank=k) for k in range(n)]


def test_a_jobs_exception_comes_back_in_job_order(monkeypatch):
    """The child's job 1 raises, the parent's job 2 too: job 1's exception (type and message) is raised,
    as one process would raise it; no child is left."""
    def fake(problem, *, rank, **_):
        if rank == 1:
            raise InputError(f"drive {rank}: a bad value (raised in process {os.getpid()})")
        if rank == 2:
            raise ValueError("the parent's own")
        return _fake_cand(rank)
    monkeypatch.setattr(sl, "evaluate_configuration", fake)
    before = _children()
    with pytest.raises(InputError, match=r"^drive 1: a bad value \(raised in process (\d+)\)$") as info:
        sl._run(None, _fake_jobs(4), None, 2)
    assert int(str(info.value).split()[-1][:-1]) != os.getpid()           # it was raised in the child
    with pytest.raises(ValueError, match="^the parent's own$"):           # the parent's, when first in order
        sl._run(None, _fake_jobs(4)[2:] + _fake_jobs(2)[:1], None, 2)
    assert _children() <= before                                          # every forked child reaped


def test_static_shares_and_an_unpicklable_result(monkeypatch):
    """Jobs 0 and 2 run here, 1 and 3 in the child, in that order; a result the child cannot pickle is
    evaluated here instead (the backend says why)."""
    def fake(problem, *, rank, **_):
        c = _fake_cand(rank)
        if rank == 3 and os.getpid() != parent:
            return dataclasses.replace(c, artifacts={"pid": os.getpid(), "lock": __import__("threading").Lock()})
        return c
    parent = os.getpid()
    monkeypatch.setattr(sl, "evaluate_configuration", fake)
    before = _children()
    out, backend = sl._run(None, _fake_jobs(4), None, 2)
    pids = [c.artifacts["pid"] for c in out]
    assert [c.rank for c in out] == [0, 1, 2, 3]
    assert pids[0] == pids[2] == pids[3] == parent and pids[1] != parent
    assert backend == ("local (2 processes, fork; the child could not pickle a result: its 1 missing job "
                       "evaluated in this process)")
    out, backend = sl._run(None, _fake_jobs(1), None, None)              # one job: this process only
    assert backend == "local (1 process)" and out[0].artifacts["pid"] == parent
    assert _children() <= before                                          # every forked child reaped


def _children() -> set:
    """This process's child pids, running or unreaped (Linux: /proc/self/task/*/children): other tests in
    the same process may keep theirs (a figure worker, a cluster), so a test compares before and after."""
    import glob
    out = set()
    for f in glob.glob("/proc/self/task/*/children"):
        with open(f) as fh:
            out.update(int(x) for x in fh.read().split())
    return out


def test_blas_threads_limited_and_put_back():
    """The OpenBLAS builds loaded (NumPy's at least) run on one thread in the forked loop, then as before."""
    import ctypes
    np.linalg.solve(np.eye(3), np.ones(3))

    def counts():
        out = {}
        for line in open("/proc/self/maps"):
            path = line.split()[-1]
            if "openblas" in line.lower() and path.startswith("/") and path not in out:
                lib = ctypes.CDLL(path)
                get = next((getattr(lib, g) for g, _ in BlasThreads.NAMES if hasattr(lib, g)), None)
                if get is not None:
                    out[path] = int(get())
        return out
    before = counts()
    assert any("numpy" in p for p in before), before
    blas = BlasThreads()
    blas.limit(1)
    try:
        assert set(counts().values()) == {1}
    finally:
        blas.restore()
    assert counts() == before


def test_auto_workers():
    cores = len(os.sched_getaffinity(0))
    assert sl.auto_workers(1) == 1 and sl.auto_workers(0) == 1
    assert sl.auto_workers(4) == (2 if cores >= 2 else 1)


def test_problem_and_path_pickle_without_their_compiled_code(paper_problem):
    """A used problem and path pickle (the compiled model and evaluator dropped) and give the same numbers."""
    from shoulder_ctrl.paths import point_to_point, problem_path
    path = problem_path(paper_problem)
    s = np.linspace(0.0, 1.0, 101)
    before = path.evaluate(s)
    paper_problem.model.np.joint_inertia(np.zeros((3, 3)))
    q, path2 = pickle.loads(pickle.dumps((paper_problem, path)))
    assert "model" not in q.__dict__ and not hasattr(path2, "_batch")
    assert all(np.array_equal(x, y) for x, y in zip(path2.evaluate(s), before))
    wp = point_to_point([0.1, -0.2, 0.3], [-0.3, 0.2, 0.1])
    before = wp.evaluate(s)
    assert all(np.array_equal(x, y) for x, y in zip(pickle.loads(pickle.dumps(wp)).evaluate(s), before))
    psi = np.zeros((3, 3))
    assert np.array_equal(q.model.np.joint_inertia(psi), paper_problem.model.np.joint_inertia(psi))


@pytest.mark.parametrize("bad", [0, -2, 1.5, "2", True])
def test_bad_workers_is_one_line_naming_it(bad):
    with pytest.raises(InputError, match=r"^workers = .*: must be an integer >= 1"):
        sl._run(None, _fake_jobs(2), None, bad)
