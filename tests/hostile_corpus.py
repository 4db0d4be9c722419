"""A generated corpus of hostile problem and scenario files (issue 9).

:func:`corpus` returns :class:`Case` objects, each a small set of files (TOML text, CSV text or
raw bytes) to write into an empty folder, the file to load and whether it is a problem or a
scenario. The cases are:

* every key of every shipped problem (``problems/*.toml``) and scenario (``sims/*.toml``)
  deleted, retyped (string, bool, array, table), set to NaN, +-inf, 0, -1, 1e300, 1e-300,
  the empty string, a list of the wrong length, plus an unknown sibling key;
* hostile expressions in ``[motion]`` and ``[path]``;
* hostile CSV references (absolute, outside the folder, through a symbolic link, not UTF-8,
  non-finite, no header, too few rows);
* hostile names (path separators, parent folders, control characters, empty, long);
* TOML-level cases (byte-order mark, duplicate key, deep nesting, syntax error, not UTF-8,
  a scenario given as a problem and the reverse).

Each case carries the key path a rejection must name (``key``; '' when any is fine).
"""

from __future__ import annotations

import copy
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the values every key is mutated to: label -> value (None means: delete the key)
MUTATIONS = {
    "delete": None, "string": "x", "bool": True, "array": [1, 2], "table": {"a": 1},
    "nan": math.nan, "inf": math.inf, "-inf": -math.inf, "zero": 0, "negative": -1,
    "huge": 1e300, "tiny": 1e-300, "empty": "",
}

HOSTILE_EXPRESSIONS = [
    "1/0", "0**-1", "9**9**9", "(-1)**0.5", "sin()", "sin(t,t)", "atan2(t)", "+".join(["t"] * 3000),
    "-" * 100_000 + "t", "t/0", "log(0)", "sqrt(-1)", "1e999*t", "open('x')", "__import__('os')",
    "t.__class__", "[t]", "t if t else t", "lambda: 1", "t[0]", "'a'", "", "10**400", "sqrt(t)",
    "(" * 60 + "t" + ")" * 60, "t % 2", "t // 2", "t ^ 2", "f'{t}'", "sin(x=t)",
]

HOSTILE_NAMES = ["../../x", "/tmp/abs_name", "", "a/b", "a\nb", "a\u0000b", "x" * 300, ".hidden", "..",
                 "a\\b", " ", "\u202e", "ok name"]


@dataclass(frozen=True)
class Case:
    """One hostile input.

    Attributes
    ----------
    label : str
        What was done (for test ids and counts).
    kind : str
        "problem" or "scenario": the loader to use.
    entry : str
        The file to load, relative to the case's folder.
    files : dict
        relative path -> str (text) or bytes; "@link:TARGET" makes a symbolic link to TARGET.
    key : str
        A key path a rejection must name ('' when none is required).
    expect : str
        "reject" when the case must be refused, "load" when it must load, '' when either is fine.
    """

    label: str
    kind: str
    entry: str
    files: dict = field(default_factory=dict)
    key: str = ""
    expect: str = ""

    def write(self, folder: Path) -> Path:
        """Write the files into ``folder`` and return the path of the entry file."""
        for rel, content in self.files.items():
            p = folder / rel
            p.parent.mkdir(parents=True, exist_ok=True)
            if isinstance(content, str) and content.startswith("@link:"):
                p.symlink_to(content[len("@link:"):])
            elif isinstance(content, bytes):
                p.write_bytes(content)
            else:
                p.write_text(content, encoding="utf-8")
        return folder / self.entry


# ----------------------------------------------------------------------------- TOML writing

def with_timing(text: str, line: str) -> str:
    """``text`` with ``line`` in its ``[timing]`` table (added at the end when the file has none)."""
    lines = text.splitlines(keepends=True)
    for i, ln in enumerate(lines):
        if ln.split("#")[0].strip() == "[timing]":
            return "".join(lines[:i + 1] + [line + "\n"] + lines[i + 1:])
    return text + "\n[timing]\n" + line + "\n"

def _quote(text: str) -> str:
    """A TOML basic string of ``text`` (control characters escaped)."""
    body = "".join(ch if ch.isprintable() and ch not in '"\\' else
                   {'"': '\\"', "\\": "\\\\"}.get(ch, f"\\u{ord(ch):04x}") for ch in text)
    return f'"{body}"'


def _bare(key: str) -> str:
    if key and all(c.isalnum() or c in "_-" for c in key) and key.isascii():
        return key
    return _quote(key)


def _value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return _quote(v)
    if isinstance(v, list):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_bare(k)} = {_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def dumps(data: dict, prefix: str = "") -> str:
    """A TOML text of ``data`` (tables as [headers], arrays of tables as [[headers]])."""
    lines, tables = [], []
    for k, v in data.items():
        if isinstance(v, dict):
            tables.append((k, v, False))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.append((k, v, True))
        else:
            lines.append(f"{_bare(k)} = {_value(v)}")
    out = "\n".join(lines) + ("\n" if lines else "")
    for k, v, many in tables:
        name = f"{prefix}.{_bare(k)}" if prefix else _bare(k)
        if many:
            for item in v:
                out += f"\n[[{name}]]\n" + dumps(item, name)
        else:
            out += f"\n[{name}]\n" + dumps(v, name)
    return out


# ----------------------------------------------------------------------------- key mutations
def _leaves(data: dict, path: tuple = ()):
    """Every key path of ``data`` (tables included), depth first."""
    for k, v in data.items():
        yield path + (k,)
        if isinstance(v, dict):
            yield from _leaves(v, path + (k,))
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            for i, item in enumerate(v):
                yield from _leaves(item, path + (k, i))


def _shown(path: tuple) -> str:
    out = ""
    for p in path:
        out += f"[{p}]" if isinstance(p, int) else (f".{p}" if out else p)
    return out


def _parent(data: dict, path: tuple):
    node = data
    for p in path[:-1]:
        node = node[p]
    return node


def _mutants(data: dict):
    for path in _leaves(data):
        parent = _parent(data, path)
        old = parent[path[-1]]
        for label, value in MUTATIONS.items():
            d = copy.deepcopy(data)
            par = _parent(d, path)
            if value is None:
                del par[path[-1]]
            else:
                par[path[-1]] = value
            yield f"{_shown(path)}:{label}", d, _shown(path)
        if isinstance(old, list):
            d = copy.deepcopy(data)
            _parent(d, path)[path[-1]] = old[:-1] if len(old) > 1 else old * 2
            yield f"{_shown(path)}:wrong-length", d, _shown(path)
        elif isinstance(old, (int, float)) and not isinstance(old, bool):
            d = copy.deepcopy(data)
            _parent(d, path)[path[-1]] = [old, old]
            yield f"{_shown(path)}:wrong-length", d, _shown(path)
    tables = [()] + [p for p in _leaves(data) if isinstance(_parent(data, p)[p[-1]], dict)]
    for path in tables:
        d = copy.deepcopy(data)
        target = d
        for p in path:
            target = target[p]
        target["zz_unknown_key"] = 1
        yield f"{_shown(path) or 'root'}:unknown-sibling", d, _shown(path + ("zz_unknown_key",))


def _problem_files() -> list[Path]:
    return sorted((ROOT / "problems").glob("*.toml"))


def _scenario_files() -> list[Path]:
    return sorted((ROOT / "sims").glob("*.toml"))


def _with_problems(files: dict) -> dict:
    """The case's files plus the shipped problems (which scenarios name as ../problems/...)."""
    out = {f"problems/{p.name}": p.read_text(encoding="utf-8") for p in _problem_files()}
    out.update(files)
    return out


def key_cases() -> list[Case]:
    """Every key of every shipped problem and scenario, mutated."""
    cases = []
    for src in _problem_files():
        data = tomllib.loads(src.read_text(encoding="utf-8"))
        for label, d, key in _mutants(data):
            cases.append(Case(f"{src.stem}/{label}", "problem", f"problems/{src.name}",
                              {f"problems/{src.name}": dumps(d)}, key))
    for src in _scenario_files():
        data = tomllib.loads(src.read_text(encoding="utf-8"))
        for label, d, key in _mutants(data):
            cases.append(Case(f"{src.stem}/{label}", "scenario", f"sims/{src.name}",
                              _with_problems({f"sims/{src.name}": dumps(d)}), key))
    return cases


# ----------------------------------------------------------------------------- targeted cases
_PROBLEM = ROOT / "problems" / "zhang2015_shoulder.toml"
_GOOD_CSV = "t,alpha,beta,gamma\n" + "".join(f"{0.1 * i:g},{0.01 * i:g},0,0\n" for i in range(10))


def _problem_with(**tables) -> str:
    data = tomllib.loads(_PROBLEM.read_text(encoding="utf-8"))
    for k, v in tables.items():
        if v is None:
            data.pop(k, None)
        else:
            data[k] = v
    return dumps(data)


def expression_cases() -> list[Case]:
    """Hostile expressions in [motion] (of t) and [path] (of s)."""
    cases = []
    for i, e in enumerate(HOSTILE_EXPRESSIONS):
        motion = {"kind": "expression", "alpha": e, "beta": "0", "gamma": "0", "duration": 1.0}
        expect = "load" if e.startswith("((") else "reject"
        cases.append(Case(f"expression/motion/{i}", "problem", "p/p.toml",
                          {"p/p.toml": _problem_with(motion=motion)}, "motion.alpha", expect))
        es = e.replace("t", "s") if "__" not in e and "lambda" not in e else e
        path = {"kind": "expression", "alpha": es, "beta": "0", "gamma": "0"}
        cases.append(Case(f"expression/path/{i}", "problem", "p/p.toml",
                          {"p/p.toml": _problem_with(path=path)}, "path.alpha", expect))
    return cases


def _csv_variants() -> dict:
    """label -> (files besides the entry, csv key value)."""
    return {
        "absolute": ({}, "/etc/passwd"),
        "outside": ({"outside.csv": _GOOD_CSV}, "../outside.csv"),
        "symlink-out": ({"outside.csv": _GOOD_CSV, "p/link.csv": "@link:../outside.csv"}, "link.csv"),
        "missing": ({}, "nope.csv"),
        "empty-name": ({}, ""),
        "folder": ({"p/dir/x": "x"}, "dir"),
        "not-utf8": ({"p/m.csv": b"t,alpha,beta,gamma\n0,\xff\xfe,0,0\n"}, "m.csv"),
        "binary": ({"p/m.csv": bytes(range(256)) * 4}, "m.csv"),
        "no-header": ({"p/m.csv": "root:x:0:0:root:/root:/bin/bash\n1,2,3,4\n"}, "m.csv"),
        "nan": ({"p/m.csv": _GOOD_CSV + "1.0,nan,0,0\n"}, "m.csv"),
        "inf": ({"p/m.csv": _GOOD_CSV + "1.0,inf,0,0\n"}, "m.csv"),
        "text-value": ({"p/m.csv": _GOOD_CSV + "1.0,abc,0,0\n"}, "m.csv"),
        "short-row": ({"p/m.csv": _GOOD_CSV + "1.0\n"}, "m.csv"),
        "few-rows": ({"p/m.csv": "t,alpha,beta,gamma\n0,0,0,0\n1,0,0,0\n"}, "m.csv"),
        "decreasing": ({"p/m.csv": "t,alpha,beta,gamma\n0,0,0,0\n2,0,0,0\n1,0,0,0\n3,0,0,0\n4,0,0,0\n"}, "m.csv"),
        "huge-field": ({"p/m.csv": "t,alpha,beta,gamma\n" + "1" * 200_000 + ",0,0,0\n"}, "m.csv"),
        "bom": ({"p/m.csv": "\ufeff" + _GOOD_CSV}, "m.csv"),
        "good": ({"p/m.csv": _GOOD_CSV}, "m.csv"),
    }


def csv_cases() -> list[Case]:
    """Hostile CSV files named by a problem's [motion] and a scenario's [reference]."""
    cases = []
    for label, (extra, value) in _csv_variants().items():
        motion = {"kind": "table", "csv": value}
        files = {"p/p.toml": _problem_with(motion=motion), **extra}
        expect = "load" if label in ("good", "bom") else "reject"
        cases.append(Case(f"csv/motion/{label}", "problem", "p/p.toml", files, "motion.csv", expect))
        scen = (f'problem = "{_PROBLEM.as_posix()}"\n[reference]\nkind = "csv"\nfile = {_value(value)}\n'
                '[controller]\nkind = "computed_torque"\nkp = 900\nkd = 60\n')
        cases.append(Case(f"csv/reference/{label}", "scenario", "p/s.toml", {"p/s.toml": scen, **extra},
                          "reference.file", expect))
    return cases


def name_cases() -> list[Case]:
    """Hostile display names in a problem and a scenario."""
    cases = []
    for i, name in enumerate(HOSTILE_NAMES):
        scen = (f'name = {_value(name)}\nproblem = "{_PROBLEM.as_posix()}"\n'
                '[controller]\nkind = "computed_torque"\nkp = 900\nkd = 60\n')
        cases.append(Case(f"name/scenario/{i}", "scenario", "p/s.toml", {"p/s.toml": scen}, "name"))
        data = tomllib.loads(_PROBLEM.read_text(encoding="utf-8"))
        data["name"] = name
        cases.append(Case(f"name/problem/{i}", "problem", "p/p.toml", {"p/p.toml": dumps(data)}, "name"))
    return cases


def file_cases() -> list[Case]:
    """TOML-level cases: encoding, duplicates, nesting, wrong kind of file."""
    text = _PROBLEM.read_text(encoding="utf-8")
    scen = (ROOT / "sims" / "paper_computed_torque.toml").read_text(encoding="utf-8")
    deep = "x = " + "[" * 100_000 + "]" * 100_000 + "\n"
    return [
        Case("file/bom", "problem", "p/p.toml", {"p/p.toml": "\ufeff" + text}),
        Case("file/duplicate-key", "problem", "p/p.toml", {"p/p.toml": text.replace(
            "max_speed = 6.0", "max_speed = 6.0\nmax_speed = 7.0")}, "max_speed"),
        Case("file/duplicate-table", "problem", "p/p.toml", {"p/p.toml": text + "\n[actuators]\nmax_torque = 1\n"},
             "actuators"),
        Case("file/deep-array", "problem", "p/p.toml", {"p/p.toml": deep}),
        Case("file/deep-table", "problem", "p/p.toml", {"p/p.toml": "x = " + "{a = " * 5000 + "1" + "}" * 5000}),
        Case("file/syntax", "problem", "p/p.toml", {"p/p.toml": text + "\n[[[\n"}),
        Case("file/not-utf8", "problem", "p/p.toml", {"p/p.toml": text.encode() + b"\n# \xff\xfe\n"}),
        Case("file/nul", "problem", "p/p.toml", {"p/p.toml": text.encode() + b"\x00"}),
        Case("file/empty", "problem", "p/p.toml", {"p/p.toml": ""}, "mechanism"),
        Case("file/missing", "problem", "p/nope.toml", {}),
        Case("file/folder", "problem", "p/d.toml", {"p/d.toml/x": "x"}),
        Case("file/scenario-as-problem", "problem", "sims/s.toml", _with_problems({"sims/s.toml": scen})),
        Case("file/problem-as-scenario", "scenario", "p/p.toml", {"p/p.toml": text}),
        Case("file/typo-required", "problem", "p/p.toml", {"p/p.toml": text.replace("max_torque =", "max_torqe =")},
             "max_torque"),
        Case("file/selection-3", "problem", "p/p.toml", {"p/p.toml": "selection = 3\n" + text}, "selection = 3"),
        Case("file/timing-3", "problem", "p/p.toml", {"p/p.toml": "timing = 3\n" + text}, "'timing'"),
        Case("file/path-3", "problem", "p/p.toml", {"p/p.toml": text.replace("[path]", "[pathx]")}, "pathx"),
        Case("file/huge-value", "problem", "p/p.toml", {"p/p.toml": text.replace(
            'kind = "rods"', 'kind = "' + "a" * 1_048_576 + '"')}, "mass_model.kind"),
        Case("file/grid-points", "problem", "p/p.toml", {"p/p.toml": with_timing(text, "grid_points = 1000000000")},
             "timing.grid_points"),
        Case("file/check-rate", "problem", "p/p.toml", {"p/p.toml": with_timing(text, "check_rate = 1e12")},
             "timing.check_rate"),
        Case("file/max-speed", "problem", "p/p.toml", {"p/p.toml": text.replace("max_speed = 6.0", "max_speed = 1e-6")},
             "actuators.max_speed"),
        Case("file/rate-substeps", "scenario", "sims/s.toml", _with_problems({"sims/s.toml": scen.replace(
            "rate = 1000.0\nsubsteps = 1", "rate = 1e5\nsubsteps = 1000")}), "control"),
        Case("file/method-empty", "scenario", "p/s.toml", {"p/s.toml": (
            f'problem = "{_PROBLEM.as_posix()}"\n[reference]\nkind = "plan"\nmethod = ""\n'
            '[controller]\nkind = "computed_torque"\n')}, "reference.method"),
    ]


def selection_cases() -> list[Case]:
    """``[selection]``: catalogue references outside the folder, sample spacings out of bounds."""
    text = _PROBLEM.read_text(encoding="utf-8")
    catalog = (ROOT / "shoulder_ctrl" / "data" / "catalog.toml").read_text(encoding="utf-8")

    def sel(body: str) -> dict:
        return {"p/p.toml": text + "\n[selection]\n" + body + "\n"}
    cases = [
        Case("selection/catalog-absolute", "problem", "p/p.toml", sel('catalog = "/etc/passwd"'),
             "selection.catalog", "reject"),
        Case("selection/catalog-outside", "problem", "p/p.toml", {**sel('catalog = "../c.toml"'), "c.toml": catalog},
             "selection.catalog", "reject"),
        Case("selection/catalog-link-out", "problem", "p/p.toml",
             {**sel('catalog = "l.toml"'), "c.toml": catalog, "p/l.toml": "@link:../c.toml"}, "selection.catalog",
             "reject"),
        Case("selection/catalog-missing", "problem", "p/p.toml", sel('catalog = "none.toml"'), "selection.catalog",
             "reject"),
        Case("selection/catalog-folder", "problem", "p/p.toml", {**sel('catalog = "d"'), "p/d/x": "x"},
             "selection.catalog", "reject"),
        Case("selection/catalog-inside", "problem", "p/p.toml", {**sel('catalog = "c.toml"'), "p/c.toml": catalog},
             "", "load"),
        Case("selection/catalog-shipped", "problem", "p/p.toml", sel('catalog = "shipped"'), "", "load"),
    ]
    for v in ("nan", "inf", "-1.0", "0", "1e300", "1e-300", '"x"'):
        cases.append(Case(f"selection/dt={v}", "problem", "p/p.toml", sel(f"dt = {v}"), "selection.dt", "reject"))
    for v in ("nan", "inf", "-1.0", "1e300"):
        cases.append(Case(f"selection/dwell={v}", "problem", "p/p.toml", sel(f"dwell = {v}"), "selection.dwell",
                          "reject"))
    return cases


def corpus() -> list[Case]:
    """Every case, in a fixed order."""
    return [*key_cases(), *expression_cases(), *csv_cases(), *name_cases(), *file_cases(), *selection_cases()]


# ----------------------------------------------------------------------------- the command line
@dataclass(frozen=True)
class CliCase:
    """One hostile command line.

    Attributes
    ----------
    label : str
        ``command option=value`` (for test ids and counts).
    argv : tuple of str
        The arguments after ``shoulder-ctrl`` (every positional argument, then the options); ``{out}``
        and ``{tmp}`` stand for a fresh output folder and the case's scratch folder, ``{ro}`` for a
        folder this user cannot write to.
    option : str
        The option (or the file argument, placeholders allowed) the one stderr line must name.
    files : dict
        relative path -> text: files :meth:`write` puts in the scratch folder before the run (e.g. a
        small valid data file for ``identify``; never committed output).
    """

    label: str
    argv: tuple
    option: str
    files: dict = field(default_factory=dict)

    def args(self, tmp: Path, ro: Path) -> list[str]:
        """``argv`` with the placeholders filled in for the scratch folder ``tmp`` and read-only ``ro``."""
        return [a.replace("{out}", str(tmp / "out")).replace("{tmp}", str(tmp)).replace("{ro}", str(ro))
                for a in self.argv]

    def named(self, tmp: Path, ro: Path) -> str:
        """:attr:`option` with the placeholders filled in (a file argument the message must name)."""
        return self.option.replace("{tmp}", str(tmp)).replace("{ro}", str(ro))

    def write(self, tmp: Path) -> None:
        """Write :attr:`files` into ``tmp``."""
        for rel, text in self.files.items():
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            (tmp / rel).write_text(text, encoding="utf-8")


#: the values every numeric option is set to
CLI_NUMBERS = ("nan", "inf", "-1", "0", "1e300", "1e-300", "", "x")

_SCENARIO = ROOT / "sims" / "paper_pd_feedforward.toml"
_DESIGN = ROOT / "problems" / "design_shoulder.toml"


def data_csv(rows: int = 60, rate: float = 100.0) -> str:
    """A small data file of ``identify``'s columns (identification.data: t, theta1..3, tau1..3) at ``rate``
    Hz: valid, so a refusal of a case is its option's (the motion is a slow sine; no physics needed)."""
    lines = ["t,theta1,theta2,theta3,tau1,tau2,tau3"]
    for k in range(rows):
        t = k / rate
        lines.append(f"{t:.6f},{0.1 * math.sin(t):.6f},{0.1 * math.cos(t):.6f},0,0.01,0.02,0.03")
    return "\n".join(lines) + "\n"


#: files every case of a command gets in its scratch folder
CLI_FILES = {"identify": {"data.csv": data_csv()}}


def data_variants() -> dict:
    """label -> the text of a hostile ``identify`` data file (each refused by identification.data before any
    numerics; the header or a cell holding SECRET must never be echoed)."""
    good = data_csv()
    head, *rows = good.splitlines()
    return {
        "empty": "", "header-only": head + "\n", "few-rows": "\n".join([head, *rows[:10]]) + "\n",
        "secret-header": "TOP-SECRET-TOKEN,password=hunter2\n" + "\n".join(rows) + "\n",
        "missing-column": "\n".join(ln.rsplit(",", 1)[0] for ln in good.splitlines()) + "\n",
        "two-velocities": "\n".join([head + ",dtheta1,dtheta2", *(r + ",0,0" for r in rows)]) + "\n",
        "text-cell": good.replace(",0.01,", ",SECRETSECRETSECRETSECRET" + "x" * 1000 + ",", 1),
        "nan": good.replace(",0.01,", ",nan,", 1), "inf": good.replace(",0.02,", ",-inf,", 1),
        "huge-field": good.replace(",0.01,", "," + "1" * 200_000 + ",", 1),
        "short-row": "\n".join([head, *rows[:30], "0.3", *rows[31:]]) + "\n",
        "decreasing": "\n".join([head, rows[1], rows[0], *rows[2:]]) + "\n",
        "irregular": "\n".join([head, *rows[:20], *rows[21:]]) + "\n",
        "control": good.replace(",0.01,", ",\x1b[2J\x00,", 1),
        "huge-torque": good.replace(",0.02,", ",1e300,", 1),        # read, then refused before the numerics
        # a joint angle far off in one sample (read; refused before the filter spreads it): 1e300 rad, and a
        # 2.5 rad step in 10 ms (250 rad/s against 10 x max_speed)
        "huge-angle": good.replace(",0.029552,", ",1e300,", 1),
        "angle-jump": good.replace(",0.029552,", ",2.5,", 1),
        "nul-header": "\x00" * 10 + "\n" + "\n".join(rows) + "\n",
    }

#: command -> (its positional arguments, {option: values that are valid and so not part of the corpus}).
#: A valid value runs the command's whole job (an excitation optimisation, a design study: minutes), so
#: each option's rule (shoulder_ctrl/cli.py's _number, the settings' own checks) decides what is listed.
CLI_OPTIONS = {
    "analyze": ((_PROBLEM,), {"--dt": (), "--duration": ()}),
    "plan": ((_PROBLEM,), {"--rate": ()}),
    "tune": ((_PROBLEM,), {"--bandwidth": (), "--settling": (), "--damping": (), "--phase-margin": (),
                           "--rate": (), "--delay": ("0",), "--lag": ("0", "1e-300"), "--velocity-filter": ()}),
    "select-motors": ((_PROBLEM,), {"--dt": (), "--dwell": ("0", "1e-300"), "--ambient": ("-1", "0", "1e-300"),
                                    "--top": ("0",)}),
    "simulate": ((_SCENARIO,), {}),
    "run": ((_PROBLEM,), {}),
    "export": ((_SCENARIO,), {}),
    # workspace_settings: max_tilt in (0, pi), resolution an integer in [2, 100], min_link_angle in [0, pi)
    "workspace": ((_PROBLEM,), {"--max-tilt": ("1e-300",), "--resolution": (), "--min-link-angle": ("0", "1e-300")}),
    # design_settings' overrides: evaluations [1, 1e6], max_seconds (0, 86400] s, population [4, 2000],
    # seed [0, 2**32 - 1] (integers)
    "design": ((_DESIGN,), {"--evaluations": (), "--max-seconds": ("1e-300",), "--population": (), "--seed": ("0",)}),
    # ExcitationSettings: period [0.05, 3600] s, harmonics [2, 30], periods [1, 1000], amplitude (0, pi],
    # joint_range > 0, fractions (0, 1], singularity_margin [0, 1), starts [1, 100], seed [0, 2**32 - 1],
    # check_rate [1, 1e5] Hz
    "excite": ((_PROBLEM,), {"--period": (), "--harmonics": (), "--periods": (), "--amplitude": ("1e-300",),
                             "--joint-range": ("1e300", "1e-300"), "--speed-fraction": ("1e-300",),
                             "--torque-fraction": ("1e-300",), "--singularity-margin": ("0", "1e-300"),
                             "--starts": (), "--seed": ("0",), "--rate": ()}),
    # IdentifySettings (checked before the data is read): cutoff > 0 Hz, min_speed >= 0, singularity_margin
    # [0, 1), max_condition > 1, max_torque_uncertainty > 0
    "identify": ((_PROBLEM, "{tmp}/data.csv"), {"--cutoff": (), "--min-speed": ("0", "1e-300"),
                                                "--singularity-margin": ("0", "1e-300"),
                                                "--max-condition": ("1e300",),
                                                "--max-torque-uncertainty": ("1e300", "1e-300")}),
}

#: command -> text options and their bad values
CLI_TEXT = {
    "plan": {"--method": ("", "x", "plan:")},
    "tune": {"--velocity": ("", "x")},
    "simulate": {"--method": ("", "x")},
    "select-motors": {"--objective": ("", "x"), "--cycle": ("", "plan:", "plan:x", "x"),
                      "--catalog": ("", "/proc/self", "{tmp}")},
    "export": {"--prefix": ("", "1x", "a b", "x" * 300), "--fault": ("", "x")},
    "workspace": {"--torsions": ("", "x", "nan", "1,,2", "4", "0,0,0,0,0,0,0", "1e300", ",".join(["0"] * 100_000),
                                 "0," + "1" * 1_048_576)},
    "excite": {"--criterion": ("", "x", "x" * 1_048_576), "--coordinates": ("", "x")},
    "identify": {"--validate": ("", "x", "{tmp}", "/proc/self", "{tmp}/f")},
}
for _cmd in ("select-motors", "design", "run"):      # a Dask address without a port: refused before any work
    CLI_TEXT.setdefault(_cmd, {})["--scheduler"] = ("", "x", "a b:1:2")

#: command -> options of several values and their bad values (each a tuple of the values)
CLI_TUPLES = {
    "workspace": {"--torsion": (("nan", "0"), ("0", "inf"), ("0.5", "-0.5"), ("-4", "0"), ("0", "1e300"), ("x", "0")),
                  "--axis": (("0", "0", "0"), ("nan", "0", "1"), ("1e300", "0", "0"), ("x", "0", "1"),
                             ("1e-300", "0", "0"))},
}

#: options whose message names the setting rather than the option (test_motors pins that text)
CLI_NAMED_AS = {"--objective": "objective = "}

#: commands with --json
JSON_COMMANDS = ("analyze", "plan", "tune", "simulate", "select-motors", "workspace", "design", "excite", "identify")

#: options without hostile values, and why (test_hostile checks every other option has cases)
CLI_EXEMPT = {
    "--help": "help", "--exact-state": "a flag", "--figures": "a flag", "--no-figures": "a flag",
    "--deploy-build": "a flag", "--no-deploy-build": "a flag", "--verify": "a flag", "--no-verify": "a flag",
    "--lqr": "a flag", "--no-lqr": "a flag", "--codesign": "a flag", "--no-codesign": "a flag",
    "--show-rejected": "a flag", "--with-plant": "a flag", "--check": "a flag", "--refine": "a flag",
    "--no-refine": "a flag", "--main-job": "a flag", "--no-main-job": "a flag",
}


def _case(cmd: str, label: str, options: tuple, option: str) -> CliCase:
    entry = CLI_OPTIONS[cmd][0]
    return CliCase(label, (cmd, *map(str, entry), *options), option, dict(CLI_FILES.get(cmd, {})))


def cli_cases() -> list[CliCase]:
    """Every hostile command line, in a fixed order: numbers, texts, tuples, then --out and --json."""
    cases = []
    for cmd, (_, options) in CLI_OPTIONS.items():
        for opt, valid in options.items():
            for v in CLI_NUMBERS:
                if v not in valid:
                    cases.append(_case(cmd, f"{cmd} {opt}={v!r}", (f"{opt}={v}", "--out", "{out}"), opt))
    for cmd, options in CLI_TEXT.items():
        for opt, values in options.items():
            for v in values:
                cases.append(_case(cmd, f"{cmd} {opt}={v[:20]!r}", (f"{opt}={v}", "--out", "{out}"),
                                   CLI_NAMED_AS.get(opt, opt)))
    for cmd, options in CLI_TUPLES.items():
        for opt, values in options.items():
            for v in values:
                cases.append(_case(cmd, f"{cmd} {opt} {' '.join(v)}", (opt, *v, "--out", "{out}"), opt))
    for label, text in data_variants().items():          # identify's DATA: the message names the file
        cases.append(CliCase(f"identify DATA=<{label}>", ("identify", str(_PROBLEM), "{tmp}/bad.csv", "--out", "{out}"),
                             "bad.csv", {"bad.csv": text}))
    for label, path in (("missing", "{tmp}/nope.csv"), ("a folder", "{tmp}"), ("/proc/self", "/proc/self")):
        cases.append(CliCase(f"identify DATA=<{label}>", ("identify", str(_PROBLEM), path, "--out", "{out}"),
                             path, {}))
    cases.append(CliCase("identify DATA=<a good file and a bad one>",
                         ("identify", str(_PROBLEM), "{tmp}/data.csv", "{tmp}/bad.csv", "--out", "{out}"), "bad.csv",
                         {"data.csv": data_csv(), "bad.csv": data_variants()["nan"]}))
    for cmd in CLI_OPTIONS:
        for what, out in (("a file", "{tmp}/f"), ("a read-only place", "{ro}/x"), ("/proc/x", "/proc/x")):
            cases.append(_case(cmd, f"{cmd} --out=<{what}>", ("--out", out), "--out"))
        if cmd in JSON_COMMANDS:
            cases.append(_case(cmd, f"{cmd} --json=<a folder>", ("--out", "{out}", "--json", "{tmp}"), "--json"))
    return cases
