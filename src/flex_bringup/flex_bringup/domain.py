"""Pick a ROS domain for a run, or check one: no two stacks on one domain.

Two stacks on one domain see each other's topics: one deadlocked at step 0 while the other
"succeeded" with thousands of stale commands, and both bags mixed the two. Before it starts
anything, the run script asks :func:`choose_domain`:

* with ``ROS_DOMAIN_ID`` set, the domain must hold no node with a stack name (plant,
  trajectory, slow_controller, fast_controller, torque_summer, recorder, composed/chained
  stack); else the run is refused with one line;
* without it, random domains in 1..100 are probed (discovery for ``wait`` seconds, 3.5 by
  default: a running process announces itself every 3 s) until one has no participant.
  ``FLEXARM_DOMAINS`` (``lo-hi`` or a comma list, in 0..232) narrows that pool: the test
  set-up gives each pytest worker its own, so a run started by one test never lands on
  the domain of another worker's nodes between two of its probes.

``python -m flex_bringup.domain [--wait S] [--tries N]`` prints the domain id on stdout, or
one line on stderr and exit code 2.
"""

from __future__ import annotations

import argparse
import os
import random
import subprocess
import sys

from flex_msgs_util.names import NODES, RECORDER

__all__ = ["STACK_NODE_NAMES", "choose_domain", "domain_pool", "nodes_on_domain"]

STACK_NODE_NAMES = (*NODES, RECORDER)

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


def nodes_on_domain(domain: int, wait: float = 3.5) -> list[str]:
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


def choose_domain(requested: str | None = None, wait: float = 3.5, tries: int = 8) -> int:
    """The domain for a run (see the module docstring).

    Raises
    ------
    ValueError
        A requested domain that is not 0..232, or that already holds stack nodes; or no
        free domain found.
    """
    if requested not in (None, ""):
        try:
            domain = int(requested)
        except ValueError:
            raise ValueError(f"ROS_DOMAIN_ID: expected an integer 0..232, got "
                             f"{requested!r}") from None
        if not 0 <= domain <= 232:
            raise ValueError(f"ROS_DOMAIN_ID: expected 0..232, got {domain}")
        taken = sorted(set(nodes_on_domain(domain, wait)) & set(STACK_NODE_NAMES))
        if taken:
            raise ValueError(f"domain {domain} already has stack nodes ({', '.join(taken)}): "
                             "another run is using it; pick another ROS_DOMAIN_ID or unset "
                             "it")
        return domain
    pool = domain_pool(os.environ.get("FLEXARM_DOMAINS"))
    candidates = random.sample(pool, k=min(int(tries), len(pool)))
    for domain in candidates:
        if not nodes_on_domain(domain, wait):
            return domain
    raise ValueError(f"no free ROS domain among {candidates} (each has participants)")


def main(argv=None) -> int:
    """Print the chosen domain id (exit 0) or one error line (exit 2)."""
    ap = argparse.ArgumentParser(prog="python -m flex_bringup.domain", description=__doc__)
    ap.add_argument("--wait", type=float, default=3.5, help="discovery time per probe [s] "
                    "(a process announces itself every 3 s)")
    ap.add_argument("--tries", type=int, default=8, help="random domains to probe")
    a = ap.parse_args(argv)
    try:
        print(choose_domain(os.environ.get("ROS_DOMAIN_ID"), a.wait, a.tries))
    except (ValueError, RuntimeError, subprocess.TimeoutExpired) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
