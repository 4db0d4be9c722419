"""Fuzz test over every key of every input file kind (issue 19 item 6).

The key list is built from the loaders' own schema definitions (``problem.SCHEMA``,
``timing.options.TIMING_KEYS``, ``motors.study.SELECTION_KEYS``, ``criteria.DEFAULT_CRITERIA``,
``drives.NUMBER_KEYS`` / ``COMMON_KEYS``, ``workspace.settings.WORKSPACE_KEYS``, ``design.settings.DESIGN_KEYS`` /
``CONSTRAINT_KEYS`` and ``design.family.VARIABLES``, ``scenario.SCHEMA``, the catalogue's ``MOTOR_NUMBERS`` /
``GEAR_NUMBERS`` and text keys) plus the keys a shipped file holds in tables without such a
definition (``[path]``), and every column of an ``identify`` data file (``identification.data.REQUIRED`` /
``OPTIONAL``; every value in one cell of each). Each key is set, in a valid base file, to hostile values drawn with a fixed
seed (wrong type, NaN, +-inf, huge, negative, empty string, control characters, a 1 MB string, a
nested table); every value is used for every key kind over the run. Each file is loaded by its
library loader with warnings as errors: it loads, or raises a ShoulderCtrlError whose message is
one printable line of bounded length naming the file. A deterministic sample of the refused files
then goes through the command line in-process (Typer's CliRunner): exit 2, one ``error:`` line on
stderr, no traceback, nothing written outside --out.
"""

from __future__ import annotations

import copy
import math
import random
import tomllib
import warnings
from pathlib import Path

import pytest

import hostile_corpus as hc
from shoulder_ctrl.errors import MAX_MESSAGE_CHARS, ShoulderCtrlError, printable

ROOT = Path(__file__).resolve().parents[1]
SEED = 19

#: label -> hostile value ("nested" is a table inside a table)
VALUES = {
    "string": "x", "bool": True, "list": [1, 2], "table": {"a": 1}, "nested": {"a": {"b": [1, {"c": 2}]}},
    "nan": math.nan, "inf": math.inf, "-inf": -math.inf, "huge": 1e300, "huge_int": 2 ** 63 - 1, "negative": -1,
    "tiny": 1e-300, "zero": 0, "empty": "", "control": "a\x1b[2J\x00\nb\r\u202e", "megabyte": "m" * 1_048_576,
}
#: hostile values each key gets (drawn from VALUES with SEED; over all keys every value is used)
PER_KEY = 3


def _problem_keys() -> dict[str, tuple]:
    from shoulder_ctrl.criteria import DEFAULT_CRITERIA
    from shoulder_ctrl.design.family import VARIABLES
    from shoulder_ctrl.design.settings import CONSTRAINT_KEYS, DESIGN_KEYS
    from shoulder_ctrl.drives import COMMON_KEYS, NUMBER_KEYS
    from shoulder_ctrl.motors.study import SELECTION_KEYS
    from shoulder_ctrl.problem import SCHEMA
    from shoulder_ctrl.timing.options import TIMING_KEYS
    from shoulder_ctrl.workspace.settings import WORKSPACE_KEYS
    shipped = tomllib.loads((ROOT / "problems" / "zhang2015_shoulder.toml").read_text())
    return {**SCHEMA, "timing": TIMING_KEYS, "selection": SELECTION_KEYS, "criteria": tuple(DEFAULT_CRITERIA),
            "drives": (*NUMBER_KEYS, *COMMON_KEYS), "workspace": tuple(WORKSPACE_KEYS), "path": tuple(shipped["path"]),
            "design": tuple(DESIGN_KEYS), "design.variables": tuple(VARIABLES), "design.constraints": tuple(CONSTRAINT_KEYS)}


def _catalog_keys() -> dict[str, tuple]:
    from shoulder_ctrl.motors import catalog as cat
    text = (*cat._REQUIRED_TEXT, *cat._OPTIONAL_TEXT)
    return {"": ("name", "description", "motor", "gearhead"), "motor[0]": (*text, *cat.MOTOR_NUMBERS),
            "gearhead[0]": (*text, *cat.GEAR_NUMBERS, *cat._GEAR_BOOLS)}


def _scenario_keys() -> dict[str, tuple]:
    from shoulder_ctrl.scenario import SCHEMA
    return dict(SCHEMA)


def _data_keys() -> dict[str, tuple]:
    """An ``identify`` data file's columns (identification.data's own REQUIRED and OPTIONAL)."""
    from shoulder_ctrl.identification.data import OPTIONAL, REQUIRED
    return {"": (*REQUIRED, *OPTIONAL)}


def _cell(value) -> str:
    """A hostile value as the text of a CSV cell (lists and tables as Python shows them; csv quotes them)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    return value if isinstance(value, str) else repr(value) if isinstance(value, float) else str(value)


def _write_data(path: Path, column: str, value) -> None:
    """A valid data file (60 rows at 100 Hz, the velocity columns too) with ``column`` of data row 5 set to ``value``."""
    import csv
    from shoulder_ctrl.identification.data import OPTIONAL, REQUIRED
    header = [*REQUIRED, *OPTIONAL]
    rows = [[f"{k / 100:.2f}", f"{0.1 * math.sin(k / 100):.6f}", "0", "0", "0.01", "0.02", "0.03", "0", "0", "0"]
            for k in range(60)]
    rows[4][header.index(column)] = _cell(value)
    with open(path, "w", newline="", encoding="utf-8") as f:
        csv.writer(f).writerows([header, *rows])


def _base(kind: str, table: str) -> tuple[dict, str]:
    """A valid file of ``kind`` holding ``table`` where possible: (data, entry name)."""
    if kind == "catalog":
        from shoulder_ctrl.motors.catalog import DEFAULT_CATALOG
        return tomllib.loads(DEFAULT_CATALOG.read_text()), "catalog.toml"
    if kind == "scenario":
        data = tomllib.loads((ROOT / "sims" / "paper_encoders_4096.toml").read_text())
        data["problem"] = (ROOT / "problems" / "zhang2015_shoulder.toml").as_posix()
        return data, "scenario.toml"
    name = {"mass_model.frame_link": "zhang2015_rigid", "mass_model.connecting_link": "zhang2015_rigid",
            "mass_model.platform": "zhang2015_rigid", "payload": "zhang2015_with_arm",
            "mechanism": "spm_symmetric", "workspace": "spm_symmetric",      # link_angles, a [workspace] table
            "design": "design_shoulder", "design.variables": "design_shoulder",
            "design.constraints": "design_shoulder"}.get(table, "zhang2015_shoulder")
    data = tomllib.loads((ROOT / "problems" / f"{name}.toml").read_text())
    data.setdefault("selection", {"dt": 0.005})
    return data, "problem.toml"


def _set(data: dict, table: str, key: str, value) -> None:
    node = data
    for part in [p for p in table.split(".") if p]:
        name, _, index = part.partition("[")
        node = node.setdefault(name, {})
        if index:
            node = node[int(index.rstrip("]"))]
    node[key] = value


def cases() -> list[tuple[str, str, str, str]]:
    """(kind, table, key, value label) for every key of every file kind, PER_KEY values each."""
    rng = random.Random(SEED)
    labels = list(VALUES)
    out, k = [], 0
    for kind, keys in (("problem", _problem_keys()), ("scenario", _scenario_keys()), ("catalog", _catalog_keys())):
        for table, names in keys.items():
            for key in names:
                # a rotating start covers every value; the rest are drawn
                picks = {labels[k % len(labels)], *rng.sample(labels, PER_KEY - 1)}
                k += 1
                out += [(kind, table, key, label) for label in sorted(picks)]
    for column in _data_keys()[""]:          # a data file is small and quick to read: every value in every column
        out += [("data", "", column, label) for label in sorted(labels)]
    return out


CASES = cases()


def _write(tmp: Path, kind: str, table: str, key: str, label: str) -> Path:
    if kind == "data":
        _write_data(tmp / "data.csv", key, VALUES[label])
        return tmp / "data.csv"
    data, entry = _base(kind, table)
    data = copy.deepcopy(data)
    _set(data, table, key, copy.deepcopy(VALUES[label]))
    path = tmp / entry
    path.write_text(hc.dumps(data))
    return path


def _load(kind: str, path: Path):
    from shoulder_ctrl.identification.data import read_measurements
    from shoulder_ctrl.motors.catalog import load_catalog
    from shoulder_ctrl.problem import load_problem
    from shoulder_ctrl.scenario import load_scenario
    return {"problem": load_problem, "scenario": load_scenario, "catalog": load_catalog,
            "data": read_measurements}[kind](path)


def _check_message(msg: str, path: Path) -> list[str]:
    bad = []
    if msg != printable(msg) or "\n" in msg or "\r" in msg:
        bad.append("not one printable line")
    if len(msg) > MAX_MESSAGE_CHARS:
        bad.append(f"{len(msg)} characters")
    if path.name not in msg:
        bad.append("does not name the file")
    if "Traceback" in msg or "np.float64" in msg:
        bad.append("internals in the message")
    return bad


def test_the_key_list_comes_from_every_schema():
    kinds = {kind for kind, *_ in CASES}
    assert kinds == {"problem", "scenario", "catalog", "data"}
    from shoulder_ctrl.identification.data import OPTIONAL, REQUIRED
    assert {key for kind, _, key, _ in CASES if kind == "data"} == {*REQUIRED, *OPTIONAL}
    tables = {(kind, table) for kind, table, *_ in CASES}
    for table in ("", "mechanism", "mass_model", "mass_model.platform", "payload", "actuators", "motion", "sensors",
                  "criteria", "timing", "selection", "path", "drives", "workspace", "design", "design.variables",
                  "design.constraints"):
        assert ("problem", table) in tables
    for table in ("", "reference", "controller", "control", "sensors", "actuators", "mismatch", "initial",
                  "disturbance", "criteria"):
        assert ("scenario", table) in tables
    assert {t for k, t in tables if k == "catalog"} == {"", "motor[0]", "gearhead[0]"}
    assert {label for *_, label in CASES} == set(VALUES)
    from shoulder_ctrl.design.settings import DESIGN_KEYS
    from shoulder_ctrl.problem import MECHANISM_KEYS
    from shoulder_ctrl.timing.options import TIMING_KEYS
    assert {key for kind, table, key, _ in CASES if table == "timing"} == set(TIMING_KEYS)
    assert {key for kind, table, key, _ in CASES if table == "design"} == set(DESIGN_KEYS)
    assert "link_angles" in MECHANISM_KEYS and ("problem", "mechanism", "link_angles") in {c[:3] for c in CASES}
    assert len(CASES) > 500


def test_every_key_with_hostile_values_loads_or_is_one_clean_line(tmp_path):
    failures, outcomes, refused = [], {"load": 0, "reject": 0}, []
    for i, (kind, table, key, label) in enumerate(CASES):
        folder = tmp_path / str(i)
        folder.mkdir()
        path = _write(folder, kind, table, key, label)
        before = set(folder.rglob("*"))
        name = f"{kind}:{table}.{key}={label}"
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                _load(kind, path)
            outcomes["load"] += 1
        except ShoulderCtrlError as exc:
            outcomes["reject"] += 1
            bad = _check_message(str(exc), path)
            if kind == "data" and f"column {key!r}" not in str(exc) and "not a valid CSV file" not in str(exc):
                bad.append(f"does not name the column {key!r}")
            if bad:
                failures.append(f"{name}: {', '.join(bad)}: {printable(exc, 200)}")
            refused.append((kind, table, key, label))
        except BaseException as exc:       # a traceback in the command line
            failures.append(f"{name}: {type(exc).__name__}: {printable(exc, 200)}")
        if set(folder.rglob("*")) != before:
            failures.append(f"{name}: the loader wrote files")
    print(f"fuzz: {len(CASES)} files, {outcomes['load']} loaded, {outcomes['reject']} refused, "
          f"{len(failures)} failures")
    assert not failures, f"{len(failures)} of {len(CASES)} failed:\n" + "\n".join(failures[:40])
    assert outcomes["reject"] > len(CASES) // 2
    _REFUSED[:] = refused


#: the refused cases of the loader test, for the command-line sample
_REFUSED: list = []


def _cli_sample() -> list:
    refused = _REFUSED or CASES
    rng = random.Random(SEED)
    per_kind = {kind: [c for c in refused if c[0] == kind] for kind in ("problem", "scenario", "catalog", "data")}
    return [c for kind, items in per_kind.items() for c in rng.sample(items, min(6, len(items)))]


def test_refused_files_are_one_line_through_the_command_line(tmp_path):
    """The loader's refusals through ``shoulder-ctrl`` in-process: exit 2, one printable stderr line."""
    from typer.testing import CliRunner
    from shoulder_ctrl.cli import app
    runner = CliRunner()
    problem = ROOT / "problems" / "zhang2015_shoulder.toml"
    failures = []
    for i, case in enumerate(_cli_sample()):
        kind, table, key, label = case
        folder = tmp_path / str(i)
        folder.mkdir()
        path = _write(folder, kind, table, key, label)
        out = folder / "out"
        argv = {"problem": ["analyze", str(path), "--duration", "0.05"],
                "scenario": ["export", str(path)],
                "catalog": ["select-motors", str(problem), "--catalog", str(path), "--cycle", "motion",
                            "--dt", "0.01"],
                "data": ["identify", str(problem), str(path)]}[kind] + ["--out", str(out)]
        before = set(folder.rglob("*"))
        res = runner.invoke(app, argv)
        try:
            loaded = _load(kind, path) is not None
        except ShoulderCtrlError:
            loaded = False
        stderr = res.stderr
        lines = stderr.strip().splitlines()
        stray = [p for p in set(folder.rglob("*")) - before if p != out and out not in p.parents]
        name = f"{kind}:{table}.{key}={label}"
        if loaded:
            continue                       # the sample was drawn before the loader test ran: skip loads
        if res.exit_code != 2 or len(lines) != 1 or not lines[0].startswith("error: ") or "Traceback" in stderr:
            failures.append(f"{name}: exit {res.exit_code}, stderr {printable(stderr, 300)}")
        elif _check_message(lines[0], path) or len(stderr) > MAX_MESSAGE_CHARS + 10:
            failures.append(f"{name}: {_check_message(lines[0], path)}: {printable(stderr, 300)}")
        if stray or out.exists():
            failures.append(f"{name}: wrote {sorted(map(str, stray))[:3]} (out exists: {out.exists()})")
    assert not failures, "\n".join(failures)
