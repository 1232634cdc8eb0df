"""Optional dependencies: every one is imported through `require` (or probed with `available`), so
that a missing one reads the same way everywhere: what needs it, and the `pip install` that adds
it. The progress bars' choice (tqdm, the `progress=` argument, the `JAXIMPACT_NO_PROGRESS` switch)
is made here too. Imports neither JAX nor any optional dependency until asked.
"""

import importlib
import importlib.util
import os
import sys

#: The optional dependencies, each with the `jaximpact[extra]` that installs it.
EXTRAS: dict[str, str] = {
    "matplotlib": "plot",
    "pandas": "tables",
    "pyarrow": "tables",
    "tqdm": "progress",
}


def missing_message(module: str, purpose: str) -> str:
    """`"{purpose} needs {module}: pip install 'jaximpact[{extra}]' (or pip install {module})"`."""
    top = module.partition(".")[0]
    return f"{purpose} needs {top}: pip install 'jaximpact[{EXTRAS[top]}]' (or pip install {top})"


def require(module: str, purpose: str):
    """Import the optional dependency `module` (a key of `EXTRAS`, or one of its submodules) for
    `purpose` (e.g. `"writing Parquet"`); raises `ImportError` with [`missing_message`][] when it is
    not installed. An `ImportError` from inside an installed package (another missing module) is
    left as it is: it is no missing optional dependency."""
    top = module.partition(".")[0]
    try:
        importlib.import_module(top)  # first: a submodule imported before would hide its absence
        return importlib.import_module(module)
    except ImportError as e:
        if e.name is not None and e.name.partition(".")[0] != top:
            raise
        raise ImportError(missing_message(module, purpose)) from None


def available(module: str) -> bool:
    """Whether `module` can be imported, without importing it (checks before any work)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def _switched_off(variable: str) -> bool:
    return os.environ.get(variable, "").strip() not in ("", "0")


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError):
        return False


def progress_bar(progress: bool | None):
    """The progress bar class (`tqdm.auto.tqdm`) to use, or None for no bar.

    `progress=True` asks for one (`ImportError` without tqdm); `False` for none; `None` (the
    default) shows one where stderr is a terminal, tqdm is installed and the environment variable
    `JAXIMPACT_NO_PROGRESS` is unset, empty or `0`. The decision comes before the import:
    `tqdm.auto` warns in a Jupyter kernel without widgets."""
    if progress is False:
        return None
    if progress is None:
        if _switched_off("JAXIMPACT_NO_PROGRESS") or not _isatty(sys.stderr):
            return None
        if not available("tqdm"):
            return None
    return require("tqdm.auto", "the progress bar").tqdm
