"""The compiled-code cache (shoulder_ctrl.codegen): a corrupt entry is rebuilt, never loaded; an unusable
cache falls back to CasADi's virtual machine with one warning; nothing depends on the working directory."""

import json
import os
import subprocess
import sys
import textwrap
import time
import warnings

import casadi as ca
import numpy as np
import pytest

from shoulder_ctrl import codegen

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
                          timeout=120)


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
@pytest.mark.parametrize("relative", [False, True], ids=["absolute_cache", "relative_cache"])
def test_deleted_working_directory(tmp_path, relative):
    """A process whose working directory is gone: an absolute cache works, a relative one falls back."""
    gone = tmp_path / "gone"
    gone.mkdir()
    cache = "rel_cache" if relative else str(tmp_path / "cache")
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
    if relative:
        assert out["cls"] == "SXFunction" and len(out["warnings"]) == 1
        assert "working directory no longer exists" in out["warnings"][0]
    else:
        assert out["cls"] != "SXFunction" and out["warnings"] == []
        assert list((tmp_path / "cache").glob("cache_probe_*.so"))


@needs_cc
def test_concurrent_writers_of_one_entry(cache, tmp_path):
    script = TINY + textwrap.dedent("""
        import numpy as np
        from shoulder_ctrl import codegen
        fun = codegen.compiled(tiny)
        x = np.array([0.3, -1.2, 0.7])
        assert fun.class_name() != "SXFunction"
        assert np.max(np.abs(np.asarray(fun(x)) - np.asarray(tiny(x)))) < 1e-12
    """)
    env = {**os.environ, "SHOULDER_CTRL_CACHE": str(cache)}
    procs = [subprocess.Popen([sys.executable, "-c", script], cwd=tmp_path, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for _ in range(3)]
    results = [(p.wait(timeout=120), p.stderr.read()) for p in procs]
    for p in procs:
        p.stdout.close()
        p.stderr.close()
    assert all(rc == 0 for rc, _ in results), results
    (lib,) = cache.glob("cache_probe_*.so")
    assert codegen._verified(lib, lib.with_suffix(".json")) and not list(cache.glob(".*"))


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
