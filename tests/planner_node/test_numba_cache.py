"""numba_cache.drop_if_stale: a compiled module's cache goes when a module it calls into changes."""

from __future__ import annotations

from pathlib import Path

from planner_node import numba_cache


def _layout(tmp_path):
    module = tmp_path / "walker.py"
    module.write_text("# compiled code calling into dep.py\n")
    dep = tmp_path / "dep.py"
    dep.write_text("X = 1\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    return module, dep, cache


def _cache_files(cache, stem="walker"):
    (cache / f"{stem}.walk-12.py311.nbi").write_text("index")
    (cache / f"{stem}.walk-12.py311.1.nbc").write_text("code")


def test_the_cache_is_dropped_when_a_dependency_changes_and_kept_while_it_does_not(tmp_path):
    module, dep, cache = _layout(tmp_path)
    _cache_files(cache)
    _cache_files(cache, stem="other")                      # another module's cache is left alone
    (cache / "walker.cpython-311.pyc").write_text("bytecode")
    assert numba_cache.drop_if_stale(module, [dep])        # no stamp yet: origin unknown, dropped
    assert sorted(p.name for p in cache.iterdir()) == [
        "other.walk-12.py311.1.nbc", "other.walk-12.py311.nbi", "walker.cpython-311.pyc",
        "walker.depends.sha256"]
    _cache_files(cache)                                    # numba compiles and caches again
    assert not numba_cache.drop_if_stale(module, [dep])    # same dependency: kept
    assert (cache / "walker.walk-12.py311.nbi").exists()
    dep.write_text("X = 2\n")                              # the callee changes
    assert numba_cache.drop_if_stale(module, [dep])
    assert not (cache / "walker.walk-12.py311.nbi").exists()
    assert not (cache / "walker.walk-12.py311.1.nbc").exists()
    assert not numba_cache.drop_if_stale(module, [dep])


def test_the_digest_covers_every_dependency_in_order(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("ab")
    b.write_text("c")
    d = numba_cache.dependency_digest([a, b])
    assert d != numba_cache.dependency_digest([b, a])
    b.write_text("")
    a.write_text("abc")                                    # same concatenation, other split
    assert d != numba_cache.dependency_digest([a, b])


def test_the_walk_kernel_module_stamps_its_dependency_on_kernels():
    from planner_node import kernels, walk_kernel

    stamp = Path(walk_kernel.__file__).parent / "__pycache__" / "walk_kernel.depends.sha256"
    assert stamp.read_text().strip() == numba_cache.dependency_digest([kernels.__file__])
