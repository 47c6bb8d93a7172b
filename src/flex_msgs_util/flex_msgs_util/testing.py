"""Test support shared by every package's tests (pytest fixtures and spin helpers).

Importing this module sets, before rclpy is imported by a test: DDS discovery on this machine
only (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), a per-process ``ROS_DOMAIN_ID`` (1..100)
unless one is set (one block of 1..100 per pytest-xdist worker), the Agg matplotlib backend and one
BLAS thread. Each package's
``test/conftest.py`` imports the fixtures from here, so ``colcon test`` and the workspace's
pytest run see the same set-up.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", str(os.getpid() % 100 + 1))


def _worker_domains(base: int, worker: str | None, workers: int) -> tuple[int, str]:
    """``(ROS_DOMAIN_ID, FLEXARM_DOMAINS)`` of a test process: pytest-xdist worker
    ``gw<i>`` of ``workers`` gets the i-th of ``workers`` equal blocks of 1..100, its own
    domain at ``base``'s offset in the block, and the rest of the block as the pool that
    the runs it starts pick from (:func:`flex_bringup.domain.choose_domain`); without
    xdist, one block. Parallel workers and their runs never share a domain."""
    index = int(worker[2:]) if worker and worker[2:].isdigit() else 0
    size = 100 // max(1, workers)
    lo = 1 + size * min(index, max(1, workers) - 1)
    own = lo + (base - 1) % size
    pool = ",".join(str(d) for d in range(lo, lo + size) if d != own)
    return own, pool


if 1 <= int(os.environ["ROS_DOMAIN_ID"]) <= 100 or os.environ.get("PYTEST_XDIST_WORKER"):
    _own, _pool = _worker_domains(int(os.environ["ROS_DOMAIN_ID"]),
                                  os.environ.get("PYTEST_XDIST_WORKER"),
                                  int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1")))
    os.environ["ROS_DOMAIN_ID"] = str(_own)
    # A pool set here in pytest's main process reaches its xdist workers through their
    # environment: each worker replaces it with its own block (only a pool the user set is
    # kept). With the main process's 1..100 inherited, two workers' runs shared domains.
    if os.environ.get("FLEXARM_DOMAINS") in (None, "", os.environ.get("_FLEXARM_DOMAINS_SET")):
        os.environ["FLEXARM_DOMAINS"] = os.environ["_FLEXARM_DOMAINS_SET"] = _pool
# A run's probe of its domain (flex_bringup.domain): 2 s instead of 3.5 s. The domain
# locks and the per-worker pools keep the tests' runs apart; a participant that answers a
# new one was seen within 0.4-1.3 s on a loaded machine, so the probe still sees one.
os.environ.setdefault("FLEXARM_DOMAIN_WAIT", "2.0")
os.environ["MPLBACKEND"] = "Agg"  # tests never open windows
# Small dense problems on a 2-core machine: BLAS threads only add contention.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import pytest  # noqa: E402

__all__ = ["harness", "ros_context", "spin_for", "spin_until", "wait_until"]


@pytest.fixture
def ros_context():
    """Yield a fresh, initialised rclpy Context; it is shut down afterwards."""
    import rclpy
    import rclpy.context

    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)  # Jazzy: returns None, not a context manager
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


@pytest.fixture
def harness(ros_context):
    """``(executor, io, add)``: an executor on the test context, a plain node for fake
    inputs and outputs, and ``add(node)`` to put a node on the executor (all destroyed at
    the end)."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    executor = SingleThreadedExecutor(context=ros_context)
    io = Node("io", context=ros_context)
    executor.add_node(io)
    nodes = [io]

    def add(node):
        nodes.append(node)
        executor.add_node(node)
        return node

    yield executor, io, add
    for node in reversed(nodes):
        executor.remove_node(node)
        node.destroy_node()
    executor.shutdown(timeout_sec=1.0)


def spin_until(executor, predicate, timeout: float = 10.0, step: float = 0.01) -> bool:
    """Spin ``executor`` until ``predicate()`` is true (True) or ``timeout`` s pass (False)."""
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            return False
        executor.spin_once(timeout_sec=step)
    return True


def wait_until(predicate, timeout: float = 10.0, step: float = 0.01) -> bool:
    """Poll ``predicate()`` every ``step`` s, spinning nothing (a subprocess, a file, the DDS
    matching of an entity outside every executor) until it is true (True) or ``timeout`` s
    pass (False; it is asked once more then)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(step)
    return predicate()


def spin_for(executor, seconds: float, step: float = 0.01) -> None:
    """Spin ``executor`` for ``seconds``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=step)
