"""The command line's store of traced programs (`jaximpact._programs`): a stored program is traced once,
kept on disk, and loaded instead of traced in a later run; without a store it is plain `jax.jit`; a
damaged file costs only the time it was meant to save."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaximpact import _programs
from jaximpact._programs import StoredProgram


@pytest.fixture
def store(tmp_path):
    _programs.set_store(tmp_path)
    yield tmp_path
    _programs.set_store(None)


def _counting(traces):
    def f(x, y, *, scale):
        traces.append(1)  # runs only while tracing
        return {"sum": scale * (x + y), "prod": x * y}

    return f


def test_without_a_store_it_is_jit():
    traces = []
    prog = StoredProgram(_counting(traces), "plain", static_argnames=("scale",))
    out = prog(jnp.arange(3.0), jnp.ones(3), scale=2.0)
    prog(jnp.arange(3.0), jnp.ones(3), scale=2.0)
    np.testing.assert_array_equal(out["sum"], [2.0, 4.0, 6.0])
    assert len(traces) == 1
    assert _programs.store() is None


def test_a_stored_program_is_loaded_instead_of_traced(store):
    traces = []
    x, y = np.arange(4.0), np.full(4, 0.5)
    first = StoredProgram(_counting(traces), "counting", static_argnames=("scale",))
    out1 = first(x, y, scale=3.0)
    files = sorted(p.name for p in store.iterdir())
    assert len(files) == 1 and files[0].startswith("counting-") and len(traces) == 1
    # A new object, as in the next run of the command: loads the file, does not trace.
    again = StoredProgram(_counting(traces), "counting", static_argnames=("scale",))
    out2 = again(x, y, scale=3.0)
    assert len(traces) == 1
    for k in out1:
        np.testing.assert_array_equal(out1[k], out2[k])
    # Other shapes or static arguments are other programs.
    again(x[:2], y[:2], scale=3.0)
    again(x, y, scale=1.0)
    assert len(traces) == 3 and len(list(store.iterdir())) == 3


def test_a_damaged_file_falls_back_to_tracing(store):
    traces = []
    x = np.arange(3.0)
    StoredProgram(_counting(traces), "damaged", static_argnames=("scale",))(x, x, scale=1.0)
    (path,) = store.iterdir()
    path.write_bytes(b"not a program")
    out = StoredProgram(_counting(traces), "damaged", static_argnames=("scale",))(x, x, scale=1.0)
    np.testing.assert_array_equal(out["prod"], x * x)
    assert len(traces) == 2
    # ... and the file is replaced: the next run loads it again.
    out = StoredProgram(_counting(traces), "damaged", static_argnames=("scale",))(x, x, scale=1.0)
    np.testing.assert_array_equal(out["sum"], 2 * x)
    assert len(traces) == 2


def test_a_program_xla_cannot_serialize_runs_compiled_once_and_is_not_stored(store, monkeypatch):
    # Some XLA CPU kernels cannot be serialized (in the fit's program a sort did not: "`LessThan` is
    # not serializable"): the program still runs, traced and compiled once, and nothing is written.
    from jax.experimental import serialize_executable

    def refuse(compiled):
        raise RuntimeError("UNIMPLEMENTED: `LessThan` is not serializable.")

    monkeypatch.setattr(serialize_executable, "serialize", refuse)
    traces = []
    prog = StoredProgram(_counting(traces), "unserializable", static_argnames=("scale",))
    x = np.arange(3.0)
    np.testing.assert_array_equal(prog(x, x, scale=1.0)["prod"], x * x)
    np.testing.assert_array_equal(prog(x, x, scale=1.0)["sum"], 2 * x)
    assert len(traces) == 1
    assert not list(store.iterdir())


def test_a_stored_program_is_an_executable_not_a_trace(store):
    # The file holds the compiled executable: loading it neither traces nor compiles.
    import jax

    x = np.arange(5.0)
    StoredProgram(lambda x: jnp.cumsum(x) * 2.0, "exe")(x)
    (path,) = store.iterdir()
    assert path.suffix == ".xlaexec"
    with jax.log_compiles(True):
        import logging

        records = []
        handler = logging.Handler()
        handler.emit = records.append  # type: ignore[method-assign]
        logging.getLogger("jax").addHandler(handler)
        try:
            out = StoredProgram(lambda x: 1 / 0, "exe")(x)  # would fail if traced
        finally:
            logging.getLogger("jax").removeHandler(handler)
    np.testing.assert_array_equal(out, np.cumsum(x) * 2.0)
    assert not [r for r in records if "Compiling" in r.getMessage()]
