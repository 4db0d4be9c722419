"""Motions psi(t) of the platform: analytic expressions of t, or tables of samples.

An expression motion is parsed from strings such as ``"pi/6*sin(6*t)"`` into a CasADi
expression, so its rates and accelerations are exact derivatives. A table motion is a
C2 cubic spline through samples (t, alpha, beta, gamma).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.interpolate import CubicSpline

from .batch import BatchFunction

_FUNCS = {
    "sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "exp": ca.exp, "sqrt": ca.sqrt, "log": ca.log,
    "tanh": ca.tanh, "atan": ca.atan, "asin": ca.asin, "acos": ca.acos, "abs": ca.fabs,
    "sinh": ca.sinh, "cosh": ca.cosh, "atan2": ca.atan2,
}
#: number of arguments of each function (1 unless listed)
_ARITY = {"atan2": 2}
_CONSTS = {"pi": np.pi, "e": np.e}
_BINOPS = {ast.Add: lambda a, b: a + b, ast.Sub: lambda a, b: a - b, ast.Mult: lambda a, b: a * b,
           ast.Div: lambda a, b: a / b, ast.Pow: lambda a, b: a ** b}
_OP_WORDS = {ast.FloorDiv: "'//'", ast.Mod: "'%'", ast.MatMult: "'@'", ast.BitAnd: "'&'", ast.BitOr: "'|'",
             ast.BitXor: "'^' (use ** for powers)", ast.LShift: "'<<'", ast.RShift: "'>>'",
             ast.Not: "'not'", ast.Invert: "'~'"}
_SYNTAX_WORDS = {ast.Attribute: "attribute access (a.b)", ast.Subscript: "indexing (a[i])",
                 ast.Compare: "comparisons", ast.BoolOp: "'and' / 'or'", ast.IfExp: "'if ... else'",
                 ast.Lambda: "'lambda'", ast.List: "lists", ast.Tuple: "tuples", ast.Dict: "dictionaries",
                 ast.Set: "sets", ast.ListComp: "comprehensions", ast.GeneratorExp: "comprehensions",
                 ast.JoinedStr: "f-strings", ast.NamedExpr: "':='", ast.Starred: "'*' unpacking",
                 ast.Await: "'await'", ast.Constant: "constants other than numbers"}
#: longest expression text, characters (checked before parsing)
MAX_EXPRESSION_CHARS = 2000
#: deepest expression tree (checked before evaluating)
MAX_EXPRESSION_DEPTH = 50


class ExpressionError(ValueError):
    """Raised by :func:`parse_expression` with the reason (wrapped by the problem loader).

    Attributes
    ----------
    key : str
        The key of the expression that failed, when known (set by :func:`parse_motion`).
    """

    def __init__(self, message: str, key: str = ""):
        super().__init__(message)
        self.key = key


def _depth(tree: ast.AST) -> int:
    """Depth of an AST, computed without recursion."""
    deepest, stack = 0, [(tree, 1)]
    while stack:
        node, d = stack.pop()
        deepest = max(deepest, d)
        if deepest > MAX_EXPRESSION_DEPTH:
            return deepest
        stack.extend((child, d + 1) for child in ast.iter_child_nodes(node))
    return deepest


def _fold(value):
    """Refuse a constant sub-expression that is not a finite real number."""
    if isinstance(value, complex) or (isinstance(value, float) and not np.isfinite(value)):
        raise ExpressionError("a constant part of it is not a finite real number")
    return value


def parse_expression(text: str, variables: dict):
    """Parse an arithmetic expression into a CasADi expression.

    Allowed: numbers, the names in ``variables``, ``pi``, ``e``, + - * / **, unary minus and
    the functions sin cos tan exp sqrt log tanh atan asin acos abs sinh cosh (one argument)
    and atan2 (two). At most :data:`MAX_EXPRESSION_CHARS` characters and
    :data:`MAX_EXPRESSION_DEPTH` levels; constant parts are folded and must be finite.

    Raises
    ------
    ExpressionError
        One line naming the rule broken (never the parser's internals).
    """
    if not isinstance(text, str) or not text.strip():
        raise ExpressionError("must be a non-empty expression")
    if len(text) > MAX_EXPRESSION_CHARS:
        raise ExpressionError(f"is {len(text)} characters long: an expression may have at most "
                              f"{MAX_EXPRESSION_CHARS}")
    try:
        tree = ast.parse(text.strip(), mode="eval")
    except SyntaxError as exc:
        raise ExpressionError(f"not a valid expression ({exc.msg})") from None
    except (RecursionError, MemoryError, ValueError):
        raise ExpressionError(f"not a valid expression (nested more than {MAX_EXPRESSION_DEPTH} levels deep)") from None
    if _depth(tree) > MAX_EXPRESSION_DEPTH:
        raise ExpressionError(f"nested more than {MAX_EXPRESSION_DEPTH} levels deep")
    allowed_names = ", ".join([*variables, *_CONSTS])

    def ev(node):
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool):
            try:
                return _fold(float(node.value))
            except OverflowError:
                raise ExpressionError("a number in it is too large") from None
        if isinstance(node, ast.Name):
            if node.id in variables:
                return variables[node.id]
            if node.id in _CONSTS:
                return _CONSTS[node.id]
            raise ExpressionError(f"unknown name {node.id!r}, which is not an allowed name (allowed: {allowed_names})")
        if isinstance(node, (ast.BinOp, ast.UnaryOp)) and type(node.op) in _OP_WORDS:
            raise ExpressionError(f"uses the operator {_OP_WORDS[type(node.op)]}, which is not allowed "
                                  "(allowed: + - * / **)")
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            a, b = ev(node.left), ev(node.right)
            try:
                return _fold(_BINOPS[type(node.op)](a, b))
            except ZeroDivisionError:
                raise ExpressionError("a constant part of it divides by zero") from None
            except OverflowError:
                raise ExpressionError("a constant part of it overflows") from None
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            v = ev(node.operand)
            return -v if isinstance(node.op, ast.USub) else v
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name):
                raise ExpressionError("calls something that is not a function name (allowed: "
                                      f"{', '.join(_FUNCS)})")
            name = node.func.id
            fn = _FUNCS.get(name)
            if fn is None:
                raise ExpressionError(f"calls unknown function {name!r}, which is not an allowed "
                                      f"function (allowed: {', '.join(_FUNCS)})")
            if node.keywords or any(isinstance(a, ast.Starred) for a in node.args):
                raise ExpressionError(f"calls {name!r} with keyword or '*' arguments (give plain arguments)")
            n = _ARITY.get(name, 1)
            if len(node.args) != n:
                raise ExpressionError(f"calls {name!r} with {len(node.args)} arguments: it takes {n}")
            args = [ev(a) for a in node.args]
            try:
                return _fold(fn(*args))
            except (OverflowError, ValueError, ZeroDivisionError):
                raise ExpressionError(f"a constant argument of {name!r} is out of its domain") from None
        words = _SYNTAX_WORDS.get(type(node), f"{type(node).__name__} syntax")
        raise ExpressionError(f"uses {words}, which is not allowed (only numbers, {allowed_names}, "
                              "+ - * / ** and function calls)")

    return ev(tree)


def parse_motion(texts: dict, variable: str, grid) -> ca.Function:
    """Parse three expressions of one variable and check them on a grid.

    Parameters
    ----------
    texts : dict
        key -> expression text (three entries, e.g. alpha, beta, gamma).
    variable : str
        The name of the variable ("t" in s or "s", dimensionless).
    grid : array_like, shape (N,)
        Values of the variable where the expressions and their first two derivatives must be finite.

    Returns
    -------
    casadi.Function
        ``variable -> (value, first derivative, second derivative)``, each of shape (3, 1).

    Raises
    ------
    ExpressionError
        With ``key`` set to the expression that fails, naming the first bad grid value.
    """
    x = ca.SX.sym(variable)
    parts = []
    for key, text in texts.items():
        try:
            parts.append(ca.vertcat(parse_expression(text, {variable: x})))
        except ExpressionError as exc:
            raise ExpressionError(str(exc), key) from None
    v = ca.vertcat(*parts)
    dv = ca.jacobian(v, x)
    fun = ca.Function("motion_check", [x], [v, dv, ca.jacobian(dv, x)])
    grid = np.asarray(grid, float).reshape(1, -1)
    values = [np.asarray(out) for out in fun.map(grid.shape[1])(grid)]
    for order, (out, what) in enumerate(zip(values, ("value", "first derivative", "second derivative"))):
        bad = ~np.isfinite(out)
        if bad.any():
            row, col = np.argwhere(bad)[0]
            raise ExpressionError(f"its {what} is not finite at {variable} = {grid[0, col]:.6g}",
                                  list(texts)[row])
    return fun


@dataclass(frozen=True)
class Motion:
    """A platform motion psi(t), t in [0, duration].

    Use :meth:`sample` to evaluate psi, dpsi, ddpsi on a time grid.
    """

    kind: str                     # "expression" or "table"
    duration: float               # s
    expressions: tuple = ()       # for "expression": the three strings
    table: np.ndarray | None = None   # for "table": shape (N, 4): t, alpha, beta, gamma

    def __post_init__(self):
        if self.kind == "expression":
            t = ca.SX.sym("t")
            psi = ca.vertcat(*[parse_expression(e, {"t": t}) for e in self.expressions])
            dpsi = ca.jacobian(psi, t)
            ddpsi = ca.jacobian(dpsi, t)
            fun = ca.Function("motion", [t], [psi, dpsi, ddpsi], ["t"], ["psi", "dpsi", "ddpsi"])
            object.__setattr__(self, "_batch", BatchFunction(fun))
        else:
            spline = CubicSpline(self.table[:, 0], self.table[:, 1:], axis=0, bc_type="natural")
            object.__setattr__(self, "_spline", spline)

    def sample(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """psi, dpsi, ddpsi at times ``t`` (shape (N,)), each of shape (N, 3), rad, rad/s, rad/s^2."""
        t = np.atleast_1d(np.asarray(t, float))
        if self.kind == "expression":
            psi, dpsi, ddpsi = self._batch(t)
            return psi, dpsi, ddpsi
        sp = self._spline
        return sp(t), sp(t, 1), sp(t, 2)
