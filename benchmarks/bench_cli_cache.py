"""Benchmark of the command line's persistent compilation cache: `jaximpact paper`, `jaximpact fit`
and a small `jaximpact sweep` (72 rows, all four rules), each run as the real command (a subprocess
of the installed entry point) with a fresh, empty cache directory: the first run compiles and fills
the cache, the second reads it, and a third run with `--no-cache` is the control (it compiles
everything again). Wall time of the whole process, as a user sees it (Python start, `import
jaximpact`, tracing, compiling or loading, the work), and its CPU time. `import jaximpact` is timed
on its own in a fresh process as well.

    python benchmarks/bench_cli_cache.py      # writes results/<platform>/cli_cache.json

`run(mode, info, shared)` returns the numbers as a dict (used by `benchmarks/run.py`; skipped in
smoke mode: every run is a fresh process that compiles for seconds).
"""

import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

# `{tmp}`: the run's temporary directory.
COMMANDS = {
    "paper": ["paper"],
    "fit": ["fit"],
    "sweep": "sweep --angles 0:80:10 --mu 0,0.2 --rule all --out {tmp}/s.csv".split(),
}


def _entry_point() -> list[str]:
    """The installed `jaximpact` script next to this Python, else `python -m jaximpact._cli`."""
    script = Path(sys.executable).with_name("jaximpact")
    return [str(script)] if script.exists() else [sys.executable, "-m", "jaximpact._cli"]


def _env(cache_dir: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("JAXIMPACT_NO_CACHE",)}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)  # the user's own JAX cache would take precedence
    env["JAXIMPACT_CACHE_DIR"] = str(cache_dir)
    return env


def _timed(argv: list[str], env: dict) -> dict:
    """Wall time, and the child's CPU time (user + system; less sensitive to other processes on a
    shared machine than the wall time)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv)} exited {proc.returncode}: {proc.stderr[-1000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_s": wall, "cpu_s": cpu}


def _cache_stats(path: Path) -> dict:
    files = [p for p in path.rglob("*") if p.is_file()] if path.exists() else []
    return {"entries": len(files), "bytes": sum(p.stat().st_size for p in files)}


def _import_time(env: dict, repeats: int = 3) -> dict:
    """`import jaximpact` and `import jax` in fresh processes: the best of `repeats`, wall and CPU."""
    out = {}
    for module in ("jaximpact", "jax"):
        runs = [_timed([sys.executable, "-c", f"import {module}"], env) for _ in range(repeats)]
        out[module] = {k: min(r[k] for r in runs) for k in ("wall_s", "cpu_s")}
    return out


def measure() -> dict:
    load_start = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    entry = _entry_point()
    commands = {}
    for name, argv in COMMANDS.items():
        tmp = Path(tempfile.mkdtemp(prefix=f"jaximpact-cache-{name}-"))
        try:
            cache = tmp / "jax"
            env = _env(cache)
            argv = [a.replace("{tmp}", str(tmp)) for a in argv]
            first = _timed(entry + argv, env)
            stats = _cache_stats(cache)
            second = _timed(entry + argv, env)
            control = _timed(entry + ["--no-cache"] + argv, _env(tmp / "unused"))
            if _cache_stats(tmp / "unused")["entries"]:
                raise RuntimeError("--no-cache wrote cache entries")
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        commands[name] = {
            "argv": ["jaximpact", *COMMANDS[name]],
            "first_s": first["wall_s"],
            "second_s": second["wall_s"],
            "no_cache_s": control["wall_s"],
            "speedup": first["wall_s"] / second["wall_s"],
            "first_cpu_s": first["cpu_s"],
            "second_cpu_s": second["cpu_s"],
            "no_cache_cpu_s": control["cpu_s"],
            "cache_entries": stats["entries"],
            "cache_bytes": stats["bytes"],
        }
    with tempfile.TemporaryDirectory() as tmp:
        imports = _import_time(_env(Path(tmp)))
    return {
        "name": "cli_cache",
        "entry_point": " ".join(Path(a).name if i == 0 else a for i, a in enumerate(entry)),
        "commands": commands,
        "imports": imports,
        "loadavg_start": load_start,
        "loadavg_end": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
    }


def run(mode, info, shared) -> dict:
    if mode.smoke:
        return {"name": "cli_cache", "skipped": "not run in smoke mode"}
    return measure()


def main() -> int:
    import _common as common

    res = measure()
    info = common.machine_info()
    # Under "host", not "machine": the README's run summary lists the benchmarks that run.py ran.
    res["host"] = {k: info[k] for k in ("cpu", "cores_available", "memory_gb", "date", "commit")}
    path = HERE / "results" / info["platform"] / "cli_cache.json"
    common.save_json(path, res)
    for name, r in res["commands"].items():
        common.log(
            f"jaximpact {name}: first {r['first_s']:.1f} s, second {r['second_s']:.1f} s "
            f"({r['speedup']:.1f}x), --no-cache {r['no_cache_s']:.1f} s; CPU "
            f"{r['first_cpu_s']:.1f} / {r['second_cpu_s']:.1f} / {r['no_cache_cpu_s']:.1f} s"
        )
    imp = res["imports"]
    common.log(
        f"import jaximpact {imp['jaximpact']['wall_s']:.2f} s (jax {imp['jax']['wall_s']:.2f} s); "
        f"wrote {path}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
