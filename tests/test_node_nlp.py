"""The NLP built from compiled per-node blocks and collocation's honesty about waypoint
paths (issues 11 and 13)."""

from pathlib import Path

import casadi as ca
import numpy as np

from shoulder_ctrl import timing
from shoulder_ctrl.problem import load_problem
from shoulder_ctrl.timing.node_nlp import Block, NodeNLP

ROOT = Path(__file__).resolve().parents[1]


def test_node_nlp_matches_the_expanded_nlp():
    # min T-like chain: sum (x_k - p)^4 + x_k x_{k+1}, s.t. x_k^2 + x_{k+1} <= 1 (per pair)
    n = 7
    z, p = ca.SX.sym("z", 2), ca.SX.sym("p", 1)
    pair = ca.Function("toy_pair", [z, p], [(z[0] - p[0]) ** 4 + z[0] * z[1] + ca.sin(z[1]), z[0] ** 2 + z[1]])
    blocks = [Block(pair, np.array([[k, k + 1] for k in range(n - 1)]), np.arange(n - 1)[:, None])]
    built = NodeNLP(blocks, n, n - 1, 1)
    opts = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10}
    ours = ca.nlpsol("ours", "ipopt", built.nlp, {**opts, **built.options})
    x, pp = ca.SX.sym("x", n), ca.SX.sym("p", 1)
    f = sum(pair(ca.vertcat(x[k], x[k + 1]), pp)[0] for k in range(n - 1))
    g = ca.vertcat(*[pair(ca.vertcat(x[k], x[k + 1]), pp)[1] for k in range(n - 1)])
    ref = ca.nlpsol("ref", "ipopt", {"x": x, "p": pp, "f": f, "g": g}, opts)
    args = dict(x0=np.zeros(n), p=0.7, ubg=1.0)
    a, b = ours(**args), ref(**args)
    np.testing.assert_allclose(np.asarray(a["x"]), np.asarray(b["x"]), atol=1e-8)
    assert ours.stats()["iter_count"] == ref.stats()["iter_count"]


def test_collocation_on_a_waypoint_path_says_it_ignores_the_waypoints():
    prob = load_problem(ROOT / "problems" / "shoulder_waypoints.toml")
    res = timing.plan(prob, "collocation")
    assert res.success, res.message
    assert "not followed" in res.message and "start and goal" in res.message
