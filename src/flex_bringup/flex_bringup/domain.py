"""Pick a ROS domain for a run, or check one: no two stacks on one domain.

Two stacks on one domain see each other's topics: one deadlocked at step 0 while the other
"succeeded" with thousands of stale commands, and both bags mixed the two. Before it starts
anything, the run script asks :func:`choose_domain`:

* with ``ROS_DOMAIN_ID`` set, the domain must hold no node with a stack name (plant,
  trajectory, slow_controller, fast_controller, torque_summer, recorder, composed/chained
  stack); else the run is refused with one line;
* without it, random domains in 1..100 are probed (discovery for ``wait`` seconds, 3.5 by
  default: a running process announces itself every 3 s; ``FLEXARM_DOMAIN_WAIT`` sets
  another default, the test set-up 2 s, its runs being kept apart by the locks below)
  until one has no participant.
  ``FLEXARM_DOMAINS`` (``lo-hi`` or a comma list, in 0..232) narrows that pool: the test
  set-up gives each pytest worker its own, so a run started by one test never lands on
  the domain of another worker's nodes between two of its probes.

A probe alone cannot tell two runs that start at the same moment apart: each sees an empty
domain before the other's nodes are up (a clean-clone CI run had a stack stall at step 0
while its bag recorded the other stack's states). So a run also holds a lock on its domain,
``flexarm-domains/<id>.lock`` in the temporary directory (``FLEXARM_LOCK_DIR`` overrides
it), an ``flock`` that every process of the run inherits and that the kernel releases when
the last of them exits, killed or not: :func:`choose_domain` takes only a domain whose lock
it gets, before it probes. Discovery stays on this machine (``LOCALHOST``), so a
machine-wide lock covers every run that could see this one.

``python -m flex_bringup.domain [--wait S] [--tries N] [--lock-path]`` prints the domain id
on stdout (and with ``--lock-path`` its lock file on a second line; the run script locks it
for the run), or one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import fcntl
import math
import os
import random
import subprocess
import sys
import tempfile
from pathlib import Path

from flex_msgs_util.names import ESTIMATOR, NODES, RECORDER

__all__ = ["PROBE_WAIT_S", "STACK_NODE_NAMES", "choose_domain", "domain_pool", "held_domains",
           "held_lock_fd", "hold_domain", "lock_path", "nodes_on_domain", "probe_wait",
           "release_domain"]

STACK_NODE_NAMES = (*NODES, ESTIMATOR, RECORDER)
#: Default discovery time of a probe [s]: a running participant announces itself every 3 s
#: (one answering a new participant at once was seen within 0.4-1.3 s on a loaded machine).
PROBE_WAIT_S = 3.5

#: Domain -> file descriptor of the lock this process holds on it.
_HELD: dict[int, int] = {}


def lock_path(domain: int) -> Path:
    """The lock file of ``domain`` (``$FLEXARM_LOCK_DIR`` or the temporary directory's
    ``flexarm-domains``)."""
    base = os.environ.get("FLEXARM_LOCK_DIR") or os.path.join(tempfile.gettempdir(),
                                                                "flexarm-domains")
    return Path(base) / f"{int(domain)}.lock"


def hold_domain(domain: int) -> bool:
    """Take the lock on ``domain`` for this process (and the children it passes
    :func:`held_lock_fd` to); False if another run holds it. Holding it already: True.

    Raises
    ------
    OSError
        The lock directory cannot be created or the lock file opened.
    """
    domain = int(domain)
    if domain in _HELD:
        return True
    path = lock_path(domain)
    if not path.parent.is_dir():
        path.parent.mkdir(parents=True, exist_ok=True)
        try:  # shared by every user of the machine, as /tmp itself
            path.parent.chmod(0o1777)
        except OSError:
            pass
    try:  # open first: O_CREAT on another user's file in a sticky directory is refused
        fd = os.open(path, os.O_RDONLY)  # where fs.protected_regular is set
    except FileNotFoundError:
        fd = os.open(path, os.O_RDONLY | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        return False
    except BaseException:
        os.close(fd)
        raise
    _HELD[domain] = fd
    return True


def held_lock_fd(domain: int) -> int | None:
    """The descriptor of the lock this process holds on ``domain`` (None if it holds none):
    pass it to a child (``pass_fds``) so the lock lives as long as the child."""
    return _HELD.get(int(domain))


def held_domains() -> frozenset[int]:
    """The domains whose lock this process holds."""
    return frozenset(_HELD)


def release_domain(domain: int) -> None:
    """Give up this process's lock on ``domain`` (children that inherited it keep it)."""
    fd = _HELD.pop(int(domain), None)
    if fd is not None:
        os.close(fd)

_PROBE = r"""
import sys, time
import rclpy
from rclpy.context import Context
ctx = Context()
rclpy.init(context=ctx)
node = rclpy.create_node("_flexarm_domain_probe", context=ctx)
end = time.monotonic() + float(sys.argv[1])
names = set()
while time.monotonic() < end:
    names |= {n for n, _ in node.get_node_names_and_namespaces()}
    time.sleep(0.05)
names.discard("_flexarm_domain_probe")
print("\n".join(sorted(names)))
node.destroy_node()
rclpy.try_shutdown(context=ctx)
"""


def nodes_on_domain(domain: int, wait: float = PROBE_WAIT_S) -> list[str]:
    """Names of the nodes discovered on ``domain`` within ``wait`` seconds.

    Runs in a subprocess: the domain id of a context is fixed when rclpy starts DDS.
    """
    env = dict(os.environ, ROS_DOMAIN_ID=str(int(domain)))
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    out = subprocess.run([sys.executable, "-c", _PROBE, str(wait)], env=env,
                         capture_output=True, text=True, timeout=60 + wait)
    if out.returncode != 0:
        raise RuntimeError(f"domain probe failed: {out.stderr.strip().splitlines()[-1:]}")
    return [n for n in out.stdout.split() if n]


def domain_pool(spec: str | None) -> list[int]:
    """The domains a run may pick: 1..100, or ``spec`` (``"lo-hi"`` or ``"a,b,c"``).

    Raises
    ------
    ValueError
        A ``spec`` that is not such a list of domains in 0..232 (the message names
        ``FLEXARM_DOMAINS``).
    """
    if spec in (None, ""):
        return list(range(1, 101))
    try:
        pool = []
        for part in spec.split(","):
            lo, sep, hi = part.strip().partition("-")
            pool.extend(range(int(lo), int(hi) + 1) if sep else [int(lo)])
    except ValueError:
        pool = []
    if not pool or not all(0 <= d <= 232 for d in pool):
        raise ValueError(f"FLEXARM_DOMAINS: expected 'lo-hi' or 'a,b,...' with domains in "
                         f"0..232, got {spec!r}")
    return sorted(set(pool))


def probe_wait(wait: float | None = None) -> float:
    """The discovery time of a probe [s]: ``wait``, else ``$FLEXARM_DOMAIN_WAIT``, else
    :data:`PROBE_WAIT_S`.

    Raises
    ------
    ValueError
        ``FLEXARM_DOMAIN_WAIT`` that is not a number > 0 (the message names it).
    """
    if wait is not None:
        return float(wait)
    text = os.environ.get("FLEXARM_DOMAIN_WAIT")
    if text in (None, ""):
        return PROBE_WAIT_S
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not value > 0 or not math.isfinite(value):
        raise ValueError(f"FLEXARM_DOMAIN_WAIT: expected a discovery time > 0 [s], got "
                         f"{text!r}")
    return value


def _probe_locked(domain: int, wait: float, held: bool) -> list[str]:
    """:func:`nodes_on_domain` of a domain whose lock this process holds; a probe that fails
    gives the lock back unless it was ``held`` before the caller took it."""
    try:
        return nodes_on_domain(domain, wait)
    except BaseException:
        if not held:
            release_domain(domain)
        raise


def choose_domain(requested: str | None = None, wait: float | None = None,
                  tries: int = 8, allow=()) -> int:
    """The domain for a run (see the module docstring); this process holds its lock
    (:func:`hold_domain`) on return, until :func:`release_domain` or its exit.

    Parameters
    ----------
    requested : str, optional
        The domain asked for (``ROS_DOMAIN_ID``); None or "": pick one from the pool.
    wait : float, optional
        Discovery time of each probe [s] (default :func:`probe_wait`).
    tries : int
        Random domains of the pool to try.
    allow : sequence of str
        Node names a requested domain may hold (an external arm's driver, whatever its
        name).

    Raises
    ------
    ValueError
        A requested domain that is not 0..232, that another run holds the lock of, or that
        already holds stack nodes; or no free domain found.
    """
    wait = probe_wait(wait)
    if requested not in (None, ""):
        try:
            domain = int(requested)
        except ValueError:
            raise ValueError(f"ROS_DOMAIN_ID: expected an integer 0..232, got "
                             f"{requested!r}") from None
        if not 0 <= domain <= 232:
            raise ValueError(f"ROS_DOMAIN_ID: expected 0..232, got {domain}")
        held = domain in _HELD
        if not hold_domain(domain):
            raise ValueError(f"domain {domain} is in use by another flexarm run on this "
                             f"machine (it holds {lock_path(domain)}); pick another "
                             "ROS_DOMAIN_ID or unset it")
        allowed = {str(a).lstrip("/") for a in allow}
        taken = sorted((set(_probe_locked(domain, wait, held)) & set(STACK_NODE_NAMES))
                       - allowed)
        if taken:
            if not held:
                release_domain(domain)
            raise ValueError(f"domain {domain} already has stack nodes ({', '.join(taken)}): "
                             "another run is using it; pick another ROS_DOMAIN_ID or unset "
                             "it")
        return domain
    pool = domain_pool(os.environ.get("FLEXARM_DOMAINS"))
    free = [d for d in pool if d not in _HELD]
    candidates = random.sample(free, k=min(int(tries), len(free)))
    locked, busy = [], []
    for domain in candidates:
        if not hold_domain(domain):
            locked.append(domain)
            continue
        if not _probe_locked(domain, wait, False):
            return domain
        busy.append(domain)
        release_domain(domain)
    why = [f"{what}: {ds}" for what, ds in (("locked by another flexarm run", locked),
                                             ("with participants", busy)) if ds]
    raise ValueError(f"no free ROS domain among {candidates} ({'; '.join(why) or 'none'})")


def main(argv=None) -> int:
    """Print the chosen domain id (exit 0) or one error line (exit 2)."""
    ap = argparse.ArgumentParser(prog="python -m flex_bringup.domain", description=__doc__)
    ap.add_argument("--wait", type=float, default=None, help="discovery time per probe [s] "
                    "(default $FLEXARM_DOMAIN_WAIT, else 3.5: a process announces itself "
                    "every 3 s)")
    ap.add_argument("--tries", type=int, default=8, help="random domains to probe")
    ap.add_argument("--allow", action="append", default=[], metavar="NODE",
                    help="a node the requested domain may hold (an external arm's driver)")
    ap.add_argument("--lock-path", action="store_true", help="also print the domain's lock "
                    "file (the caller takes it: this process's lock ends with it)")
    a = ap.parse_args(argv)
    try:
        domain = choose_domain(os.environ.get("ROS_DOMAIN_ID"), a.wait, a.tries, a.allow)
        print(domain)
        if a.lock_path:
            print(lock_path(domain))
    except (ValueError, RuntimeError, OSError, subprocess.TimeoutExpired) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
