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
        The arguments after ``shoulder-ctrl``; ``{out}`` and ``{tmp}`` stand for a fresh output
        folder and the case's scratch folder, ``{ro}`` for a folder this user cannot write to.
    option : str
        The option the one stderr line must name.
    """

    label: str
    argv: tuple
    option: str

    def args(self, tmp: Path, ro: Path) -> list[str]:
        """``argv`` with the placeholders filled in for the scratch folder ``tmp`` and read-only ``ro``."""
        return [a.replace("{out}", str(tmp / "out")).replace("{tmp}", str(tmp)).replace("{ro}", str(ro))
                for a in self.argv]


#: the values every numeric option is set to
CLI_NUMBERS = ("nan", "inf", "-1", "0", "1e300", "1e-300", "", "x")

_SCENARIO = ROOT / "sims" / "paper_pd_feedforward.toml"

#: command -> (its file argument, {option: values that are valid and so not part of the corpus})
CLI_OPTIONS = {
    "analyze": (_PROBLEM, {"--dt": (), "--duration": ()}),
    "plan": (_PROBLEM, {"--rate": ()}),
    "tune": (_PROBLEM, {"--bandwidth": (), "--settling": (), "--damping": (), "--phase-margin": (),
                        "--rate": (), "--delay": ("0",), "--lag": ("0", "1e-300"), "--velocity-filter": ()}),
    "select-motors": (_PROBLEM, {"--dt": (), "--dwell": ("0", "1e-300"), "--ambient": ("-1", "0", "1e-300"),
                                 "--top": ("0",)}),
    "simulate": (_SCENARIO, {}),
    "run": (_PROBLEM, {}),
    "export": (_SCENARIO, {}),
}

#: command -> text options and their bad values
CLI_TEXT = {
    "plan": {"--method": ("", "x", "plan:")},
    "tune": {"--velocity": ("", "x")},
    "simulate": {"--method": ("", "x")},
    "select-motors": {"--objective": ("", "x"), "--cycle": ("", "plan:", "plan:x", "x"),
                      "--catalog": ("", "/proc/self", "{tmp}")},
    "export": {"--prefix": ("", "1x", "a b", "x" * 300), "--fault": ("", "x")},
}

#: options whose message names the setting rather than the option (test_motors pins that text)
CLI_NAMED_AS = {"--objective": "objective = "}

#: commands with --json
JSON_COMMANDS = ("analyze", "plan", "tune", "simulate", "select-motors")


def cli_cases() -> list[CliCase]:
    """Every hostile command line, in a fixed order: numbers, texts, then --out and --json."""
    cases = []
    for cmd, (entry, options) in CLI_OPTIONS.items():
        for opt, valid in options.items():
            for v in CLI_NUMBERS:
                if v not in valid:
                    cases.append(CliCase(f"{cmd} {opt}={v!r}", (cmd, str(entry), f"{opt}={v}", "--out", "{out}"), opt))
    for cmd, options in CLI_TEXT.items():
        entry = CLI_OPTIONS[cmd][0]
        for opt, values in options.items():
            for v in values:
                cases.append(CliCase(f"{cmd} {opt}={v[:20]!r}", (cmd, str(entry), f"{opt}={v}", "--out", "{out}"),
                                     CLI_NAMED_AS.get(opt, opt)))
    for cmd, (entry, _) in CLI_OPTIONS.items():
        for what, out in (("a file", "{tmp}/f"), ("a read-only place", "{ro}/x"), ("/proc/x", "/proc/x")):
            cases.append(CliCase(f"{cmd} --out=<{what}>", (cmd, str(entry), "--out", out), "--out"))
        if cmd in JSON_COMMANDS:
            cases.append(CliCase(f"{cmd} --json=<a folder>", (cmd, str(entry), "--out", "{out}", "--json", "{tmp}"),
                                 "--json"))
    return cases
