"""The on-disk cache of traced programs (inerjax.gait): a program is traced once,
read back in later calls, and traced again when its file is damaged."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from inerjax.gait import _exported as exported


def _program(x, y):
    return jnp.sin(x) * y, jnp.sum(x**2)


def _run(x, y):
    return exported.load_or_export("toy", _program, x, y).call(x, y)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setattr(exported, "cache_dir", lambda: tmp_path / "exported")
    return tmp_path / "exported"


def test_traced_once_then_read_back(cache, monkeypatch):
    x, y = jnp.linspace(0.0, 1.0, 5), jnp.asarray(2.0)
    want = jax.jit(_program)(x, y)
    got = _run(x, y)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    (path,) = cache.glob("toy-*.jaxexport")
    assert exported.is_cached("toy", x, y)

    # A second call reads the file: tracing again would fail here.
    def no_export(*args, **kwargs):
        raise AssertionError("traced again")

    monkeypatch.setattr(exported.export, "export", no_export)
    again = _run(x, y)
    np.testing.assert_array_equal(np.asarray(again[0]), np.asarray(want[0]))
    # Other shapes are another program (another file), not a wrong answer.
    monkeypatch.undo()
    monkeypatch.setattr(exported, "cache_dir", lambda: cache)
    assert not exported.is_cached("toy", jnp.ones(3), y)
    _run(jnp.ones(3), y)
    assert len(list(cache.glob("toy-*.jaxexport"))) == 2
    assert path.exists()


def test_damaged_file_is_traced_again(cache):
    x, y = jnp.ones(4), jnp.asarray(3.0)
    _run(x, y)
    (path,) = cache.glob("toy-*.jaxexport")
    path.write_bytes(b"not a program")
    got = _run(x, y)
    np.testing.assert_allclose(np.asarray(got[0]), 3.0 * np.sin(1.0), rtol=1e-15)
    assert path.read_bytes() != b"not a program"


def test_without_a_cache_dir_nothing_is_written(monkeypatch, tmp_path):
    # The engine then compiles with plain jit; the cache refuses rather than guess a place.
    monkeypatch.setattr(exported, "cache_dir", lambda: None)
    assert not exported.is_cached("toy", jnp.ones(2), jnp.asarray(1.0))
    with pytest.raises(ValueError, match="no compilation cache"):
        exported.load_or_export("toy", _program, jnp.ones(2), jnp.asarray(1.0))
    assert not any(tmp_path.iterdir())


def _tree_program(x, y):
    return {"a": (jnp.sin(x) * y, jnp.cos(x)), "b": jnp.sum(x**2)}


def test_a_program_keeps_its_traced_form_and_returns_its_pytree(cache, monkeypatch):
    # exported.program (the norm's and the rollouts' programs): the result's structure
    # given, the same values as jax.jit of the function to the bit; a new process (its
    # calls forgotten) reads the traced form back instead of tracing again.
    x, y = jnp.linspace(0.0, 1.0, 5), jnp.asarray(2.0)
    tree = jax.tree.structure(_tree_program(x, y))
    want = jax.jit(_tree_program)(x, y)
    got = exported.program("tree", _tree_program, tree, x, y)(x, y)
    assert jax.tree.structure(got) == tree
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert exported.is_cached("tree", x, y)

    def no_export(*args, **kwargs):
        raise AssertionError("traced again")

    monkeypatch.setattr(exported, "_CALLS", {})  # as a new process
    monkeypatch.setattr(exported.export, "export", no_export)
    again = exported.program("tree", _tree_program, tree, x, y)(x + 1.0, y)
    np.testing.assert_allclose(np.asarray(again["b"]), float(jnp.sum((x + 1.0) ** 2)), rtol=1e-14)


def test_a_program_is_built_once_whichever_threads_ask(cache, monkeypatch):
    # exported.program builds (traces and compiles) a program on its first use, under a
    # lock of its own: callers on other threads meanwhile wait for that build (what
    # gait.prepare relies on: the norm's program built on a thread of its own while
    # the first call waits for it), and every caller gets the same compiled program.
    import threading

    traced, inside, release = [], threading.Event(), threading.Event()

    def slow(x, y):
        traced.append(1)
        inside.set()
        assert release.wait(10)  # the first build holds its lock here
        return {"s": jnp.sin(x) * y}

    x, y = jnp.linspace(0.0, 1.0, 5), jnp.asarray(2.0)
    tree = jax.tree.structure({"s": 0})
    specs = [jax.ShapeDtypeStruct(a.shape, a.dtype) for a in (x, y)]
    monkeypatch.setattr(exported, "_CALLS", {})
    calls = []
    first = threading.Thread(
        target=lambda: calls.append(exported.program("slow", slow, tree, *specs))
    )
    first.start()
    assert inside.wait(10)
    second = threading.Thread(
        target=lambda: calls.append(exported.program("slow", slow, tree, x, y))
    )
    second.start()
    second.join(0.2)
    assert second.is_alive()  # waiting for the first build, not building a second
    release.set()
    first.join(10)
    second.join(10)
    assert len(traced) == 1 and len(calls) == 2
    for call in calls:
        np.testing.assert_array_equal(np.asarray(call(x, y)["s"]), np.asarray(jnp.sin(x) * y))
