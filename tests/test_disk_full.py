"""A full disk in the middle of a command's output (issue 19 item 6).

Fault injection: the n-th file a command writes through :mod:`shoulder_ctrl.report.writers` gets a
few bytes and then ``OSError(ENOSPC)``, as a full disk gives it. Each command must then print exactly
one line (``error: cannot complete the run: FILE: No space left on device``), exit 1, leave its
``--out`` folder as it was before the command (an earlier output intact, nothing added), and leave no
``.part`` or staging files behind. n is the first file and the last one the command writes there, so both
an empty batch and a nearly complete one are unwound.
"""

from __future__ import annotations

import errno
from pathlib import Path

import pytest

from shoulder_ctrl import cli, interrupts
from shoulder_ctrl.report import writers

ROOT = Path(__file__).resolve().parents[1]
PROBLEM = ROOT / "problems" / "zhang2015_shoulder.toml"
SCENARIO = ROOT / "sims" / "paper_pd_feedforward.toml"


def _tree(folder: Path) -> dict:
    """Every file under ``folder`` (hidden ones too) -> its bytes."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _full_disk_at(monkeypatch, n: int) -> list:
    """Make the n-th write (1-based) fail with ENOSPC after writing a few bytes; returns the written names."""
    original = writers._atomic_write
    seen: list = []

    def atomic_write(path, write):
        seen.append(Path(path).name)
        if len(seen) != n:
            return original(path, write)

        def half(tmp):
            Path(tmp).write_bytes(b"half a file")
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        return original(path, half)

    monkeypatch.setattr(writers, "_atomic_write", atomic_write)
    return seen


COMMANDS = {
    "analyze": ["analyze", str(PROBLEM), "--duration", "0.5"],
    "plan": ["plan", str(PROBLEM)],
    "export": ["export", str(SCENARIO)],
}


def test_a_full_disk_in_the_main_job_keeps_the_earlier_report(tmp_path, monkeypatch, capsys, fast_run_problem):
    """The main job's report folder (staged, swapped in whole at the end): its last file fails."""
    out = tmp_path / "report"
    args = ["run", str(fast_run_problem), "--no-figures", "--out", str(out)]
    with monkeypatch.context() as m:
        written = _full_disk_at(m, 0)
        assert cli.main(args) in (0, 1)
    before = _tree(out)
    capsys.readouterr()
    interrupts.reset()
    seen = _full_disk_at(monkeypatch, len(written))
    assert cli.main(args) == 1
    err = capsys.readouterr().err
    assert len(seen) == len(written)
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("[")]   # progress: "[k/5] stage: ..."
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("error: cannot complete the run: ") and lines[0].endswith(
        f"{seen[-1]}: No space left on device"), err
    assert err.strip().splitlines()[-1] == lines[0]
    assert _tree(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["report"]


@pytest.mark.parametrize("which", ["first", "last"])
@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_a_full_disk_is_one_line_and_leaves_out_as_it_was(command, which, tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    # an earlier output of the same command: what must survive (its writes counted, none failing)
    with monkeypatch.context() as m:
        written = _full_disk_at(m, 0)
        assert cli.main([*COMMANDS[command], "--out", str(out)]) in (0, 1)
    before = _tree(out)
    assert written and len(before) >= len(written)
    n = 1 if which == "first" else len(written)
    capsys.readouterr()
    interrupts.reset()

    seen = _full_disk_at(monkeypatch, n)
    code = cli.main([*COMMANDS[command], "--out", str(out)])
    err = capsys.readouterr().err
    assert len(seen) == n                     # the command stopped at the failing file
    assert code == 1
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith("error: cannot complete the run: ") and lines[0].endswith(
        f"{seen[-1]}: No space left on device"), lines[0]
    assert _tree(out) == before               # nothing replaced, nothing added, no .part file
    leftovers = [p.name for p in tmp_path.iterdir() if p.name != "out"]
    assert not leftovers, leftovers           # no staging folder beside --out
