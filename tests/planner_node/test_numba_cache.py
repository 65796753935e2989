"""numba_cache: a compiled module's cache goes when a module it calls into changes; ``f64``, the
kernels' one array type."""

from __future__ import annotations

from pathlib import Path

import numpy as np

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


def test_the_compiled_modules_stamp_the_modules_they_call_into():
    from planner_node.coordination import conflict_kernels
    from planner_node.intake import paths
    from planner_node.safety import follow_kernels, walk_kernel

    for module, depends_on in ((walk_kernel, [follow_kernels, conflict_kernels, paths]),
                               (follow_kernels, [paths, conflict_kernels])):
        name = Path(module.__file__).stem
        stamp = Path(module.__file__).parent / "__pycache__" / f"{name}.depends.sha256"
        assert stamp.read_text().strip() == numba_cache.dependency_digest([m.__file__ for m in depends_on])



def test_f64_gives_writable_contiguous_float64_without_copying_one():
    a = np.zeros((3, 4))
    assert numba_cache.f64(a) is a
    ro = np.broadcast_to(np.arange(3), (2, 3))
    out = numba_cache.f64(ro[:, ::2])
    assert out.dtype == np.float64 and out.flags.c_contiguous and out.flags.writeable
