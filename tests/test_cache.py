"""The compiled-code cache (shoulder_ctrl.codegen): a corrupt entry is rebuilt, never loaded; an unusable
cache falls back to CasADi's virtual machine with one warning; nothing depends on the working directory;
processes sharing one cache build each entry once."""

import json
import os
import re
import subprocess
import sys
import textwrap
import time
import warnings

import casadi as ca
import numpy as np
import pytest

from shoulder_ctrl import codegen
from shoulder_ctrl.errors import InputError

from conftest import HANG_S, PAPER_PROBLEM

# built identically here and in the subprocesses: same generated code, same cache entry
TINY = textwrap.dedent("""
    import casadi as ca
    x = ca.SX.sym("x", 3)
    tiny = ca.Function("cache_probe", [x], [ca.vertcat(ca.sin(x[0]) * x[1] + ca.exp(x[2]),
                                                       x[0] ** 3 / (1 + x[1] ** 2), ca.atan2(x[2], x[0]))],
                       ["x"], ["y"])
""")
_ns: dict = {}
exec(TINY, _ns)
tiny = _ns["tiny"]

X = np.random.default_rng(3).uniform(-2.0, 2.0, (20, 3))

needs_cc = pytest.mark.skipif(codegen.compiler() is None, reason="no C compiler on this machine")


def max_rel_error(fun, ref=tiny, inputs=X):
    """Largest error of ``fun`` against the uncompiled ``ref`` over ``inputs``, relative to its scale."""
    a = np.hstack([np.asarray(fun(p)) for p in inputs])
    b = np.hstack([np.asarray(ref(p)) for p in inputs])
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.fixture
def cache(tmp_path, monkeypatch):
    """A fresh, empty cache folder; the once-per-process warning flag reset."""
    root = tmp_path / "cache"
    monkeypatch.setenv("SHOULDER_CTRL_CACHE", str(root))
    monkeypatch.delenv("SHOULDER_CTRL_JIT", raising=False)
    monkeypatch.setattr(codegen, "_warned", False)
    return root


def populate(fun=tiny):
    """Write ``fun``'s entry without loading it (a loaded library must not be corrupted in this process)."""
    lib = codegen._cached_library(fun, codegen.compiler())
    return lib, lib.with_suffix(".json")


def run_python(code, cwd, env_extra):
    env = {**os.environ, **env_extra}
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=HANG_S)


def corrupt_zero(lib, record):
    lib.write_bytes(b"")


def corrupt_garbage(lib, record):  # same size: only the hash can tell
    lib.write_bytes(np.random.default_rng(0).bytes(lib.stat().st_size))


def corrupt_folder(lib, record):
    lib.unlink()
    lib.mkdir()
    (lib / "inside").write_text("x")


def corrupt_unreadable(lib, record):
    lib.chmod(0)
    if os.access(lib, os.R_OK):
        lib.chmod(0o644)
        pytest.skip("running as root: chmod 0 leaves the file readable")


def corrupt_record_garbage(lib, record):
    record.write_bytes(b"\xff\xfe{not json")


def corrupt_record_missing(lib, record):  # e.g. an entry written by an older version
    record.unlink()


def corrupt_record_lies(lib, record):
    record.write_text(json.dumps({"size": lib.stat().st_size, "sha256": "0" * 64}))


@needs_cc
@pytest.mark.parametrize("corrupt", [corrupt_zero, corrupt_garbage, corrupt_folder, corrupt_unreadable,
                                     corrupt_record_garbage, corrupt_record_missing, corrupt_record_lies],
                         ids=lambda f: f.__name__.removeprefix("corrupt_"))
def test_corrupt_entry_is_rebuilt(cache, corrupt):
    lib, record = populate()
    good = lib.read_bytes()
    corrupt(lib, record)
    with warnings.catch_warnings():
        warnings.simplefilter("error", codegen.CacheWarning)  # a rebuild is silent
        fun = codegen.compiled(tiny)
    assert fun.class_name() != "SXFunction"
    assert max_rel_error(fun) < 1e-12
    assert lib.is_file() and lib.read_bytes() == good and codegen._verified(lib, record)
    assert not list(cache.glob(".*"))  # no .part or stale folder left behind


@needs_cc
def test_half_truncated_library_is_never_mapped(cache, tmp_path):
    """A truncated library handed to dlopen dies with SIGBUS: check it in a child process."""
    script = TINY + textwrap.dedent("""
        import json, numpy as np
        from shoulder_ctrl import codegen
        fun = codegen.compiled(tiny)
        x = np.array([0.3, -1.2, 0.7])
        print(json.dumps({"cls": fun.class_name(), "y": np.asarray(fun(x)).ravel().tolist()}))
    """)
    env = {"SHOULDER_CTRL_CACHE": str(cache)}
    first = run_python(script, tmp_path, env)
    assert first.returncode == 0, first.stderr
    (lib,) = cache.glob("cache_probe_*.so")
    good = lib.read_bytes()
    with open(lib, "r+b") as fh:
        fh.truncate(len(good) // 2)
    second = run_python(script, tmp_path, env)
    assert second.returncode == 0, (second.returncode, second.stderr)
    out = json.loads(second.stdout)
    expected = np.asarray(tiny(np.array([0.3, -1.2, 0.7]))).ravel()
    assert out["cls"] != "SXFunction"
    assert np.max(np.abs(np.array(out["y"]) - expected)) < 1e-12 * np.max(np.abs(expected))
    assert lib.read_bytes() == good and "CacheWarning" not in second.stderr


@needs_cc
def test_real_model_function_survives_a_garbage_entry(cache, paper_model):
    fun = paper_model.functions["mass_matrix"]
    psi = np.random.default_rng(4).uniform(-0.4, 0.4, (10, 3))
    lib, record = populate(fun)
    corrupt_garbage(lib, record)
    fast = codegen.compiled(fun)
    assert fast.class_name() != "SXFunction" and codegen._verified(lib, record)
    assert max_rel_error(fast, fun, psi) < 1e-12


def assert_one_warning(caught, *words):
    mine = [w for w in caught if issubclass(w.category, codegen.CacheWarning)]
    assert len(mine) == 1, [str(w.message) for w in mine]
    assert all(word in str(mine[0].message) for word in words), str(mine[0].message)


def compile_two():
    """Two different Functions through the cache: both must come back exact, with at most one warning."""
    y = ca.SX.sym("y", 2)
    other = ca.Function("cache_probe_2", [y], [y[0] * ca.cos(y[1])])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        a, b = codegen.compiled(tiny), codegen.compiled(other)
    assert a is tiny and b is other
    assert max_rel_error(a) == 0.0
    return caught


def test_cache_path_that_is_a_file_falls_back_with_one_warning(cache):
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text("not a folder")
    if codegen.compiler() is None:
        pytest.skip("no C compiler: the fallback is for that reason")
    assert_one_warning(compile_two(), "virtual machine", f"{cache} is not a folder")
    assert cache.read_text() == "not a folder"


@needs_cc
def test_read_only_cache_falls_back_with_one_warning(cache):
    cache.mkdir(parents=True)
    cache.chmod(0o555)
    try:
        if os.access(cache, os.W_OK):
            pytest.skip("running as root: a read-only folder stays writable")
        assert_one_warning(compile_two(), "not writable")
        assert not list(cache.iterdir())
    finally:
        cache.chmod(0o755)


@needs_cc
def test_read_only_cache_with_a_good_entry_is_used(cache):
    populate()
    cache.chmod(0o555)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error", codegen.CacheWarning)
            fun = codegen.compiled(tiny)
        assert fun.class_name() != "SXFunction" and max_rel_error(fun) < 1e-12
    finally:
        cache.chmod(0o755)


def test_no_compiler_falls_back_with_one_warning(cache, monkeypatch):
    monkeypatch.setattr(codegen, "compiler", lambda: None)
    assert_one_warning(compile_two(), "no C compiler")
    assert not cache.exists()


def test_failing_compiler_falls_back_with_one_warning(cache, monkeypatch, tmp_path):
    broken = tmp_path / "broken-cc"
    broken.write_text("#!/bin/sh\necho 'broken-cc: internal error' >&2\nexit 1\n")
    broken.chmod(0o755)
    monkeypatch.setenv("CC", str(broken))
    assert_one_warning(compile_two(), "broken-cc: internal error")
    assert not list(cache.glob("*.so")) and not list(cache.glob(".*"))


def test_jit_disabled_is_silent(cache, monkeypatch):
    monkeypatch.setenv("SHOULDER_CTRL_JIT", "0")
    caught = compile_two()
    assert not [w for w in caught if issubclass(w.category, codegen.CacheWarning)]


@needs_cc
def test_deleted_working_directory(tmp_path):
    """A process whose working directory is gone: an absolute cache works."""
    gone = tmp_path / "gone"
    gone.mkdir()
    cache = str(tmp_path / "cache")
    script = f"import os\nos.rmdir({str(gone)!r})\n" + TINY + textwrap.dedent("""
        import json, warnings, numpy as np
        from shoulder_ctrl import codegen
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            fun = codegen.compiled(tiny)
        x = np.array([0.3, -1.2, 0.7])
        print(json.dumps({"cls": fun.class_name(), "warnings": [str(w.message) for w in caught],
                          "err": float(np.max(np.abs(np.asarray(fun(x)) - np.asarray(tiny(x)))))}))
    """)
    proc = run_python(script, gone, {"SHOULDER_CTRL_CACHE": cache})
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["err"] == 0.0 or out["err"] < 1e-12
    assert out["cls"] != "SXFunction" and out["warnings"] == []
    assert list((tmp_path / "cache").glob("cache_probe_*.so"))


@pytest.mark.parametrize("raw", ["rel_cache", "./c", "~nosuchuser_shoulder/c", " "])
def test_relative_cache_path_is_refused_naming_the_variable(raw, tmp_path, monkeypatch):
    """A relative SHOULDER_CTRL_CACHE would put a cache into every working directory: refused."""
    monkeypatch.setenv("SHOULDER_CTRL_CACHE", raw)
    monkeypatch.delenv("SHOULDER_CTRL_JIT", raising=False)
    monkeypatch.chdir(tmp_path)
    rule = r"must be an absolute folder path \(a leading ~ is expanded\)"
    with pytest.raises(InputError, match=rf"^SHOULDER_CTRL_CACHE = {re.escape(repr(raw))}: {rule}"):
        codegen.compiled(tiny)
    assert not list(tmp_path.iterdir())


@needs_cc
def test_tilde_in_the_cache_path_is_the_home_folder(tmp_path, monkeypatch):
    home, work = tmp_path / "home", tmp_path / "work"
    home.mkdir()
    work.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setenv("SHOULDER_CTRL_CACHE", "~/shc_cache")
    monkeypatch.delenv("SHOULDER_CTRL_JIT", raising=False)
    monkeypatch.chdir(work)
    assert codegen.cache_dir() == home / "shc_cache"
    fun = codegen.compiled(tiny)
    assert fun.class_name() != "SXFunction" and max_rel_error(fun) < 1e-12
    assert list((home / "shc_cache").glob("cache_probe_*.so")) and not list(work.iterdir())


def test_relative_cache_path_is_one_line_exit_2_on_the_command_line(tmp_path):
    env = {**os.environ, "SHOULDER_CTRL_CACHE": "rel_cache"}
    env.pop("SHOULDER_CTRL_JIT", None)
    res = subprocess.run([sys.executable, "-m", "shoulder_ctrl.cli", "analyze", str(PAPER_PROBLEM), "--out",
                          str(tmp_path / "out")], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=HANG_S)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2 and len(lines) == 1, res.stderr[-2000:]
    assert "SHOULDER_CTRL_CACHE = 'rel_cache': must be an absolute folder path" in lines[0]
    assert not (tmp_path / "rel_cache").exists() and not (tmp_path / "out").exists()


#: a child building ``tiny`` (shared by every child) and a Function of its own into one cache: it
#: builds both Functions, says "ready", waits for "go" on stdin, compiles, and prints what it did
RACER = TINY + textwrap.dedent("""
    import json, sys
    import numpy as np
    from shoulder_ctrl import codegen
    tag = sys.argv[1]
    y = ca.SX.sym("y", 2)
    own = ca.Function("cache_probe_own_" + tag, [y], [y[0] * ca.cos(y[1]) + len(tag)])
    print("ready", flush=True)
    assert sys.stdin.readline() == "go\\n"
    a, b = codegen.compiled_many([tiny, own])
    x = np.array([0.3, -1.2, 0.7])
    print(json.dumps({"cls": [a.class_name(), b.class_name()], "compiled": sorted(codegen.compile_seconds),
                      "err": [float(np.max(np.abs(np.asarray(a(x)) - np.asarray(tiny(x))))),
                              abs(float(b([0.4, 0.9])) - float(own([0.4, 0.9])))]}))
""")


@needs_cc
def test_processes_sharing_a_fresh_cache_build_each_entry_once(cache, tmp_path):
    """Two processes released together (both ready, then "go") into one empty cache, each wanting
    ``tiny`` and a Function of its own: the shared entry is compiled by exactly one of them (the
    other waits on its lock, then loads it), every library is exact and verified, nothing is left."""
    env = {**os.environ, "SHOULDER_CTRL_CACHE": str(cache)}
    procs = [subprocess.Popen([sys.executable, "-c", RACER, tag], cwd=tmp_path, env=env, stdin=subprocess.PIPE,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for tag in ("a", "b")]
    try:
        for p in procs:
            assert p.stdout.readline() == "ready\n", p.communicate(timeout=HANG_S)[1][-2000:]
        for p in procs:
            p.stdin.write("go\n")
            p.stdin.flush()
        results = [p.communicate(timeout=HANG_S) for p in procs]
    finally:
        for p in procs:
            p.kill()
            p.wait()
    assert all(p.returncode == 0 for p in procs), [err[-2000:] for _, err in results]
    outs = [json.loads(out) for out, _ in results]
    for tag, out in zip("ab", outs):
        assert "SXFunction" not in out["cls"], out
        assert out["err"][0] < 1e-12 and out["err"][1] < 1e-12, out       # outputs of order 1 there
        assert f"cache_probe_own_{tag}" in out["compiled"]
    assert sum("cache_probe" in out["compiled"] for out in outs) == 1, outs
    libs = sorted(cache.glob("*.so"))
    assert [p.name.rsplit("_", 1)[0] for p in libs] == ["cache_probe", "cache_probe_own_a", "cache_probe_own_b"]
    assert all(codegen._verified(p, p.with_suffix(".json")) for p in libs)
    assert not list(cache.glob(".*")) and not list(cache.glob("*.lock"))


def test_a_waiter_takes_the_lock_its_holder_removed(cache, monkeypatch):
    """The lock file is removed after each build; a process that waited on the removed file's lock
    must hold the new file's (or two would build beside each other)."""
    import fcntl
    import threading
    lib = cache / "cache_probe_0123456789abcdef0123.so"
    holder = codegen._build_lock(lib)
    holder.__enter__()
    lock = lib.with_suffix(".lock")
    blocked = threading.Event()
    inside = threading.Event()
    real_flock = fcntl.flock

    def flock(fd, op):                       # the waiter's blocking call, seen before it blocks
        if threading.current_thread() is not threading.main_thread():
            blocked.set()
        return real_flock(fd, op)

    def waiter():
        with codegen._build_lock(lib):
            inside.set()
            release.wait(HANG_S)
    release = threading.Event()
    monkeypatch.setattr(codegen.fcntl, "flock", flock)
    t = threading.Thread(target=waiter)
    t.start()
    try:
        assert blocked.wait(HANG_S) and not inside.is_set()   # it opened the holder's file and locks it
        holder.__exit__(None, None, None)    # removes its file, then unlocks it: the waiter must retry
        assert inside.wait(HANG_S) and lock.exists()
        probe = os.open(lock, os.O_RDWR)     # the waiter holds the new file's lock, exclusively
        with pytest.raises(BlockingIOError):
            real_flock(probe, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.close(probe)
    finally:
        release.set()
        t.join(HANG_S)
    assert not t.is_alive() and not lock.exists()


@needs_cc
def test_one_code_compiles_to_the_same_bytes(cache, tmp_path, monkeypatch):
    """What lets a concurrent writer replace an entry under a reader: it replaces it by itself."""
    first = populate()[0].read_bytes()
    monkeypatch.setenv("SHOULDER_CTRL_CACHE", str(tmp_path / "other"))
    assert populate()[0].read_bytes() == first


@needs_cc
def test_leftover_part_files_of_killed_runs_are_removed(cache):
    cache.mkdir(parents=True)
    old = cache / ".cache_probe_x.so.abc123.part"
    new = cache / ".cache_probe_y.so.def456.part"  # possibly a concurrent writer: kept
    for part in (old, new):
        part.write_bytes(b"partial")
    os.utime(old, (time.time() - 2 * codegen.STALE_PART_SECONDS,) * 2)
    codegen.compiled(tiny)
    assert not old.exists() and new.exists()


@needs_cc
def test_write_failure_while_publishing_falls_back_with_one_warning(cache, monkeypatch):
    """Disk full or a read-only mount show up only when writing (``os.access`` cannot tell)."""
    import errno

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(codegen.tempfile, "mkstemp", full)
    assert_one_warning(compile_two(), "No space left on device")
    assert not list(cache.iterdir())
