"""Playback: :func:`play` republishes a bag's serialized messages with their timing."""

from __future__ import annotations

import math
import os
import time
import warnings

from ..msgs import get_message_class
from .errors import BagError
from .qos import adapt_qos, qos_profiles_from_yaml
from .reader import BagReader

#: Shortest wall time [s] between two calls of play's ``progress`` callback.
PROGRESS_PERIOD_S = 0.1


def _check_seconds(value, name, allow_none=False):
    if value is None and allow_none:
        return None
    if (isinstance(value, bool) or not isinstance(value, int | float)
            or not (math.isfinite(value) and value >= 0)):
        what = "None or " if allow_none else ""
        raise BagError(f"{name} must be {what}a non-negative number of seconds, got {value!r}")
    return float(value)


def play(path, topics=None, rate=1.0, loop=False, clock=False, context=None,
         qos_by_topic=None, start_paused=False, *, node_name=None, expect_subscribers=0,
         subscriber_timeout=None, delay=0.0, progress=None, stop_event=None,
         clock_topic="/clock", wait_for_subscribers=None, ready=None, ready_timeout=None):
    """Republish a bag's serialized messages with their recorded relative timing.

    Parameters
    ----------
    path : str or os.PathLike
        Bag directory or ``.mcap`` file.
    topics : iterable of str, optional
        Subset of topics to publish (default all).
    rate : float, optional
        Playback speed factor (2 plays twice as fast).
    loop : bool, optional
        Start over at the end until ``stop_event`` is set or the context shuts down.
    clock : bool or float, optional
        ``True``: publish ``rosgraph_msgs/Clock`` with the recorded log time of each message
        just before it (sim time for a bag of the recorder's default ``log_time``). A number:
        publish the playback time at that frequency (Hz) instead. A recorded
        ``clock_topic`` is not republished while this is on.
    context : rclpy.context.Context, optional
        An initialised context; default: a private one, initialised and shut down here.
    qos_by_topic : mapping, optional
        topic -> QoSProfile (or offered_qos_profiles YAML) overriding the publisher QoS,
        which by default is :func:`adapt_qos` of the recorded offered profiles (depth 10).
    start_paused : bool, optional
        Wait for a call of the player's ``~/resume`` service (std_srvs/Trigger) before
        publishing; ``~/pause`` pauses again.
    node_name : str, optional
        Name of the player node.
    expect_subscribers : int, optional
        Before the first message, wait until every topic publisher (not the clock's) has at
        least this many matched subscriptions (messages sent before discovery completes
        are otherwise lost). 0: do not wait.
    subscriber_timeout : float, optional
        Give up waiting for ``expect_subscribers`` after this many seconds (TimeoutError);
        None waits until ``stop_event`` or shutdown.
    delay : float, optional
        Seconds to wait (spinning) after that and before the first message.
    progress : callable, optional
        ``progress(done, total)``: messages published so far in this pass and the number
        in the pass; called at most every :data:`PROGRESS_PERIOD_S` of wall time and once at
        the end of each pass (``done == total``).
    stop_event : threading.Event, optional
        Set it to stop playback.
    clock_topic : str, optional
    ready : callable, optional
        ``ready() -> bool``: after the subscribers and before ``delay``, wait (spinning)
        until it is true, e.g. until a Foxglove client watches (the bridge of ``flexarm
        bag play --foxglove``); at most ``ready_timeout`` seconds (None: until
        ``stop_event`` or shutdown), then play anyway.
    ready_timeout : float, optional
    wait_for_subscribers : float, optional
        Deprecated (DeprecationWarning), the former form: up to this many seconds, wait for
        one subscriber per topic, then play anyway. Use ``expect_subscribers`` and
        ``subscriber_timeout``.

    Returns
    -------
    dict
        Messages published per topic (``clock_topic`` included when clock is on).

    Raises
    ------
    BagError
        A bad argument value or an unknown topic; FileNotFoundError/BagError for a bad
        path (as :class:`BagReader`).
    TimeoutError
        ``subscriber_timeout`` passed with too few subscribers (the text names the topic).
    """
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from ..msgs import ns_to_stamp, tool_node

    if isinstance(rate, bool) or not isinstance(rate, int | float) or not (
            math.isfinite(rate) and rate > 0):
        raise BagError(f"rate must be a positive finite number, got {rate!r}")
    clock_hz = None
    if clock is True:
        per_message_clock = True
    elif clock is False or clock is None:
        per_message_clock = False
    elif isinstance(clock, int | float) and math.isfinite(clock) and clock > 0:
        per_message_clock, clock_hz = False, float(clock)
    else:
        raise BagError(f"clock must be a bool or a positive frequency in Hz, got {clock!r}")
    if (isinstance(expect_subscribers, bool) or not isinstance(expect_subscribers, int)
            or expect_subscribers < 0):
        raise BagError("expect_subscribers must be a non-negative integer, got "
                       f"{expect_subscribers!r}")
    subscriber_timeout = _check_seconds(subscriber_timeout, "subscriber_timeout", True)
    start_anyway = False  # on subscriber_timeout: raise (False) or play anyway (True)
    if wait_for_subscribers is not None:
        warnings.warn("play(wait_for_subscribers=...) is deprecated; use expect_subscribers= "
                      "and subscriber_timeout=", DeprecationWarning, stacklevel=2)
        seconds = _check_seconds(wait_for_subscribers, "wait_for_subscribers")
        if seconds > 0 and expect_subscribers == 0:
            expect_subscribers, subscriber_timeout, start_anyway = 1, seconds, True
    delay = _check_seconds(delay, "delay")
    ready_timeout = _check_seconds(ready_timeout, "ready_timeout", True)
    if ready is not None and not callable(ready):
        raise BagError(f"ready must be a callable () -> bool, got {ready!r}")
    if progress is not None and not callable(progress):
        raise BagError(f"progress must be a callable (done, total), got {progress!r}")
    use_clock = per_message_clock or clock_hz is not None

    reader = BagReader(path)
    chosen = reader._select(topics)
    selected = sorted(chosen) if chosen is not None else [t.name for t in reader.topics()]
    if use_clock:
        selected = [t for t in selected if t != clock_topic]
    total = reader.count(selected) if selected else 0

    counts = {t: 0 for t in selected}
    with tool_node(node_name or f"_flexarm_player_{os.getpid()}", context) as (
            context, node, executor):
        overrides = dict(qos_by_topic or {})
        publishers = {}
        for t in selected:
            qos = overrides.get(t)
            if qos is None:
                qos = adapt_qos(qos_profiles_from_yaml(reader.offered_qos_profiles(t)),
                                depth=10)
            elif isinstance(qos, str):
                qos = adapt_qos(qos_profiles_from_yaml(qos), depth=10)
            publishers[t] = node.create_publisher(get_message_class(reader.type_name(t)), t,
                                                  qos)
        clock_pub = None
        if use_clock:
            clock_pub = node.create_publisher(
                Clock, clock_topic, QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
            counts[clock_topic] = 0

        state = {"paused": bool(start_paused)}
        try:
            from std_srvs.srv import Trigger
        except ImportError:  # pragma: no cover - std_srvs ships with common_interfaces
            if start_paused:
                raise BagError("start_paused needs std_srvs (the ~/resume service)") from None
        else:
            def _set(paused):
                def cb(_request, response):
                    state["paused"] = paused
                    response.success = True
                    response.message = "paused" if paused else "playing"
                    return response
                return cb

            node.create_service(Trigger, "~/pause", _set(True))
            node.create_service(Trigger, "~/resume", _set(False))

        def stopped():
            return (stop_event is not None and stop_event.is_set()) or not context.ok()

        def lacking():
            return [(t, p.get_subscription_count()) for t, p in publishers.items()
                    if p.get_subscription_count() < expect_subscribers]

        waited_since = time.monotonic()
        while expect_subscribers and not stopped() and lacking():
            if (subscriber_timeout is not None
                    and time.monotonic() - waited_since >= subscriber_timeout):
                if start_anyway:
                    break
                topic, n = lacking()[0]
                raise TimeoutError(f"play: {topic} has {n} of {expect_subscribers} expected "
                                   f"subscriber(s) after {subscriber_timeout:g} s")
            executor.spin_once(timeout_sec=0.01)
        ready_end = None if ready_timeout is None else time.monotonic() + ready_timeout
        while (ready is not None and not stopped() and not ready()
               and (ready_end is None or time.monotonic() < ready_end)):
            executor.spin_once(timeout_sec=0.01)
        delay_end = time.monotonic() + delay
        while not stopped() and time.monotonic() < delay_end:
            executor.spin_once(timeout_sec=min(0.05, max(0.0, delay_end - time.monotonic())))

        def publish_clock(ns):
            clock_pub.publish(Clock(clock=ns_to_stamp(int(ns))))
            counts[clock_topic] += 1

        while True:
            wall0 = None
            bag0 = None
            last_clock = None
            next_tick = None
            paused_since = None
            last_progress = None
            done = 0
            for m in reader.messages(selected):
                if bag0 is None:
                    bag0 = m.log_time_ns
                while True:
                    if stopped():
                        return counts
                    if state["paused"]:
                        if paused_since is None:
                            paused_since = time.monotonic_ns()
                        executor.spin_once(timeout_sec=0.02)
                        continue
                    if paused_since is not None:
                        if wall0 is not None:
                            wall0 += time.monotonic_ns() - paused_since
                        paused_since = None
                    now = time.monotonic_ns()
                    if wall0 is None:
                        wall0 = now
                        next_tick = now
                    target = wall0 + (m.log_time_ns - bag0) / rate
                    if clock_hz is not None and now >= next_tick:
                        publish_clock(bag0 + (now - wall0) * rate)
                        next_tick += int(1e9 / clock_hz)
                    remaining = target - now
                    if remaining <= 0:
                        break
                    wake = remaining if clock_hz is None else min(remaining, next_tick - now)
                    executor.spin_once(timeout_sec=max(0.0, min(wake * 1e-9, 0.05)))
                if per_message_clock and m.log_time_ns != last_clock:
                    publish_clock(m.log_time_ns)
                    last_clock = m.log_time_ns
                publishers[m.topic].publish(m.data)
                counts[m.topic] += 1
                done += 1
                if progress is not None:
                    now_s = time.monotonic()
                    if last_progress is None or now_s - last_progress >= PROGRESS_PERIOD_S:
                        last_progress = now_s
                        progress(done, total)
                if done % 100 == 0:
                    executor.spin_once(timeout_sec=0.0)
            if progress is not None:
                progress(done, total)
            if not loop or bag0 is None:
                return counts
