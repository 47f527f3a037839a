"""The on-disk cache of traced programs (inerjax.exported): a program is traced once,
read back in later calls, and traced again when its file is damaged."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from inerjax import exported


def _program(x, y):
    return jnp.sin(x) * y, jnp.sum(x**2)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setattr(exported, "cache_dir", lambda: tmp_path / "exported")
    return tmp_path / "exported"


def test_traced_once_then_read_back(cache, monkeypatch):
    x, y = jnp.linspace(0.0, 1.0, 5), jnp.asarray(2.0)
    want = jax.jit(_program)(x, y)
    got = exported.call("toy", _program, x, y)
    for a, b in zip(got, want):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    (path,) = cache.glob("toy-*.jaxexport")

    # A second call reads the file: tracing again would fail here.
    def no_export(*args, **kwargs):
        raise AssertionError("traced again")

    monkeypatch.setattr(exported.export, "export", no_export)
    again = exported.call("toy", _program, x, y)
    np.testing.assert_array_equal(np.asarray(again[0]), np.asarray(want[0]))
    # Other shapes are another program (another file), not a wrong answer.
    monkeypatch.undo()
    monkeypatch.setattr(exported, "cache_dir", lambda: cache)
    exported.call("toy", _program, jnp.ones(3), y)
    assert len(list(cache.glob("toy-*.jaxexport"))) == 2
    assert path.exists()


def test_damaged_file_is_traced_again(cache):
    x, y = jnp.ones(4), jnp.asarray(3.0)
    exported.call("toy", _program, x, y)
    (path,) = cache.glob("toy-*.jaxexport")
    path.write_bytes(b"not a program")
    got = exported.call("toy", _program, x, y)
    np.testing.assert_allclose(np.asarray(got[0]), 3.0 * np.sin(1.0), rtol=1e-15)
    assert path.read_bytes() != b"not a program"


def test_without_a_cache_dir_it_is_plain_jit(monkeypatch, tmp_path):
    monkeypatch.setattr(exported, "cache_dir", lambda: None)
    got = exported.call("toy", _program, jnp.ones(2), jnp.asarray(1.0))
    np.testing.assert_allclose(np.asarray(got[1]), 2.0)
    assert not any(tmp_path.iterdir())
