"""The study through the job runner, as a user runs it (``flexarm study`` in a subprocess):
Dask against the default pool, an interrupted and resumed study, a Dask worker killed
mid-study, workers where rclpy cannot be imported, and the one-line errors of the runner's
options.

The studies are the quick plan made smaller through ``--sizes`` (a hidden option for tests:
the same command, the same code, shorter runs); every comparison is of study.json's numbers
(all of it but the start time, the wall time and the worker count).
"""

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

#: The quick plan with runs of 0.1-0.4 s (97 jobs, about 11 s of work: the analyses take
#: most of it).
TINY = dict(claims_s=0.3, claims=["paper", "tuned"], lr_rates=[1.0], lr_s=0.2,
            trials=dict(repeat=2, t_move=0.1, t_hold=0.05), trial_configs=["tuned"],
            tradeoff_s=0.2, omega_n=[4.0], K_D=[2.5], mc_draws=6, mc_s=0.4, scen_s=0.2,
            paper_rotor_s=0.002, n_grid=2, div_s=0.01, set_s=0.3,
            set_trials=dict(repeat=2, t_move=0.1, t_hold=0.05),
            mech_trials=dict(repeat=2, t_move=0.1, t_hold=0.05))
BIN = Path(sys.executable).parent


def flexarm(*args, timeout=600, **kw):
    return subprocess.run([sys.executable, "-m", "flex_cli.main", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, **kw)


def study_args(out, *more):
    # the numbers only: the figures (about 10 s a study here) are test_study.py's business
    return ["study", "--quick", "--sizes", json.dumps(TINY), "--no-figures", "--out", out,
            *more]


def numbers(out_dir) -> dict:
    """study.json without what differs between two runs of the same plan."""
    data = json.loads((Path(out_dir) / "study.json").read_text())
    for k in ("started", "wall_s", "jobs"):
        data["meta"].pop(k)
    return data


def n_cached(out_dir) -> int:
    return len(list((Path(out_dir) / "cache").glob("*.pkl")))


def wait_for(cond, timeout, what):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def stop(proc) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The plan on the default local process pool, no cache."""
    out = tmp_path_factory.mktemp("reference")
    r = flexarm(*study_args(out, "--no-cache"))
    assert r.returncode == 0, r.stderr[-3000:]
    assert not (out / "cache").exists()
    return out


@pytest.fixture
def dask_cluster(tmp_path):
    """A `dask scheduler` and two `dask worker` processes (no nanny: a killed worker stays
    dead) on 127.0.0.1, each worker in an environment where `import rclpy` fails."""
    block = tmp_path / "block"
    (block / "rclpy").mkdir(parents=True)
    (block / "rclpy" / "__init__.py").write_text(
        "raise ImportError('rclpy is blocked in this Dask worker')\n")
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen([BIN / "dask", "scheduler", "--host", "127.0.0.1", "--port",
                               str(port), "--no-dashboard"], stdout=subprocess.DEVNULL,
                              stderr=open(tmp_path / "scheduler.log", "w"))]
    env = dict(os.environ, PYTHONPATH=str(block))
    try:
        workers = [subprocess.Popen([BIN / "dask", "worker", address, "--no-nanny",
                                     "--nthreads", "1", "--host", "127.0.0.1",
                                     "--no-dashboard"], env=env, stdout=subprocess.DEVNULL,
                                    stderr=open(tmp_path / f"worker{k}.log", "w"))
                   for k in range(2)]
        procs += workers
        from distributed import Client

        client = Client(address, timeout=30)
        try:
            client.wait_for_workers(2, timeout=60)
            yield address, client, workers
        finally:
            client.close()
    finally:
        for p in reversed(procs):
            stop(p)


# ---------------------------------------------------------------------------------------
@pytest.mark.slow
def test_study_quick_on_a_local_dask_cluster_equals_the_default_pool(reference, tmp_path):
    """`flexarm study --quick --scheduler local:2` against the default pool."""
    r = flexarm(*study_args(tmp_path, "--scheduler", "local:2"))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "on Dask local:2 (2 worker threads)" in r.stderr
    assert numbers(tmp_path) == numbers(reference)
    # the plan size and its estimate came first
    first = [line for line in r.stderr.splitlines() if line.startswith("study: ")][1]
    assert "jobs (quick plan)" in first and "to run on 2 workers: estimated" in first


@pytest.mark.slow
def test_an_interrupted_study_resumes_and_equals_an_uninterrupted_one(reference, tmp_path):
    n_jobs = numbers(reference)["meta"]["n_jobs"]
    log = open(tmp_path / "first.log", "w")
    p = subprocess.Popen([sys.executable, "-m", "flex_cli.main",
                          *study_args(tmp_path)], stdout=subprocess.DEVNULL, stderr=log)
    try:
        wait_for(lambda: n_cached(tmp_path) >= 12 or p.poll() is not None, 300,
                 "12 results in the cache")
        p.send_signal(signal.SIGINT)
        assert p.wait(timeout=60) == 130
    finally:
        stop(p)
    done = n_cached(tmp_path)
    assert 12 <= done < n_jobs and not (tmp_path / "study.json").exists()
    assert "flexarm: error: interrupted" in (tmp_path / "first.log").read_text()
    r = flexarm(*study_args(tmp_path))  # the same command again: resumes
    assert r.returncode == 0, r.stderr[-3000:]
    assert f"{done} in the cache; {n_jobs - done} to run" in r.stderr
    assert numbers(tmp_path) == numbers(reference)
    # every job was computed once: the index has one line per job
    assert len((tmp_path / "cache" / "index.jsonl").read_text().splitlines()) == n_jobs
    # and a third run computes nothing
    r = flexarm(*study_args(tmp_path))
    assert "every result in the cache" in r.stderr and numbers(tmp_path) == numbers(reference)


@pytest.mark.slow
def test_a_study_survives_a_killed_dask_worker_in_workers_without_rclpy(reference, tmp_path,
                                                                        dask_cluster):
    address, client, workers = dask_cluster

    def probe():
        import importlib
        import sys

        try:
            importlib.import_module("rclpy")
            return "imported"
        except ImportError as exc:
            return f"{exc}; loaded: {sorted(m for m in sys.modules if m.startswith('rcl'))}"

    assert set(client.run(probe).values()) == {"rclpy is blocked in this Dask worker; loaded: []"}
    pids = client.run(os.getpid)  # worker address -> pid
    by_pid = {p.pid: p for p in workers}
    assert set(pids.values()) == set(by_pid)
    log = open(tmp_path / "study.log", "w")
    p = subprocess.Popen([sys.executable, "-m", "flex_cli.main",
                          *study_args(tmp_path / "out", "--scheduler", address)],
                         stdout=subprocess.DEVNULL, stderr=log)
    try:
        busy = {}

        def a_worker_holds_jobs():
            busy.update({a: t for a, t in client.processing().items() if t})
            return n_cached(tmp_path / "out") >= 8 and busy or p.poll() is not None

        wait_for(a_worker_holds_jobs, 300, "8 results and a busy worker")
        assert p.poll() is None, "the study ended before a worker could be killed"
        victim_addr = next(iter(busy))
        victim = by_pid[pids[victim_addr]]
        held = len(client.processing()[victim_addr])
        victim.send_signal(signal.SIGKILL)
        assert victim.wait(timeout=30) == -signal.SIGKILL
        assert p.wait(timeout=600) == 0, (tmp_path / "study.log").read_text()[-3000:]
    finally:
        stop(p)
    assert held >= 1
    assert len(client.scheduler_info()["workers"]) == 1
    assert numbers(tmp_path / "out") == numbers(reference)


@pytest.mark.parametrize("args, needles", [
    (["study", "--scheduler", "tcp://nohost"], ["--scheduler", "'tcp://nohost'",
                                                "tcp://HOST:PORT", "local:N"]),
    (["sweep", "--scheduler", "local:0"], ["--scheduler", "'local:0'"]),
    (["compare", "--cache", "a", "--no-cache"], ["--no-cache", "--cache"]),
    (["study", "--jobs", "0"], ["--jobs", "'0'"]),
])
def test_bad_runner_options_are_one_line(args, needles):
    one_line(flexarm(*args, timeout=60), *needles)


def test_an_unusable_cache_folder_is_one_line(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("")
    for cmd in ("study", "compare", "sweep"):
        line = one_line(flexarm(cmd, "--out", tmp_path / cmd, "--cache", f / "sub",
                                timeout=60), "--cache", str(f / "sub"), "writable folder")
        assert line.startswith("flexarm: error: ")
        assert not (tmp_path / cmd).exists()


def test_an_unreachable_scheduler_is_one_line(tmp_path):
    port = free_port()  # nothing listens there
    t0 = time.monotonic()
    line = one_line(flexarm("study", "--quick", "--out", tmp_path / "s", "--scheduler",
                            f"tcp://127.0.0.1:{port}", timeout=60),
                    f"tcp://127.0.0.1:{port}", "no Dask scheduler answers", "dask scheduler")
    assert line.startswith("flexarm: error: --scheduler: ")
    assert time.monotonic() - t0 < 30 and not (tmp_path / "s").exists()


def one_line(r, *needles):
    assert r.returncode == 2, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr + r.stdout
    lines = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, r.stderr
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


@pytest.mark.slow
def test_sweep_and_compare_run_on_dask_and_from_the_cache(tmp_path):
    """sweep and compare take the same runner options: Dask gives the pool's numbers, and a
    rerun reads every result from the cache."""
    rows = {}
    for name, more in (("pool", []), ("dask", ["--scheduler", "local:1"])):
        r = flexarm("sweep", "--duration", "0.05", "--out", tmp_path / name, *more, "--json")
        assert r.returncode == 0, r.stderr[-3000:]
        rows[name] = [(x["case"], x["controller"], x["error"], x["metrics"])
                      for x in json.loads(r.stdout)["rows"]]
    assert rows["dask"] == rows["pool"] and len(rows["pool"]) == 18
    out = tmp_path / "compare"
    first = flexarm("compare", "--duration", "0.05", "--no-paper", "--out", out)
    assert first.returncode == 0, first.stderr[-3000:]
    assert "compare: 2 jobs (runs of 0.05 s); 2 to run on 2 workers" in first.stderr
    m1 = json.loads((out / "tuned" / "metrics.json").read_text())
    again = flexarm("compare", "--duration", "0.05", "--no-paper", "--out", out)
    assert again.returncode == 0 and "every result in the cache" in again.stderr
    m2 = json.loads((out / "tuned" / "metrics.json").read_text())
    assert m2 == m1 and m1["metrics"]["SCLC"]["t_end_s"] == pytest.approx(0.05)
