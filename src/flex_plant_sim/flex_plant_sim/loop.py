"""The plant's loop, without ROS: timing modes, handshake, resend, watchdog, limits, envelope.

:class:`PlantLoop` owns everything the plant does between its simulator and its messages.
It is driven by plain calls with the time passed in (an injected clock, integer ns of a
steady clock), so it runs the same in the ROS node, in the chained real-time loop, in the
offline closed loop and in unit tests with a fake clock:

``on_graph(missing, now)``
    The start-up handshake: the node reports what is still missing from the graph (``[]``
    when everything is there); after ``start_delay`` of completeness the loop publishes
    state 0.
``on_command(stamp_ns, u, now, source)``
    A well-formed torque command [N m] stamped with the state it answers. Commands that
    answer no published state yet (``future``) or an older state than the newest accepted
    one (``stale``) are counted, never applied.
``tick(now)``
    Lockstep: resend the state when no answer came within ``resend_timeout``; end the run
    as *stalled* when none came within ``stall_timeout``. Realtime: one period: step the
    simulator by one control period with the newest accepted command held (zero-order
    hold), or zero torque when the watchdog has tripped, and publish the new state. The
    real-time clock starts with the first answer to state 0 (``first_answer``): until then
    ticks only resend state 0.
``on_fault(reason, source, now)``
    Another part of the stack left the envelope (e.g. the slow controller saw the tracking
    error beyond its bound): the run ends as *diverged*.

One time base: state k is stamped ``k * period_ns``; in realtime sim time advances one
period per tick, so a loop that cannot keep up runs slower than the wall clock (counted as
overruns, real-time factor < 1) but the state, the reference and every answer keep one
time.

Hardware style (``stamps='clock'``, realtime only): the loop behaves as a driver of a real
arm does. It starts once the graph is complete (the node's handshake: every reader matched, so
the bag holds every state; no wait for a first answer), stamps each state
with its clock (the injected time plus :attr:`PlantLoop.stamp_offset_ns`: the node's ROS
clock), steps the arm over the *measured* interval since the previous tick (the arm moves
in real time, whatever the timer did) and applies the newest command that arrived (a
command is fresh while it is younger than the watchdog timeout; no acceptance by stamp).
It can add period jitter (:meth:`PlantLoop.next_period_ns`), drop states (stepped, not
published) and repeat them (published twice), seeded, so that the stack's handling of a
misbehaving driver can be tested end to end.

Every applied torque passes the motor limits (saturation at ``torque_max``, slew
rate ``torque_rate_max``); a watchdog trip cuts the torque to zero at once (safe torque
off) and it resumes through the slew-rate limit, without a jump.

The loop talks back through a *sink* with ``publish_state(k, stamp_ns, x, u_applied,
resend)``, ``finished(outcome, cause)`` and ``log(level, text)`` (and optionally
``explain_stall() -> str``).
"""

from __future__ import annotations

import collections
import dataclasses
import math

import numpy as np

from flex_msgs_util.stats import DurationStats

from .envelope import Envelope

__all__ = ["OUTCOMES", "LoopConfig", "PlantLoop"]

#: How a run can end (``waiting``/``running`` while it has not).
OUTCOMES = ("finished", "diverged", "stalled", "stopped")


@dataclasses.dataclass(frozen=True)
class LoopConfig:
    """Configuration of :class:`PlantLoop` (times in integer ns of the injected clock).

    Attributes
    ----------
    mode : {'lockstep', 'realtime'}
    period_ns : int
        Control period [ns].
    steps : int or None
        Periods to run: states 0..steps are published (None: forever).
    resend_timeout_ns : int
        Lockstep: publish the state again after this long without an answer.
    stall_timeout_ns : int
        Lockstep: end the run as stalled after this long without an answer (0: never).
    startup_timeout_ns : int
        ... for the answer to state 0, at least this long (the last matches of discovery
        may complete after the handshake on a loaded machine; resends carry it over).
    watchdog_timeout_ns : int
        Realtime: zero torque after this long without a fresh command.
    start_delay_ns : int
        Wait this long after the handshake is complete before state 0.
    first_answer : bool
        Realtime: the clock starts with the first command answering state 0 (state 0 is
        resent meanwhile, and a missing answer ends the run as stalled after
        ``startup_timeout_ns``). A graph whose edges all exist may still not carry data:
        discovery's last matches and each process's first call into its compiled kernels
        (0.5-0.7 s, measured) delayed the first answers of a separate stack by 0.4-1.4 s,
        and the arm, unpowered meanwhile, left its envelope when control arrived. False:
        tick from state 0 at once (the watchdog holds zero torque until commands come).
    torque_max : float
        Motor torque limit per joint [N m] (saturation).
    torque_rate_max : float
        Motor torque slew-rate limit per joint [N m/s].
    envelope : Envelope
        Where the run must stay.
    stamps : {'sim', 'clock'}
        ``sim``: state k stamped ``k * period_ns``; ``clock``: hardware style (module
        docstring; realtime only).
    jitter : float
        Hardware style: each period is ``period_ns * (1 + U(-jitter, jitter))`` [-].
    drop_rate, repeat_rate : float
        Hardware style: the share of states not published, and published twice [-].
    seed : int
        Seed of the jitter, drops and repeats.
    """

    mode: str = "lockstep"
    period_ns: int = 1_000_000
    steps: int | None = None
    resend_timeout_ns: int = 500_000_000
    stall_timeout_ns: int = 5_000_000_000
    startup_timeout_ns: int = 30_000_000_000
    watchdog_timeout_ns: int = 100_000_000
    start_delay_ns: int = 0
    first_answer: bool = True
    torque_max: float = math.inf
    torque_rate_max: float = math.inf
    envelope: Envelope = Envelope()
    stamps: str = "sim"
    jitter: float = 0.0
    drop_rate: float = 0.0
    repeat_rate: float = 0.0
    seed: int = 0

    def __post_init__(self):
        if self.mode not in ("lockstep", "realtime"):
            raise ValueError(f"mode: expected 'lockstep' or 'realtime', got {self.mode!r}")
        if self.stamps not in ("sim", "clock"):
            raise ValueError(f"stamps: expected 'sim' or 'clock', got {self.stamps!r}")
        if self.stamps == "clock" and self.mode != "realtime":
            raise ValueError("stamps: 'clock' (a driver's stamps) needs mode 'realtime', got "
                             f"{self.mode!r}")
        for name, hi in (("jitter", 0.9), ("drop_rate", 0.5), ("repeat_rate", 0.5)):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0.0 <= v <= hi):
                raise ValueError(f"{name}: expected a value in [0, {hi:g}], got {v!r}")
        if int(self.period_ns) <= 0:
            raise ValueError(f"period_ns: expected > 0, got {self.period_ns!r}")
        if self.steps is not None and int(self.steps) < 0:
            raise ValueError(f"steps: expected >= 0 or None, got {self.steps!r}")
        for name in ("torque_max", "torque_rate_max"):
            v = getattr(self, name)
            if not v > 0:
                raise ValueError(f"{name}: expected > 0, got {v!r}")


class PlantLoop:
    """The plant's loop around a simulator (see the module docstring).

    Parameters
    ----------
    sim : flex_plant_sim.sim.Simulator
        The plant; stepped with ``sim.step(u, dt)``; its own ``torque_limit`` should be
        None (the loop applies the motor limits).
    config : LoopConfig
    sink : object
        ``publish_state``, ``finished``, ``log`` (and optionally ``explain_stall``).
    """

    def __init__(self, sim, config: LoopConfig, sink):
        self.sim = sim
        self.cfg = config
        self.sink = sink
        self.lockstep = config.mode == "lockstep"
        self.period_ns = int(config.period_ns)
        self.dt = self.period_ns * 1e-9
        self.modes = sim.model.m
        self.status = "waiting"
        self.cause = ""
        self.t_event_s = math.nan
        self.k = 0
        self.counts = collections.Counter()
        self.u_applied = np.zeros(2)
        self._answered = False
        self._last_pub_ns = None
        self._state_since_ns = None
        self._pub_wall = collections.OrderedDict()
        self._ready_since = None
        self._waiting = (None, -math.inf)
        self._cmd = None  # (u, stamp_ns, wall ns) of the newest accepted command
        self._watchdog = True  # torque zeroed until the first fresh command
        self.t_start_ns = None
        self._armed = self.lockstep or not config.first_answer  # realtime: clock running
        self.t_end_ns = None
        self._last_tick = None
        self.latency = DurationStats()
        self.jitter = DurationStats()
        self.lag_counts = collections.Counter()  # realtime: periods by command lag
        self.slewed = False
        self._slewed_run = 0  # consecutive periods held by the slew-rate limit
        self.clock_stamps = config.stamps == "clock"
        if self.clock_stamps:
            self._armed = True  # a driver: the clock runs from its start
        #: Hardware style: stamp = injected time + this (the sink sets its ROS clock's).
        self.stamp_offset_ns = 0
        self._stamp = 0  # hardware style: stamp of the newest published state
        self.t_sim = 0.0  # sim time [s] (hardware style: the sum of the measured intervals)
        #: Hardware style: t_sim [s] when the first command arrived (None before). A driver
        #: publishes from its start; the stack answers once it is up, and the run's duration
        #: counts from there (the states before it, at rest, are not part of the motion).
        self.t_first_command = None
        self._rng = np.random.default_rng(config.seed)

    # ------------------------------------------------------------------ state
    @property
    def stamp_ns(self) -> int:
        """Stamp of the newest published state [ns]."""
        return self._stamp if self.clock_stamps else self.k * self.period_ns

    def next_period_ns(self) -> int:
        """Hardware style: the next timer period, ``period_ns`` with the configured jitter."""
        j = self.cfg.jitter
        if not j:
            return self.period_ns
        return max(1, int(round(self.period_ns * (1.0 + self._rng.uniform(-j, j)))))

    @property
    def running(self) -> bool:
        """True between state 0 and the end of the run."""
        return self.status == "running"

    @property
    def ended(self) -> bool:
        """True once the run ended (any outcome)."""
        return self.status in OUTCOMES

    # ------------------------------------------------------------------ start
    def on_graph(self, missing, now_ns: int) -> None:
        """Handshake: ``missing`` lists what the graph still lacks (empty: complete)."""
        if self.status != "waiting":
            return
        if missing:
            self._ready_since = None
            text = "; ".join(missing)
            last_text, last_ns = self._waiting
            if text != last_text and now_ns - last_ns > 5e9 or last_text is None:
                self.sink.log("info", f"waiting for {text}")
                self._waiting = (text, now_ns)
            return
        if self._ready_since is None:
            self._ready_since = now_ns
        if now_ns - self._ready_since >= self.cfg.start_delay_ns:
            self.start(now_ns)

    def start(self, now_ns: int) -> None:
        """Publish state 0 and run (lockstep: wait for its answer; realtime: tick)."""
        if self.status != "waiting":
            return
        self.status = "running"
        self.t_start_ns = now_ns
        if self.clock_stamps:
            self._stamp = now_ns + self.stamp_offset_ns
        if self._armed:
            self.sink.log("info", f"started ({self.cfg.mode}): publishing state 0")
        else:
            self.sink.log("info", "started (realtime): publishing state 0; the clock starts "
                          "with its first answer")
        self._publish(now_ns)
        if self.cfg.steps == 0 and not self.lockstep:
            self._end("finished", "", now_ns)

    # ------------------------------------------------------------------ commands
    def on_command(self, stamp_ns: int, u, now_ns: int, source: str = "") -> str:
        """Take one well-formed command; return ``'applied'`` (lockstep, stepped),
        ``'accepted'`` (realtime, held for the next tick), ``'final'`` (the answer to the
        last state), ``'stale'``, ``'future'`` or ``'ignored'`` (the run has ended)."""
        if self.ended:
            self.counts["after_end"] += 1
            return "ignored"
        current = self.stamp_ns
        if self.status == "waiting" or stamp_ns > current:
            self.counts["future"] += 1
            return "future"
        u = np.asarray(u, dtype=float)
        if self.lockstep:
            if stamp_ns != current or self._answered:
                self.counts["stale"] += 1
                return "stale"
            self._answered = True
            self._latency(stamp_ns, now_ns)
            if self.cfg.steps is not None and self.k >= self.cfg.steps:
                self._end("finished", "", now_ns)
                return "final"
            self._advance(u, now_ns)
            return "applied"
        if self.clock_stamps:  # a driver applies the newest command that arrived
            if self.t_first_command is None:
                self.t_first_command = self.t_sim
                self.sink.log("info", f"first command after {self.t_sim:.3f} s of states: "
                              "the run's duration counts from here")
            self._cmd = (u, stamp_ns, now_ns)
            self._latency(stamp_ns, now_ns)
            return "accepted"
        if self._cmd is not None and stamp_ns < self._cmd[1]:
            self.counts["stale"] += 1
            return "stale"
        self._cmd = (u, stamp_ns, now_ns)
        if self._armed:
            self._latency(stamp_ns, now_ns)
        else:  # the answer to state 0: the chain carries data, start the clock; its wait
            self._pub_wall.pop(stamp_ns, None)  # is start-up, not command latency
            self._armed = True
            waited = (now_ns - self.t_start_ns) * 1e-9
            self.t_start_ns = now_ns
            self.sink.log("info", f"first answer to state 0 after {waited:.3f} s: the "
                          "real-time clock starts")
        return "accepted"

    def _latency(self, stamp_ns, now_ns):
        sent = self._pub_wall.pop(stamp_ns, None)
        if sent is not None:
            self.latency.add(now_ns - sent)

    def on_fault(self, reason: str, source: str, now_ns: int) -> None:
        """End the run as diverged: ``source`` reported leaving the envelope."""
        if self.running:
            self._end("diverged", f"{source}: {reason}" if source else reason, now_ns)

    def stop(self, now_ns: int, cause: str = "stopped before the end") -> None:
        """End the run early (a signal, the user)."""
        if not self.ended:
            self._end("stopped", cause, now_ns)

    # ------------------------------------------------------------------ time
    def tick(self, now_ns: int) -> None:
        """Lockstep: resend/stall supervision. Realtime: one control period."""
        if not self.running:
            return
        if self.lockstep:
            if self._answered:
                return
            if now_ns - self._last_pub_ns >= self.cfg.resend_timeout_ns:
                self.counts["resends"] += 1
                self.sink.log("warning", f"no answer to state {self.k} (t = "
                              f"{self.k * self.dt:.3f} s) within "
                              f"{self.cfg.resend_timeout_ns * 1e-9:g} s: publishing it again")
                self._publish(now_ns, resend=True)
            stall = self.cfg.stall_timeout_ns
            if stall and self.k == 0:  # start-up: discovery may still be completing
                stall = max(stall, self.cfg.startup_timeout_ns)
            if stall and now_ns - self._state_since_ns >= stall:
                self._stall(f"no command answering state {self.k} (t = "
                            f"{self.k * self.dt:.3f} s) within {stall * 1e-9:g} s", now_ns)
            return
        if not self._armed:
            self._wait_first_answer(now_ns)
            return
        interval = None
        if self._last_tick is not None:
            interval = now_ns - self._last_tick
            self.jitter.add(abs(interval - self.period_ns))
            if interval > 1.5 * self.period_ns and not self.cfg.jitter:
                self.counts["overruns"] += 1
                self.counts["missed_periods"] += int(round(interval / self.period_ns)) - 1
        self._last_tick = now_ns
        cmd = self._cmd
        # Fresh: it answers the state stepped from (however long ago it came: a stalled
        # process stalls its sim time too), or it came within the watchdog timeout. A
        # driver (hardware style) knows only the second.
        fresh = cmd is not None and ((cmd[1] == self.stamp_ns and not self.clock_stamps)
                                     or now_ns - cmd[2] <= self.cfg.watchdog_timeout_ns)
        if fresh:
            u = cmd[0]
            lag = self._lag(cmd[1])
            self.lag_counts[min(int(lag), 10)] += 1
            if self._watchdog:
                self._watchdog = False
                if self.counts["watchdog_trips"]:
                    self.sink.log("info", "watchdog: commands resumed (through the rate "
                                  "limit)")
        else:
            u = None  # safe torque off: zero at once (the slew applies on the way back up)
            self.counts["watchdog_periods"] += 1
            self.lag_counts["none"] += 1
            if not self._watchdog:
                self._watchdog = True
                self.counts["watchdog_trips"] += 1
                self.sink.log("warning", "watchdog: torque zeroed (no fresh command for "
                              f"{self.cfg.watchdog_timeout_ns * 1e-9:g} s)")
        if self.clock_stamps:
            dt = self.dt if interval is None else interval * 1e-9
            self._advance(u, now_ns, dt=min(max(dt, 0.1 * self.dt), 10.0 * self.dt))
        else:
            self._advance(u, now_ns)

    def _lag(self, cmd_stamp_ns) -> int:
        """Periods between the state stepped from and the one the command answers."""
        if not self.clock_stamps:
            return (self.stamp_ns - cmd_stamp_ns) // self.period_ns
        back = 0  # hardware style: count the published states newer than the command's
        for s in reversed(self._pub_wall):
            if s <= cmd_stamp_ns:
                break
            back += 1
        return back

    def _wait_first_answer(self, now_ns):
        """Realtime before the first answer: resend state 0, stall after the start-up time."""
        if now_ns - self._last_pub_ns >= self.cfg.resend_timeout_ns:
            self.counts["resends"] += 1
            self._publish(now_ns, resend=True)
        wait = max(self.cfg.stall_timeout_ns, self.cfg.startup_timeout_ns)
        if wait and now_ns - self._state_since_ns >= wait:
            self._stall(f"no command answering state 0 within {wait * 1e-9:g} s", now_ns)

    def _stall(self, why, now_ns):
        """End the run as stalled, with the sink's account of who is silent."""
        explain = getattr(self.sink, "explain_stall", None)
        detail = explain() if explain is not None else ""
        self._end("stalled", why + (f": {detail}" if detail else ""), now_ns)

    @property
    def watchdog_active(self) -> bool:
        """Realtime: True while the torque is zeroed for want of fresh commands."""
        return (not self.lockstep) and self._watchdog

    # ------------------------------------------------------------------ stepping
    def limit(self, u_cmd) -> np.ndarray:
        """The torque the motors apply for a command [N m]: saturated at ``torque_max``,
        slewed at ``torque_rate_max`` from the torque applied last (``slewed`` is then
        True)."""
        lim, du = self.cfg.torque_max, self.cfg.torque_rate_max * self.dt
        out = np.empty(2)
        self.slewed = False
        for i in (0, 1):  # Python floats: cheaper than numpy's clip for two values
            u = min(max(float(u_cmd[i]), -lim), lim)
            prev = float(self.u_applied[i])
            step = min(max(u - prev, -du), du)
            self.slewed |= step != u - prev
            out[i] = prev + step
        return out

    def _advance(self, u_cmd, now_ns, dt=None):
        if u_cmd is None:
            u = np.zeros(2)
        else:
            reason = self.cfg.envelope.check_torque(u_cmd)
            if reason:
                self._end("diverged", reason, now_ns)
                return
            u = self.limit(u_cmd)
            env = self.cfg.envelope
            self._slewed_run = self._slewed_run + 1 if self.slewed else 0
            self.counts["slew_limited"] += int(self.slewed)
            self.counts["limited"] += 1
            if env.stop_on_saturation and self._slewed_run * self.dt >= env.slew_limited_s:
                self._end("diverged", f"torque held by the {self.cfg.torque_rate_max:g} N m/s "
                          f"slew-rate limit for {env.slew_limited_s:g} s (the loop is "
                          "bounded only by the actuator)", now_ns)
                return
        h = self.dt if dt is None else dt
        try:
            with np.errstate(over="ignore", invalid="ignore"):
                if dt is None:
                    x = self.sim.step(u, h)
                else:  # hardware style: the measured interval, with enough RK4 substeps
                    keep = self.sim.substeps
                    self.sim.substeps = max(keep, self.sim.min_substeps(h))
                    try:
                        x = self.sim.step(u, h)
                    finally:
                        self.sim.substeps = keep
        except (FloatingPointError, np.linalg.LinAlgError, ValueError) as exc:
            self._end("diverged", f"simulation: {exc}", now_ns)
            return
        self.u_applied = u
        self.k += 1
        self.t_sim += h
        self.counts["steps"] += 1
        reason = self.cfg.envelope.check_state(x, self.modes, self.sim.tip_deflections(x))
        if self.clock_stamps:
            self._stamp = now_ns + self.stamp_offset_ns
            if self._rng.random() < self.cfg.drop_rate:
                self.counts["dropped"] += 1  # stepped, not published
            else:
                self._publish(now_ns)
                if self._rng.random() < self.cfg.repeat_rate:
                    self.counts["repeated"] += 1
                    self._publish(now_ns, resend=True)
        else:
            self._publish(now_ns)
        if reason:
            self._end("diverged", reason, now_ns)
        elif not self.lockstep and self.cfg.steps is not None and self._ended_by_time():
            self._end("finished", "", now_ns)

    def _ended_by_time(self) -> bool:
        """Realtime: the run's duration is reached (hardware style: in sim time, the sum
        of the measured intervals, from the first command; else in periods)."""
        if self.clock_stamps:
            return (self.t_sim - (self.t_first_command or 0.0)
                    >= self.cfg.steps * self.dt - 0.5 * self.dt)
        return self.k >= self.cfg.steps

    def _publish(self, now_ns, resend=False):
        self._last_pub_ns = now_ns
        if not resend:
            self._answered = False
            self._state_since_ns = now_ns
            self._pub_wall[self.stamp_ns] = now_ns
            while len(self._pub_wall) > 64:
                self._pub_wall.popitem(last=False)
        self.counts["published"] += 1
        self.sink.publish_state(self.k, self.stamp_ns, self.sim.x, self.u_applied, resend)

    def _end(self, outcome, cause, now_ns):
        if self.ended:
            return
        self.status = outcome
        self.cause = cause
        self.t_event_s = self.t_sim if self.clock_stamps else self.k * self.dt
        self.t_end_ns = now_ns
        if outcome != "finished":
            self.u_applied = np.zeros(2)  # safe stop: no torque
        self.sink.finished(outcome, cause)

    # ------------------------------------------------------------------ report
    def summary_line(self, now_ns: int | None = None) -> str:
        """One log line: the outcome (time and cause) and the run's statistics."""
        s = self.summary(now_ns)
        lat = s["latency_ms"]
        head = f"experiment {s['outcome']}"
        if s["cause"]:
            head += f" at t = {s['t_event_s']:.3f} s: {s['cause']}"
        return (f"{head}; {s['steps']} steps, sim {s['sim_time_s']:.3f} s in "
                f"{s['wall_s']:.2f} s wall (rtf {s['rtf']:.3f}); latency p50 {lat['p50']:.3f} "
                f"ms, p99 {lat['p99']:.3f} ms; stale {s['stale']}, future {s['future']}, "
                f"resends {s['resends']}, overruns {s['overruns']}, watchdog trips "
                f"{s['watchdog_trips']}")

    def summary(self, now_ns: int | None = None) -> dict:
        """Run statistics: outcome and cause, steps, sim and wall time, real-time factor,
        counters, latency and jitter percentiles [ms], command lag shares (realtime)."""
        end = self.t_end_ns if self.t_end_ns is not None else now_ns
        wall = ((end - self.t_start_ns) * 1e-9 if self.t_start_ns is not None
                and end is not None else math.nan)
        sim_t = self.t_sim if self.clock_stamps else self.k * self.dt
        periods = sum(self.lag_counts.values())
        lag0 = self.lag_counts.get(0, 0)
        lag1 = self.lag_counts.get(1, 0)
        c = self.counts
        return {
            "mode": self.cfg.mode, "outcome": self.status, "cause": self.cause,
            "t_event_s": self.t_event_s, "steps": self.k, "sim_time_s": sim_t,
            "wall_s": wall, "rtf": sim_t / wall if wall and wall > 0 else math.nan,
            "steps_per_s": self.k / wall if wall and wall > 0 else math.nan,
            "published": c["published"], "resends": c["resends"], "stale": c["stale"],
            "future": c["future"], "after_end": c["after_end"],
            "stamps": self.cfg.stamps, "dropped": c["dropped"], "repeated": c["repeated"],
            "first_command_s": self.t_first_command,
            "watchdog_trips": c["watchdog_trips"], "watchdog_periods": c["watchdog_periods"],
            "overruns": c["overruns"], "missed_periods": c["missed_periods"],
            "slew_limited_fraction": (c["slew_limited"] / c["limited"] if c["limited"]
                                      else 0.0),
            "on_time": lag0 / periods if periods else math.nan,
            "within_two": (lag0 + lag1) / periods if periods else math.nan,
            "latency_ms": self.latency.summary_ms(), "jitter_ms": self.jitter.summary_ms(),
        }
