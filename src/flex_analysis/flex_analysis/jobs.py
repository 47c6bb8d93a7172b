"""One job runner for compare, sweep and study: in this process, in a local process pool (the
default) or on a Dask cluster; longest first, progress on stderr, results in plan order, and
each result cached under a hash of its job and of the code that computes it.

Jobs and results
----------------
A *job* is plain data: a dict with str keys whose values are None, bool, int, float, str, or
lists, tuples and dicts of these (numpy scalars and arrays are read as numbers): the
configuration, the plant draw, the seed, the duration ... The keys of :data:`META_KEYS`
(``cost``: the order of submission and the time estimates; ``section`` and ``key``: where the
caller files the result; ``label``: its name on the progress line) never change a result:
they are left out of its hash.

A *job function* is a module-level function (Dask and the pool pickle it by reference) that
takes one job and returns its result, a dict of numbers plus the arrays the figures need,
with an ``error`` entry (None when it ran). It should never raise; if it does, or its worker
is lost for good, the caller's ``failure(job, text)`` stands in for the result.

Back ends (:class:`Runner`)
---------------------------
- ``workers <= 1``: in this process, longest first;
- ``workers = N`` (the default, ``os.cpu_count()``): a ``ProcessPoolExecutor`` of N
  processes (Dask is not imported);
- ``scheduler = 'tcp://HOST:PORT'``: the Dask scheduler there and its workers;
  ``scheduler = 'local:N'``: a ``dask.distributed.LocalCluster`` of N single-threaded worker
  processes on 127.0.0.1. Dask reruns the jobs of a worker that is lost.

The workers import only the job function's module and what it imports (the ROS-free cores:
nothing here or there imports rclpy). Every result travels back to this process, which
alone reads and writes the cache: a worker needs no shared disk.

The cache
---------
A result whose ``error`` is None is stored as ``<cache>/<hash>.pkl``; the hash (SHA-256)
covers the job function's name, the job without its :data:`META_KEYS`, and
:func:`code_version` of the function: the source of every module of the six flexarm
packages that its module reaches through import statements (at any depth, also inside
functions), the versions of the numerical libraries (:data:`LIBRARIES`) and of Python. A
changed core, a changed job, another library: another hash, so the job runs again; a rerun
or a resumed study reads what is there and runs only what is missing. A worker checks its
own code version against this process's: a worker with other code gives a failure, never a
wrong number.
"""

from __future__ import annotations

import ast
import concurrent.futures as cf
import contextlib
import dataclasses
import functools
import hashlib
import importlib.metadata
import importlib.util
import inspect
import json
import math
import os
import pickle
import re
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

import numpy as np

__all__ = [
    "DEFAULT_SECONDS_PER_COST",
    "LIBRARIES",
    "META_KEYS",
    "PROJECT_PACKAGES",
    "Cache",
    "JobsError",
    "Progress",
    "Runner",
    "code_version",
    "estimate_makespan",
    "format_estimate",
    "job_hash",
    "make_runner",
    "parse_scheduler",
    "run_jobs",
]

#: Job keys that never change a result (ordering, filing, naming); left out of the hash.
META_KEYS = frozenset({"cost", "section", "key", "label"})
#: The packages whose sources make up a job function's code version.
PROJECT_PACKAGES = ("flex_msgs_util", "flex_plant_sim", "flex_trajectory", "flex_slow_nn",
                    "flex_fast_hinf", "flex_estimator", "flex_chain", "flex_analysis")
#: Libraries whose versions enter the code version (the numbers depend on them).
LIBRARIES = ("numpy", "scipy", "numba", "llvmlite", "control", "slycot")
#: Imports that make a module ROS-bound (as tests/test_architecture.py reads them).
ROS_PREFIXES = ("rclpy", "rcl_interfaces", "builtin_interfaces", "std_msgs", "sensor_msgs",
                "geometry_msgs", "trajectory_msgs", "diagnostic_msgs", "rosgraph_msgs",
                "visualization_msgs", "std_srvs", "rosidl", "ament_index_python", "rosbag2")
#: Wall time of one unit of job cost on one worker when the cache has no history: the
#: study's costs are control periods (10-60 µs each with the compiled offline loop on this
#: project's 2-core machine; 0.15-0.35 ms with the Python loop before it).
DEFAULT_SECONDS_PER_COST = 2.0e-5
#: Seconds to wait for a Dask scheduler to answer.
CONNECT_TIMEOUT_S = 5.0


class JobsError(ValueError):
    """Bad input to the runner: a scheduler address, a scheduler that does not answer, a
    cache folder that cannot be used (the CLI prints it as one line, exit code 2)."""


# ==========================================================================================
# the scheduler address
# ==========================================================================================
_TCP = re.compile(r"^tcp://(?P<host>\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9._-]+):(?P<port>[0-9]{1,5})$")
_LOCAL = re.compile(r"^local:(?P<n>[0-9]{1,4})$")


def parse_scheduler(text: str) -> str:
    """Check a ``--scheduler`` address: ``tcp://HOST:PORT`` or ``local:N``.

    Parameters
    ----------
    text : str
        ``tcp://HOST:PORT`` (a running Dask scheduler; port 1..65535) or ``local:N`` (a
        LocalCluster of N worker processes on 127.0.0.1, N = 1..1024).

    Returns
    -------
    str
        The address as given (stripped).

    Raises
    ------
    JobsError
        Anything else, naming the value and what is expected.
    """
    s = str(text).strip()
    m = _TCP.match(s)
    if m and 1 <= int(m["port"]) <= 65535:
        return s
    m = _LOCAL.match(s)
    if m and 1 <= int(m["n"]) <= 1024:
        return s
    raise JobsError(f"--scheduler: expected tcp://HOST:PORT (a Dask scheduler, port "
                    f"1..65535) or local:N (N = 1..1024 worker processes), got {text!r}")


# ==========================================================================================
# the code version and the hash of a job
# ==========================================================================================
@functools.cache
def _package_roots() -> dict:
    """package name → folder of its sources (without importing any of its modules)."""
    roots = {}
    for name in PROJECT_PACKAGES:
        spec = importlib.util.find_spec(name)
        if spec is not None and spec.submodule_search_locations:
            roots[name] = Path(list(spec.submodule_search_locations)[0])
    return roots


def _module_file(name: str) -> Path | None:
    top, *rest = name.split(".")
    root = _package_roots().get(top)
    if root is None:
        return None
    base = root.joinpath(*rest)
    for path in (base.with_suffix(".py") if rest else None, base / "__init__.py"):
        if path is not None and path.is_file():
            return path
    return None


def _names(node, here: list[str]) -> set[str]:
    """Absolute names one import statement names; relative imports resolved from the
    package ``here``. ``from X import a`` names ``X.a`` when that is a module of ours, and
    ``X`` itself only when something is taken from it (``from . import sub`` runs the
    package's ``__init__`` but uses none of it)."""
    if isinstance(node, ast.Import):
        return {a.name for a in node.names}
    if node.level:
        base = ".".join(here[: max(len(here) - (node.level - 1), 0)])
        name = f"{base}.{node.module}" if node.module else base
    else:
        name = node.module or ""
    subs = {f"{name}.{a.name}" for a in node.names}
    ours = name.split(".")[0] in PROJECT_PACKAGES
    modules = {m for m in subs if ours and _module_file(m) is not None}
    return modules | ({name} if len(modules) < len(subs) or not ours else set())


@functools.cache
def _imports(path: Path, module: str) -> tuple[frozenset, frozenset]:
    """(names imported when the module is imported, names imported anywhere in it or whose
    source file it names)."""
    here = module.split(".") if path.name == "__init__.py" else module.split(".")[:-1]
    tree = ast.parse(path.read_bytes(), str(path))
    every: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            every |= _names(node, here)
    # a source file beside the module that it loads by name ('x.py', e.g. through
    # importlib.util.spec_from_file_location): part of its code as much as an import
    pkg = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) \
                and re.fullmatch(r"[A-Za-z_]\w*\.py", node.value) \
                and (path.parent / node.value).is_file() and pkg:
            every.add(f"{pkg}.{node.value[:-3]}")
    top: set[str] = set()
    todo = list(tree.body)
    while todo:  # what runs at import: the module body and class bodies, not functions
        node = todo.pop()
        if isinstance(node, ast.Import | ast.ImportFrom):
            top |= _names(node, here)
        elif not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
            todo.extend(ast.iter_child_nodes(node))
    return frozenset(top), frozenset(every)


def _ros_bound(name: str, path: Path, visiting: frozenset = frozenset()) -> bool:
    """True when importing the module imports ROS (directly or through a flexarm module):
    it cannot be imported where rclpy is not, so it is no part of a ROS-free job's code."""
    top, _ = _imports(path, name)
    if any(t.split(".")[0] in ROS_PREFIXES or t.startswith(ROS_PREFIXES) for t in top):
        return True
    for t in top:
        f = _module_file(t) if t.split(".")[0] in PROJECT_PACKAGES else None
        if f is not None and t not in visiting and _ros_bound(t, f, visiting | {name}):
            return True
    return False


@functools.cache
def _closure(module: str, start_file: str | None) -> tuple:
    """(name, path) of the function's module and of every flexarm module it reaches through
    imports, ROS-bound ones (:func:`_ros_bound`) and this runner left out."""
    first = _module_file(module) or (Path(start_file) if start_file else None)
    if first is None:
        raise JobsError(f"job function module {module!r}: no source file found")
    todo: list[tuple[str, Path]] = [(module, first)]
    seen: dict[str, Path] = {}
    while todo:
        name, path = todo.pop()
        if name in seen:
            continue
        seen[name] = path
        for imp in _imports(path, name)[1]:
            if imp.split(".")[0] in PROJECT_PACKAGES and imp not in seen and imp != __name__:
                f = _module_file(imp)
                if f is not None and not _ros_bound(imp, f):
                    todo.append((imp, f))
    return tuple(sorted(seen.items()))


@functools.cache
def _code_version(module: str, start_file: str | None) -> str:
    h = hashlib.sha256()
    for name, path in _closure(module, start_file):
        h.update(f"{name}\0".encode())
        h.update(path.read_bytes())
        h.update(b"\0")
    for lib in LIBRARIES:
        try:
            v = importlib.metadata.version(lib)
        except importlib.metadata.PackageNotFoundError:
            v = "absent"
        h.update(f"{lib}=={v}\0".encode())
    h.update(f"python {sys.version_info[0]}.{sys.version_info[1]}".encode())
    return h.hexdigest()


def code_version(fn: Callable) -> str:
    """The code version of a job function (hex SHA-256).

    It covers the source of the function's module and of every module of the flexarm
    packages (:data:`PROJECT_PACKAGES`) that it reaches through import statements, at any
    depth and also inside functions (read with ``ast``: nothing is imported), or whose file
    a reached module names (``"chain_kernels.py"``, loaded from a copy), the versions
    of :data:`LIBRARIES` and Python's major.minor. Left out: modules that import ROS when
    imported (they cannot load in a ROS-free worker, so no job runs them) and this runner
    (it only carries the jobs). A parent package's ``__init__`` counts
    only where it is imported by name (importing ``a.b`` does not pull ``a/__init__.py``
    in): the study's ``__init__``, its report writer and its plots can change without
    rerunning a job.
    """
    start = None
    try:
        start = inspect.getsourcefile(fn)
    except TypeError:
        pass
    return _code_version(fn.__module__, start)


def _canonical(obj, where: str = "job"):
    """The JSON form the hash reads (tuples as lists, numbers exact, NaN spelt out)."""
    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            if not isinstance(k, str):
                raise JobsError(f"{where}: keys must be str, got {k!r}")
            out[k] = _canonical(v, f"{where}.{k}")
        return out
    if isinstance(obj, list | tuple):
        return [_canonical(v, f"{where}[{i}]") for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return _canonical(obj.tolist(), where)
    if obj is None or isinstance(obj, bool | str):
        return obj
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        x = float(obj)
        return x if math.isfinite(x) else {"float": repr(x)}
    raise JobsError(f"{where}: a job holds plain data only, got {type(obj).__name__}")


def job_hash(fn: Callable, job: dict, code: str | None = None) -> str:
    """The key of a job's result in the cache (hex SHA-256).

    Parameters
    ----------
    fn : callable
        The job function.
    job : dict
        The job (plain data); :data:`META_KEYS` are left out.
    code : str, optional
        :func:`code_version` of ``fn`` (computed when not given).
    """
    desc = {k: v for k, v in job.items() if k not in META_KEYS}
    text = json.dumps(dict(function=f"{fn.__module__}:{fn.__qualname__}",
                           job=_canonical(desc), code=code or code_version(fn)),
                      sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


# ==========================================================================================
# the cache
# ==========================================================================================
class Cache:
    """Results on disk, one pickle per job hash (written atomically by this process only).

    Parameters
    ----------
    folder : path
        Created if missing; it must be a writable folder.

    Raises
    ------
    JobsError
        The folder cannot be created or written.
    """

    INDEX = "index.jsonl"

    def __init__(self, folder):
        self.folder = Path(folder)
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            probe = self.folder / f".probe-{os.getpid()}"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            raise JobsError(f"--cache: cannot use {str(folder)!r} as the cache folder "
                            f"({exc.strerror or exc}): expected a writable folder") from None

    def path(self, key: str) -> Path:
        """The file of the result of hash ``key``."""
        return self.folder / f"{key}.pkl"

    def get(self, key: str):
        """The stored result of hash ``key``, or None (missing or unreadable)."""
        try:
            with open(self.path(key), "rb") as fh:
                rec = pickle.load(fh)  # noqa: S301 - written by this class
        except (OSError, EOFError, pickle.UnpicklingError, AttributeError, ImportError,
                ValueError, TypeError):
            return None
        if not isinstance(rec, dict) or rec.get("hash") != key:
            return None
        return rec["result"]

    def put(self, key: str, result, job: dict | None = None, cost: float = math.nan,
            seconds: float = math.nan) -> None:
        """Store ``result`` under ``key`` (through a temporary file and a rename), and the
        job's cost and wall time in the index (``index.jsonl``, read by :meth:`rate`)."""
        tmp = self.folder / f".{key}.{os.getpid()}.tmp"
        with open(tmp, "wb") as fh:
            pickle.dump(dict(hash=key, job=job, result=result), fh,
                        protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, self.path(key))
        if math.isfinite(cost) and math.isfinite(seconds) and cost > 0:
            with open(self.folder / self.INDEX, "a") as fh:
                fh.write(json.dumps(dict(hash=key, cost=cost, seconds=seconds,
                                         at=time.time())) + "\n")

    def rate(self, last: int = 500) -> tuple[float, int]:
        """(median seconds per unit of cost, number of jobs) over the last ``last`` jobs
        of the index (NaN, 0 without any)."""
        try:
            lines = (self.folder / self.INDEX).read_text().splitlines()[-last:]
        except OSError:
            return math.nan, 0
        r = []
        for line in lines:
            try:
                rec = json.loads(line)
                r.append(float(rec["seconds"]) / float(rec["cost"]))
            except (ValueError, KeyError, TypeError, ZeroDivisionError):
                continue
        return (float(np.median(r)), len(r)) if r else (math.nan, 0)

    def __len__(self) -> int:
        return sum(1 for _ in self.folder.glob("*.pkl"))


# ==========================================================================================
# progress
# ==========================================================================================
def _duration(s: float) -> str:
    if not math.isfinite(s):
        return "?"
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


class Progress:
    """A progress line on stderr: done/total, cached, failed, elapsed time and ETA.

    Parameters
    ----------
    total : int
        Jobs in the plan.
    label : str
        What runs ('study', 'compare', ...).
    enabled : bool
        False: silent.
    width : int
        Characters of the bar.
    cost_total : float, optional
        Summed cost of the jobs still to run (the ETA scales the elapsed time by the cost
        left); default: one per job.
    cached : int
        Jobs already done (read from the cache).
    """

    def __init__(self, total: int, label: str, enabled: bool = True, width: int = 24,
                 cost_total: float | None = None, cached: int = 0):
        self.total, self.label, self.enabled, self.width = total, label, enabled, width
        self.done, self.cached, self.failed = cached, cached, 0
        self.cost_total = float(total - cached if cost_total is None else cost_total)
        self.cost_done = 0.0
        self.t0 = time.monotonic()
        self.tty = sys.stderr.isatty()

    def eta(self) -> float:
        """Seconds left, from the elapsed time per unit of cost done so far (NaN before)."""
        if self.cost_done <= 0:
            return math.nan
        left = max(self.cost_total - self.cost_done, 0.0)
        return (time.monotonic() - self.t0) * left / self.cost_done

    def update(self, note: str = "", cost: float = 1.0, failed: bool = False) -> None:
        """Count one more job done (of ``cost``; ``failed``); redraw."""
        self.done += 1
        self.cost_done += float(cost)
        self.failed += bool(failed)
        if not self.enabled:
            return
        frac = self.done / max(self.total, 1)
        fill = int(round(self.width * frac))
        bar = "#" * fill + "-" * (self.width - fill)
        extra = [f"{self.cached} cached"] if self.cached else []
        extra += [f"{self.failed} failed"] if self.failed else []
        more = f" ({', '.join(extra)})" if extra else ""
        eta = "" if self.done == self.total else f", ETA {_duration(self.eta())}"
        msg = (f"{self.label} [{bar}] {self.done}/{self.total}{more} "
               f"{time.monotonic() - self.t0:6.1f} s{eta}  {note}")
        end = "\n" if (not self.tty or self.done == self.total) else ""
        sys.stderr.write(("\r" + msg.ljust(110) if self.tty else msg) + end)
        sys.stderr.flush()


# ==========================================================================================
# running
# ==========================================================================================
def _execute(fn: Callable, job: dict):
    """What a worker runs: (its code version of ``fn``, the result, the exception text or
    None, the wall time of ``fn`` [s])."""
    code = code_version(fn)
    t0 = time.perf_counter()
    try:
        return code, fn(job), None, time.perf_counter() - t0
    except Exception as exc:  # noqa: BLE001 - the runner turns it into the failure result
        return code, None, f"{type(exc).__name__}: {exc}", time.perf_counter() - t0


def _ignore_sigint() -> None:
    """Pool workers leave Ctrl-C to the parent, which stops them (SIGTERM: they end)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _default_failure(job: dict, text: str) -> dict:
    return dict(job=job.get("tag") or job.get("name"), error=text)


def estimate_makespan(costs: Sequence[float], workers: int) -> float:
    """The wall time of jobs of ``costs`` on ``workers`` taken longest first (each job goes to
    the first worker free), in the unit of the costs."""
    loads = [0.0] * max(int(workers), 1)
    for c in sorted((float(c) for c in costs), reverse=True):
        k = loads.index(min(loads))
        loads[k] += c
    return max(loads) if costs else 0.0


@dataclasses.dataclass
class Runner:
    """Runs lists of jobs (:meth:`map`) on one back end, with an optional cache.

    Parameters
    ----------
    workers : int
        Processes of the local pool (≤ 1: in this process); ignored with ``scheduler``.
    scheduler : str, optional
        ``tcp://HOST:PORT`` or ``local:N`` (:func:`parse_scheduler`): Dask.
    cache : path, optional
        Folder of the result cache (None: no cache).
    progress : bool
        Progress on stderr.

    Use it as a context manager (or call :meth:`close`): a Dask client and its LocalCluster
    live from the first :meth:`map` to the close.
    """

    workers: int = dataclasses.field(default_factory=lambda: os.cpu_count() or 1)
    scheduler: str | None = None
    cache: object = None
    progress: bool = True

    def __post_init__(self):
        self.workers = max(1, int(self.workers or 1))
        if self.scheduler is not None:
            self.scheduler = parse_scheduler(self.scheduler)
        if self.cache is not None and not isinstance(self.cache, Cache):
            self.cache = Cache(self.cache)
        self._client = None
        self._cluster = None
        #: Per map: jobs of the plan, read from the cache, run, failed.
        self.last: dict = {}

    # --- the back end ---------------------------------------------------------------------
    def describe(self) -> str:
        """The back end in words ('2 processes', 'Dask at tcp://...: 4 workers', ...)."""
        if self.scheduler is None:
            return "this process" if self.workers <= 1 else f"{self.workers} processes"
        n = self.n_workers()
        return f"Dask {self.scheduler} ({n} worker thread{'s' if n != 1 else ''})"

    def n_workers(self) -> int:
        """Jobs that run at once (Dask: the worker threads the scheduler has now)."""
        if self.scheduler is None:
            return self.workers
        client = self._dask()
        info = client.scheduler_info(n_workers=-1) if _takes_n_workers(client) \
            else client.scheduler_info()
        return max(1, sum(int(w.get("nthreads", 1)) for w in info["workers"].values()))

    def _dask(self):
        if self._client is not None:
            return self._client
        try:
            import distributed
        except ImportError as exc:  # pragma: no cover - a pinned requirement
            raise JobsError(f"--scheduler {self.scheduler}: needs dask[distributed] "
                            f"({exc}); install requirements.txt") from None
        m = _LOCAL.match(self.scheduler)
        if m:
            import logging

            self._cluster = distributed.LocalCluster(
                n_workers=int(m["n"]), threads_per_worker=1, processes=True,
                host="127.0.0.1", scheduler_port=0, dashboard_address=None,
                silence_logs=logging.ERROR)
            self._client = distributed.Client(self._cluster)
            return self._client
        try:
            self._client = distributed.Client(self.scheduler, timeout=CONNECT_TIMEOUT_S)
        except (OSError, TimeoutError) as exc:
            raise JobsError(f"--scheduler: no Dask scheduler answers at {self.scheduler} "
                            f"within {CONNECT_TIMEOUT_S:g} s ({type(exc).__name__}); start "
                            f"one with `dask scheduler`, or use local:N") from None
        return self._client

    def close(self) -> None:
        """Close the Dask client and cluster (if any)."""
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self) -> Runner:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # --- one plan -------------------------------------------------------------------------
    def estimate(self, fn: Callable, jobs: Sequence[dict],
                 seconds_per_cost: float | None = None) -> dict:
        """What :meth:`map` of these jobs will do and about how long it will take.

        Parameters
        ----------
        fn : callable
            The job function.
        jobs : sequence of dict
            The plan (each job's ``cost``, default 1).
        seconds_per_cost : float, optional
            Wall time of one unit of cost on one worker. Default: the median over the last
            jobs of the cache's index (:meth:`Cache.rate`), else
            :data:`DEFAULT_SECONDS_PER_COST`.

        Returns
        -------
        dict
            ``jobs``, ``cached`` (results already in the cache), ``to_run``, ``workers``,
            ``seconds_per_cost``, ``basis`` (where that figure comes from), ``seconds``
            (longest first on ``workers``: :func:`estimate_makespan`), ``longest_s``.
        """
        code = code_version(fn)
        todo = [j for j in jobs if self.cache is None
                or not self.cache.path(job_hash(fn, j, code)).is_file()]
        basis = "given"
        if seconds_per_cost is None:
            rate, n = self.cache.rate() if self.cache is not None else (math.nan, 0)
            if n:
                seconds_per_cost, basis = rate, f"the median of the last {n} jobs in the cache"
            else:
                seconds_per_cost, basis = DEFAULT_SECONDS_PER_COST, "the default rate"
        costs = [float(j.get("cost", 1.0)) for j in todo]
        workers = self.n_workers()
        return dict(jobs=len(jobs), cached=len(jobs) - len(todo), to_run=len(todo),
                    workers=workers, seconds_per_cost=seconds_per_cost, basis=basis,
                    seconds=estimate_makespan(costs, workers) * seconds_per_cost,
                    longest_s=max(costs, default=0.0) * seconds_per_cost)

    def lookup(self, fn: Callable, jobs: Sequence[dict]) -> tuple[list, list]:
        """(hash, cached result or None) of each job (no cache: hashes and Nones)."""
        code = code_version(fn)
        keys = [job_hash(fn, j, code) for j in jobs]
        if self.cache is None:
            return keys, [None] * len(jobs)
        return keys, [self.cache.get(k) for k in keys]

    def map(self, fn: Callable, jobs: Sequence[dict], *, label: str = "jobs",
            name: Callable | None = None, failure: Callable | None = None,
            progress: bool | None = None) -> list:
        """Run ``fn`` on every job; the results in the order of ``jobs``.

        Parameters
        ----------
        fn : callable
            The job function (module level; it should never raise).
        jobs : sequence of dict
            The plan; each job's ``cost`` (default 1) orders the submission, longest first.
        label : str
            The progress line's label.
        name : callable, optional
            ``name(job, result) -> str``, what the progress line says of a finished job.
        failure : callable, optional
            ``failure(job, text) -> result`` for a job whose function raised, whose worker
            was lost for good, or whose worker runs other code (default ``{"job", "error"}``).
        progress : bool, optional
            Override the runner's ``progress`` for this plan.

        Returns
        -------
        list
            One result per job, in plan order (whichever worker finished first). A result
            whose ``error`` is None goes to the cache as it arrives, so an interrupted plan
            keeps what it computed.
        """
        jobs = list(jobs)
        failure = failure or _default_failure
        code = code_version(fn)
        keys, results = self.lookup(fn, jobs)
        todo = [i for i, r in enumerate(results) if r is None]
        cost = [float(j.get("cost", 1.0)) for j in jobs]
        order = sorted(todo, key=lambda i: -cost[i])  # stable: ties in plan order
        show = self.progress if progress is None else progress
        bar = Progress(len(jobs), label, show, cost_total=sum(cost[i] for i in todo),
                       cached=len(jobs) - len(todo))
        self.last = dict(jobs=len(jobs), cached=len(jobs) - len(todo), run=0, failed=0)
        if not order:
            if show and jobs:
                print(f"{label}: all {len(jobs)} results from the cache", file=sys.stderr,
                      flush=True)
            return results
        back = self._pool if self.scheduler is None else self._dask_map
        if self.scheduler is None and self.workers <= 1:
            back = self._serial
        done = back(fn, jobs, order, keys, label)
        try:
            with _sigterm_as_interrupt():
                for i, worker_code, res, text, seconds in done:
                    self._take(i, worker_code, res, text, seconds, jobs, keys, code, cost,
                               results, failure, name, bar)
        finally:
            done.close()  # stops the back end at once when this loop is left early
        return results

    def _take(self, i, worker_code, res, text, seconds, jobs, keys, code, cost, results,
              failure, name, bar) -> None:
        """File one finished job: its result (or failure), the cache, the progress line."""
        job = jobs[i]
        if text is None and worker_code != code:
            text = (f"the worker runs other code (version {worker_code[:12]}, this "
                    f"process {code[:12]}): install the same commit on every worker")
        if text is not None:
            res = failure(job, text)
        ok = isinstance(res, dict) and not res.get("error")
        if ok and self.cache is not None:
            self.cache.put(keys[i], res, {k: v for k, v in job.items() if k not in META_KEYS},
                           cost=cost[i], seconds=seconds)
        results[i] = res
        self.last["run"] += 1
        self.last["failed"] += not ok
        note = name(job, res) if name else _note(res)
        bar.update(note, cost=cost[i], failed=not ok)

    # --- back ends: yield (index, worker code, result, failure text, s) as jobs finish -------
    def _serial(self, fn, jobs, order, keys, label) -> Iterator:
        for i in order:
            yield (i, *_execute(fn, jobs[i]))

    def _pool(self, fn, jobs, order, keys, label) -> Iterator:
        pool = cf.ProcessPoolExecutor(max_workers=min(self.workers, len(order)),
                                      initializer=_ignore_sigint)
        futs = {}
        try:
            futs = {pool.submit(_execute, fn, jobs[i]): i for i in order}
            for fut in cf.as_completed(futs):
                i = futs[fut]
                try:
                    yield (i, *fut.result())
                except Exception as exc:  # noqa: BLE001 - a dead worker process
                    yield i, None, None, f"{type(exc).__name__}: {exc}", math.nan
        except BaseException:
            for f in futs:
                f.cancel()
            _stop_pool(pool)
            raise
        pool.shutdown(wait=True)

    def _dask_map(self, fn, jobs, order, keys, label) -> Iterator:
        import distributed

        client = self._dask()
        if self.progress and not client.scheduler_info()["workers"]:
            print(f"{label}: the scheduler at {self.scheduler} has no worker yet; the jobs wait "
                  f"for one (`dask worker {self.scheduler}`)", file=sys.stderr, flush=True)
        futs = {}
        try:
            for rank, i in enumerate(order):
                fut = client.submit(_execute, fn, jobs[i], key=f"flexarm-{label}-{i}-"
                                    f"{keys[i][:16]}", priority=len(order) - rank, pure=False)
                futs[fut] = i
            for fut in distributed.as_completed(list(futs)):
                i = futs[fut]
                try:
                    out = fut.result()
                except Exception as exc:  # noqa: BLE001 - KilledWorker, a lost connection
                    out = (None, None, f"{type(exc).__name__}: {exc}", math.nan)
                fut.release()
                yield (i, *out)
        except BaseException:
            client.cancel(list(futs))
            raise


@contextlib.contextmanager
def _sigterm_as_interrupt():
    """SIGTERM ends a plan like Ctrl-C (the workers stopped, the cache kept), in the main
    thread; elsewhere nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)


def _takes_n_workers(client) -> bool:
    try:
        return "n_workers" in inspect.signature(client.scheduler_info).parameters
    except (TypeError, ValueError):
        return False


def _stop_pool(pool: cf.ProcessPoolExecutor) -> None:
    """Stop a pool now: the jobs under way are abandoned, the worker processes ended."""
    procs = list(getattr(pool, "_processes", {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5)


def _note(res) -> str:
    if not isinstance(res, dict):
        return ""
    what = res.get("job") or ""
    if res.get("error"):
        return f"{what} FAILED"
    wall = res.get("wall_s")
    out = res.get("outcome", "")
    tail = f" ({wall:.1f} s)" if isinstance(wall, float) and math.isfinite(wall) else ""
    return f"{what} {out}{tail}".strip()


def run_jobs(fn: Callable, jobs: Sequence[dict], *, runner: Runner | None = None,
             workers: int | None = None, label: str = "jobs", progress: bool = True,
             name: Callable | None = None, failure: Callable | None = None) -> list:
    """:meth:`Runner.map` on ``runner``, or on a fresh local :class:`Runner` of ``workers``
    processes (no cache) closed afterwards."""
    if runner is not None:
        return runner.map(fn, jobs, label=label, name=name, failure=failure,
                          progress=progress)
    with Runner(workers=workers or os.cpu_count() or 1, progress=progress) as r:
        return r.map(fn, jobs, label=label, name=name, failure=failure)


def make_runner(out_dir=None, workers: int | None = None, scheduler: str | None = None,
                cache=True, progress: bool = True) -> Runner:
    """The :class:`Runner` of a command writing to ``out_dir``.

    Parameters
    ----------
    out_dir : path, optional
        The command's output folder (the default cache is ``out_dir/cache``).
    workers : int, optional
        Local processes (default ``os.cpu_count()``; ≤ 1: this process).
    scheduler : str, optional
        ``tcp://HOST:PORT`` or ``local:N``.
    cache : bool or path
        True: ``out_dir/cache`` (no cache without ``out_dir``); a path: that folder;
        False or None: no cache (every job runs, nothing is stored).
    progress : bool
        Progress on stderr.
    """
    if cache is True:
        cache = Path(out_dir) / "cache" if out_dir is not None else None
    elif cache is False:
        cache = None
    return Runner(workers=workers if workers is not None else (os.cpu_count() or 1),
                  scheduler=scheduler, cache=cache, progress=progress)


def format_estimate(label: str, est: dict, what: str = "") -> str:
    """One line of :meth:`Runner.estimate`: the plan size and its estimated wall time."""
    if not est["to_run"]:
        return f"{label}: {est['jobs']} jobs{what}, every result in the cache"
    cached = f", {est['cached']} in the cache" if est["cached"] else ""
    return (f"{label}: {est['jobs']} jobs{what}{cached}; {est['to_run']} to run on "
            f"{est['workers']} worker{'s' if est['workers'] != 1 else ''}: estimated "
            f"{_duration(est['seconds'])} (the longest job {_duration(est['longest_s'])}; "
            f"{1e3 * est['seconds_per_cost']:.3g} ms per unit of cost, {est['basis']})")
