"""`jaximpact/__init__.py`: the public names are imported on first use, so `import jaximpact` and
the command line's start-up import neither JAX's heavy dependencies nor the library's modules, and
every public name still resolves as with eager imports."""

import subprocess
import sys

import pytest

import jaximpact

HEAVY = ("jax", "diffrax", "optax", "optimistix", "equinox", "scipy", "matplotlib")


def _modules_after(statement: str) -> set[str]:
    code = f"import sys\n{statement}\nprint(' '.join(sorted(sys.modules)))"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    return set(out.stdout.split())


def test_import_jaximpact_imports_no_heavy_dependency():
    loaded = _modules_after("import jaximpact")
    assert not loaded & set(HEAVY)
    assert not any(m.startswith("jaximpact._") for m in loaded)


def test_the_command_line_parser_imports_no_heavy_dependency():
    loaded = _modules_after("from jaximpact._cli import build_parser; build_parser()")
    assert not loaded & set(HEAVY)


def test_a_name_imports_only_its_module():
    loaded = _modules_after("import jaximpact; jaximpact.load_dataset")
    assert "jaximpact._data" in loaded and "jaximpact._solve" not in loaded
    assert "diffrax" not in loaded


def test_the_shared_facts_import_no_heavy_dependency():
    """The observable names and the version are read without JAX (the data loader and the
    command line's parser use them)."""
    loaded = _modules_after("import jaximpact; jaximpact.OBSERVABLES; jaximpact.__version__")
    assert not loaded & set(HEAVY) and "numpy" not in loaded


@pytest.mark.parametrize("name", sorted(jaximpact._MODULE_OF))
def test_every_public_name_resolves_to_its_module(name):
    import importlib

    module = importlib.import_module(jaximpact._MODULE_OF[name], "jaximpact")
    assert getattr(jaximpact, name) is getattr(module, name)
    assert name in dir(jaximpact) and name in jaximpact.__all__


def test_the_export_table_lists_each_modules_all():
    """The lazy export table repeats the `__all__` of the modules that have one (it cannot read
    them without importing the modules): the two must not drift apart."""
    import importlib

    for module_name, names in jaximpact._EXPORTS.items():
        module = importlib.import_module(module_name, "jaximpact")
        if hasattr(module, "__all__"):
            assert sorted(module.__all__) == sorted(names), module_name


def test_star_import_and_unknown_names():
    namespace: dict = {}
    exec("from jaximpact import *", namespace)
    assert namespace["solve"] is jaximpact.solve and namespace["Ivanov"] is jaximpact.Ivanov
    with pytest.raises(AttributeError, match="no attribute 'solv'"):
        jaximpact.solv  # noqa: B018


def test_version_is_the_package_metadata(monkeypatch, tmp_path):
    """`__version__` is written once (`pyproject.toml`): read from the installed metadata, or from
    the source tree's `pyproject.toml` where the package is not installed."""
    import importlib.metadata
    import tomllib
    from pathlib import Path

    assert jaximpact.__version__ == importlib.metadata.version("jaximpact")
    pyproject = Path(jaximpact.__file__).resolve().parent.parent / "pyproject.toml"
    written = tomllib.loads(pyproject.read_text("utf-8"))["project"]["version"]

    def not_installed(name):
        raise importlib.metadata.PackageNotFoundError(name)

    monkeypatch.setattr(importlib.metadata, "version", not_installed)
    assert jaximpact._version() == written
    monkeypatch.setattr(jaximpact, "__file__", str(tmp_path / "jaximpact" / "__init__.py"))
    assert jaximpact._version() == "0+unknown"
