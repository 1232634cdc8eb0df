"""`jaximpact/_optional.py`: every optional dependency goes through one helper, so a missing one
reads the same everywhere, and the progress bars follow `progress=` and `JAXIMPACT_NO_PROGRESS`."""

import io
import sys

import pytest

from jaximpact import _optional


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_a_missing_dependency_names_what_needs_it_and_the_install(monkeypatch):
    for module, extra in _optional.EXTRAS.items():
        with monkeypatch.context() as m:
            m.setitem(sys.modules, module, None)
            with pytest.raises(ImportError) as e:
                _optional.require(module, "this")
            assert str(e.value) == (
                f"this needs {module}: pip install 'jaximpact[{extra}]' (or pip install {module})"
            )
            assert not _optional.available(module)


def test_a_submodule_imported_before_does_not_hide_a_missing_package(monkeypatch):
    pytest.importorskip("matplotlib.figure")
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ImportError, match=r"plotting needs matplotlib: pip install 'jaximpact\["):
        _optional.require("matplotlib.figure", "plotting")


def test_an_installed_dependency_is_imported():
    import numpy

    pytest.importorskip("pandas")
    assert _optional.require("pandas", "this") is sys.modules["pandas"]
    assert _optional.available("numpy") and numpy is not None


def test_progress_bar_follows_the_argument_the_terminal_and_the_switch(monkeypatch):
    tqdm = pytest.importorskip("tqdm.auto").tqdm
    monkeypatch.delenv("JAXIMPACT_NO_PROGRESS", raising=False)
    monkeypatch.setattr(sys, "stderr", io.StringIO())
    assert _optional.progress_bar(None) is None  # not a terminal
    assert _optional.progress_bar(True) is tqdm
    assert _optional.progress_bar(False) is None
    monkeypatch.setattr(sys, "stderr", _Terminal())
    assert _optional.progress_bar(None) is tqdm
    for value, shown in (("1", False), ("yes", False), ("0", True), ("", True)):
        monkeypatch.setenv("JAXIMPACT_NO_PROGRESS", value)
        assert (_optional.progress_bar(None) is tqdm) == shown, value
    monkeypatch.setenv("JAXIMPACT_NO_PROGRESS", "1")
    assert _optional.progress_bar(True) is tqdm  # an explicit request wins over the switch


def test_progress_without_tqdm(monkeypatch):
    monkeypatch.setitem(sys.modules, "tqdm", None)
    monkeypatch.setitem(sys.modules, "tqdm.auto", None)
    monkeypatch.delenv("JAXIMPACT_NO_PROGRESS", raising=False)
    monkeypatch.setattr(sys, "stderr", _Terminal())
    assert _optional.progress_bar(None) is None  # the default stays quiet without tqdm
    with pytest.raises(ImportError, match=r"the progress bar needs tqdm: pip install 'jaximpact\["):
        _optional.progress_bar(True)


def test_the_fit_and_the_sweep_use_it(monkeypatch):
    """Both progress bars honour the switch (the sweep did not before)."""
    from jaximpact import _fit, _sweep

    pytest.importorskip("tqdm")
    monkeypatch.setattr(sys, "stderr", _Terminal())
    monkeypatch.setenv("JAXIMPACT_NO_PROGRESS", "1")
    assert _sweep._want_progress(None, 10) is None
    assert _fit._Progress(None, 10, "x").bar is None
    monkeypatch.delenv("JAXIMPACT_NO_PROGRESS")
    assert _sweep._want_progress(None, 10) is not None and _sweep._want_progress(None, 1) is None
    bar = _fit._Progress(None, 10, "x")
    assert bar.bar is not None
    bar.close()
