"""The ``chained`` deployment: one real-time loop calls the cores in sequence (ros2_control).

The five node classes are built with ``chained=True``: they keep their parameters,
diagnostics and publishers but create no control-path subscriptions. One loop thread runs,
per period, plant → reference → slow → fast → sum: the plant through its
:class:`~flex_plant_sim.loop.PlantLoop`, the chain in ONE compiled call
(:class:`flex_chain.compiled.CompiledChain`, the kernels the nodes' own ``step``
methods run; the Python :class:`~flex_chain.chain.ControlChain` over those methods when
numba is missing), so the command answering state k is applied over period k, as in
lockstep. The loop only queues what it computed: one *record* per period (the states, the
reference, ū, u_f, u).

The records are the single source of two sinks, both on the executor thread:

* **the bag** (when the stack records: a :class:`~flex_msgs_util.recorder_node.
  RecorderNode` in this process, as rosbag2's recorder composed with the nodes it
  records): every message of every record, the five control topics and ``/clock``,
  ``tip``, ``link1_tip``, ``arm_markers`` at their rates, written in the recorder's layout
  with sim-time log times (:meth:`RecorderNode.write_injected`); never dropped. The
  recorder records the rest of the graph (diagnostics) as usual;
* **DDS**: the control topics at the plant's ``publish_rate`` (as joint_state_broadcaster
  beside a 1 kHz controller manager; 0 = every period in lockstep and in realtime
  :data:`REALTIME_PUBLISH_RATE_FIFO` when the loop got SCHED_FIFO, else
  :data:`REALTIME_PUBLISH_RATE`), the monitoring topics at their own rates. In
  realtime a publisher side more than :data:`REALTIME_BACKLOG` periods behind the loop
  sends nothing for the periods it catches up on (counted as ``publish_dropped``,
  realtime_tools' RealtimePublisher drops rather than blocks); in lockstep nothing is
  dropped and the loop waits while :data:`QUEUE_PERIODS` periods are unsent.

The loop thread can run under SCHED_FIFO and be pinned to a CPU (``rt_priority``, ``cpu``
parameters of the plant), with ``sys.setswitchinterval`` lowered so that the GIL passes
between the loop and the publisher within ~0.1 ms.
"""

from __future__ import annotations

import collections
import json
import sys
import threading
import time

import numpy as np
import rclpy

from flex_chain import kernels_layout as _L
from flex_chain.chain import ChainFault, ControlChain
from flex_msgs_util.bag.cdr import serialize
from flex_msgs_util.msgs import get_message_class
from flex_msgs_util.names import ESTIMATOR, NODES, RECORDER
from flex_msgs_util.node import apply_realtime, make_executor, one_line
from flex_msgs_util.stats import DurationStats

from .stack import build_nodes, process_main, settle_recorder

__all__ = ["REALTIME_PUBLISH_RATE", "REALTIME_PUBLISH_RATE_FIFO", "ChainedStack", "main",
           "run_chained"]

#: Periods the publisher side may lag behind the loop in lockstep (then the loop waits).
QUEUE_PERIODS = 2000
#: ... and in realtime before it stops publishing the periods it is behind on (the bag
#: still gets them): publishing must never take more of the GIL than the loop leaves over.
REALTIME_BACKLOG = 100
#: Records the realtime loop may queue unwritten before it drops them (a writer that
#: cannot keep up: 60 s at 1 kHz; the summary then says the bag is incomplete).
RECORDS_MAX = 60_000
#: Default DDS rate of the control topics in realtime [Hz] (``publish_rate`` 0) when the
#: loop thread runs under normal scheduling: the highest rate measured to leave the 1 kHz
#: loop on time on the 2-core machine (docs/PERFORMANCE.md).
REALTIME_PUBLISH_RATE = 100.0
#: ... and when it got SCHED_FIFO (the default, :func:`flex_bringup.config.
#: realtime_defaults`): every period up to 1 kHz (measured: 6 s at 1 kHz, rtf 0.999997,
#: nothing dropped; the publisher side then has the other core).
REALTIME_PUBLISH_RATE_FIFO = 1000.0
#: Period of the publisher side's drain timer [s].
DRAIN_PERIOD_S = 0.001
#: Spin-wait this long before each deadline instead of sleeping (wake-up precision) [ns].
SPIN_NS = 150_000
#: A compiled loop late by up to this many periods runs the late ones back to back until
#: it is on its schedule again (sim time stays locked to the wall clock, as Gazebo's
#: real-time update does); later than that it restarts the schedule and the periods in
#: between are lost (``missed_periods``, real-time factor < 1). The stalls a 2-core
#: machine gives a loop thread are 1-5 ms (docs/PERFORMANCE.md).
CATCH_UP_PERIODS = 20
#: Write the chain's controller states back into the node objects every this many periods
#: (their diagnostics read z_norm, γ, ... from them).
SYNC_PERIODS = 50
#: The plant's topics the publisher side sends with the control topics (the rest: monitor).
_CONTROL = {"state_pub"}
#: Records the compiled loop's ring holds in realtime (then it drops, counted): 65 s at
#: 1 kHz, 13 s at 5 kHz; and in lockstep (then the loop waits for the publisher side).
RING_RECORDS = 65_536
LOCKSTEP_RING = 64


class _Tap:
    """A node's publisher as the chained publisher side sees it: every message goes into
    the bag (when the stack records in this process), and to DDS when the publisher side
    says so (:attr:`ChainedStack.send`)."""

    __slots__ = ("pub", "topic", "stack", "control", "record")

    def __init__(self, pub, stack, control: bool, record: bool = True):
        self.pub, self.stack, self.control = pub, stack, control
        self.topic = pub.topic_name
        self.record = record

    def publish(self, msg):
        st = self.stack
        if self.record and st.recorder is not None:
            data = msg if isinstance(msg, bytes | bytearray | memoryview) else serialize(msg)
            if st.recorder.write_injected(self.topic, data, st.stamp):
                st.records += 1
        if st.send[self.control]:
            self.pub.publish(msg)

    def __getattr__(self, name):  # everything else (counts, QoS, topic) is the publisher's
        return getattr(self.pub, name)


class ChainedStack:
    """The chained loop over the stack's node objects.

    Parameters
    ----------
    nodes : dict
        From :func:`flex_bringup.stack.build_nodes` with ``chained=True`` (a recorder among
        them records in this process, from the records).
    """

    def __init__(self, nodes: dict):
        self.nodes = nodes
        self.plant = plant = nodes["plant"]
        traj, slow = nodes["trajectory"], nodes["slow_controller"]
        fast, summer = nodes["fast_controller"], nodes["torque_summer"]
        self.recorder = nodes.get(RECORDER)
        self.compiled = False
        # On estimates: the plant's sensors and the estimator run inside the loop.
        self.estimation = _estimation(nodes)
        # The trajectory holds the measured posture at activation: in this loop the first
        # state is the plant's initial one (stamped 0, or by the clock in hardware style;
        # the loop sets the origin when it starts).
        first = (plant.sim.x if self.estimation is None else
                 self.estimation.first_estimate(plant.sim.x, plant.loop.u_applied))
        traj.begin(plant.loop.stamp_ns, first[0:2])
        traj.on_new_trajectory = self._new_trajectory  # goals at run time
        try:
            from flex_chain.compiled import CompiledChain

            self.chain = CompiledChain(lambda: traj.trajectory, slow.controller,
                                       fast.controller, summer.summer, plant.model.m,
                                       plant.control_period, plant.period_ns,
                                       plant.loop.cfg.envelope, feedback=slow.feedback)
            self.compiled = True
        except (ImportError, ValueError) as exc:  # no numba, a controller it does not cover
            plant.get_logger().warning(f"chained: the Python chain runs ({one_line(exc)})")
            self.chain = ControlChain(
                lambda stamp, _t: traj.step(stamp), slow.step, fast.step, summer.step,
                plant.model.m, plant.control_period, plant.period_ns,
                plant.loop.cfg.envelope)
        self._set_publish_rate(fifo=False)
        # One item per period, in order: (the states published, the answer or None).
        self.periods = collections.deque()
        self.dropped = 0  # periods not published (realtime, behind)
        self.records_dropped = 0  # periods never written (realtime, the writer behind)
        self.records = 0  # messages written into the bag
        self.published = 0  # periods whose control topics went to DDS
        self.stamp = 0  # stamp of the record being sent [ns]
        self.send = [False, False]  # [monitor, control] topics go to DDS now
        self.loop_work = DurationStats()  # the loop's work per period (wall) [ns]
        self.chain_work = DurationStats()  # the chain's CPU per period (thread time) [ns]
        self.period_cpu = DurationStats()  # the loop thread's CPU per period [ns]
        self._stop = threading.Event()
        self._done = threading.Event()  # the loop thread has finished (and said how)
        self._tap(nodes)
        self.ring = None
        if self.compiled and getattr(plant.sim, "arm", None) is not None:
            self.ring = _Ring(self)
        # The EventsExecutor of rclpy 7.1.6 has no guard conditions: a 1 ms steady timer on
        # the executor thread drains the queue instead.
        self._drain_timer = plant.create_timer(DRAIN_PERIOD_S, self.drain, clock=plant.steady)
        #: What publishes the estimates of the records (an object with ``emit(stamp_ns,
        #: x_hat, y, u_applied)``; None: not on estimates). The sensors' readings go out
        #: with their state (the plant's ``sensors``, the reading the kernel made).
        self.estimate_tap = None
        if self.estimation is not None:
            if self.ring is None:
                raise ValueError(
                    "sensors_file: the chained deployment on estimates needs the compiled "
                    "chain (numba and the paper's controllers); expected --deployment "
                    "separate or composed for this run")
            self.estimate_tap = _EstimateTap(self, nodes[ESTIMATOR])
        self._thread = None
        self.error = None

    def _new_trajectory(self, trajectory) -> None:
        """The trajectory node accepted a goal (executor thread): the loop samples it from
        its next period (the compiled loop: the other program buffer, then the switch)."""
        if self.ring is not None:
            self.ring.swap_program(trajectory)

    def _tap(self, nodes):
        """Put a :class:`_Tap` in front of every publisher the publisher side uses, and
        register its topic with the in-process recorder."""
        plant = nodes["plant"]
        taps = [(plant, n, n in _CONTROL) for n in ("state_pub", "clock_pub", "tip_pub",
                                                      "tip1_pub", "deflection_pub",
                                                      "marker_pub")]
        taps += [(nodes["trajectory"], "pub", True), (nodes["slow_controller"], "error_pub",
                                                      False)]
        taps += [(nodes[n], "out_pub", True) for n in ("slow_controller", "fast_controller",
                                                       "torque_summer")]
        if getattr(plant, "sensors_pub", None) is not None:  # on estimates
            taps += [(plant, "sensors_pub", True), (nodes[ESTIMATOR], "out_pub", True)]
        for node, attr, control in taps:
            pub = getattr(node, attr)
            if attr == "marker_pub":  # typed (no layout): recorded from DDS as it is sent
                setattr(node, attr, _Tap(pub, self, control, record=False))
                continue
            if self.recorder is not None:
                t = pub.msg_type
                type_name = f"{t.__module__.split('.')[0]}/msg/{t.__name__}"
                get_message_class(type_name)  # a known type, or MessageError
                self.recorder.inject(pub.topic_name, type_name, [pub.qos_profile])
            setattr(node, attr, _Tap(pub, self, control))

    # ------------------------------------------------------------------ publisher side
    def _send_state(self, state, behind: bool) -> bool:
        """Emit one state (k, stamp, x, u_applied, resend): into the bag, and to DDS when
        due and not behind. Returns whether its control topic was sent."""
        self.stamp = state[1]
        due = not behind and state[0] % self.publish_every == 0
        self.send[0], self.send[1] = not behind, due
        self.plant.emit_state(*state)
        return due

    def _send_answer(self, answer, behind: bool) -> bool:
        """Emit the reference, ū, u_f and u answering a state (stamp, ref, u_bar, u_f, u)."""
        nodes = self.nodes
        stamp, ref, u_bar, u_f, u = answer
        self.stamp = stamp
        due = not behind and (stamp // self.plant.period_ns) % self.publish_every == 0
        self.send[0], self.send[1] = not behind, due
        nodes["trajectory"].emit(stamp, ref)
        for name, value in (("slow_controller", u_bar), ("fast_controller", u_f),
                            ("torque_summer", u)):
            nodes[name].out_pub.publish(nodes[name].pack(stamp, value))
        return due

    def drain(self) -> None:
        """Write and send what the loop recorded, period by period: the state, then the
        reference, ū, u_f and u answering it (runs on the executor thread)."""
        if self.ring is not None:
            self.ring.drain(self)
            return
        plant = self.plant
        lockstep = plant.lockstep
        # At most what was queued when the call began: the loop keeps adding, and one call
        # must end (the executor thread also serves signals, parameters and diagnostics).
        for _ in range(len(self.periods)):
            states, answer = self.periods.popleft()
            behind = not lockstep and len(self.periods) > REALTIME_BACKLOG
            sent = False
            for state in states:
                sent |= self._send_state(state, behind)
            if answer is not None:
                sent |= self._send_answer(answer, behind)
            self.published += int(sent)
            self.dropped += int(behind)
        if not self.alive:  # the loop ended: the last state(s), never answered
            while plant.outbox:
                self._send_state(plant.outbox.popleft(), False)

    def flush(self) -> None:
        """Write every record not yet written into the bag without sending it (a stop: the
        bag stays complete, DDS gets nothing more; what is not sent is counted as
        dropped)."""
        publish_every, self.publish_every = self.publish_every, 0
        try:
            if self.ring is not None:
                self.ring.drain(self, send=False)
                return
            self.dropped += len(self.periods)
            while self.periods or self.plant.outbox:
                states, answer = (self.periods.popleft() if self.periods
                                  else ([self.plant.outbox.popleft()], None))
                for state in states:
                    self._send_state(state, True)
                if answer is not None:
                    self._send_answer(answer, True)
        finally:
            self.publish_every = publish_every

    @property
    def answers(self):
        """What the publisher side has still to send (periods; a sized container)."""
        return self.ring.pending() if self.ring is not None else self.periods

    def _take_states(self) -> list:
        outbox, states = self.plant.outbox, []
        while outbox:
            states.append(outbox.popleft())
        return states

    def _queue(self, states, stamp, last):
        self.periods.append((states, None if last is None else (stamp, *last)))
        if self.plant.lockstep:
            while len(self.periods) > QUEUE_PERIODS:  # back-pressure: never drop in lockstep
                time.sleep(0.0005)
                if self._stop.is_set():
                    return
        elif len(self.periods) > RECORDS_MAX:  # the writer cannot keep up: never block
            self.periods.popleft()
            self.records_dropped += 1

    # ------------------------------------------------------------------ the loop
    def _book(self, stamp, last, x):
        """What the nodes' own step methods note per answer: last stamp, processed count,
        the slow controller's monitored tracking error (its ``pack`` publishes it) and
        (keep_history) the history rows; the chain's states into the objects now and then
        (their diagnostics)."""
        nodes = self.nodes
        for name in NODES[1:]:
            node = nodes[name]
            node.last_stamp_ns = stamp
            node.counts["processed"] += 1
        if not self.compiled:
            return  # the nodes' step methods ran (and noted) themselves
        k = stamp // self.plant.period_ns
        slow = nodes["slow_controller"]
        if k % slow._monitor_every == 0:  # e = θd − θ, ė on the measured link angles
            ref = last[0]
            m = self.plant.model.m
            slow._monitored.append((stamp, ref.pos - x[0:2], ref.vel - x[4 + 2 * m:6 + 2 * m]))
        if k % SYNC_PERIODS == 0:
            self.chain.sync_back()
        if nodes["plant"].keep_history:
            ref, u_bar, u_f, u = last
            out = self.chain.out
            fast = nodes["fast_controller"].controller
            i = int(out[19])
            gamma = (float(fast._gammas[i]) if i >= 0 and hasattr(fast, "_gammas")
                     else float("nan"))
            nodes["trajectory"].history.append({"stamp": stamp, "pos": ref.pos,
                                                "vel": ref.vel, "acc": ref.acc})
            nodes["slow_controller"].history.append({
                "stamp": stamp, "u_bar": u_bar, "z_norm": float(out[14]),
                "e_f": out[12:14].copy(), "w_norm": float(out[15]),
                "v_norm": float(out[16]), "f_hat": out[17:19].copy()})
            nodes["fast_controller"].history.append({"stamp": stamp, "u_f": u_f,
                                                     "gamma": gamma})
            nodes["torque_summer"].history.append({"stamp": stamp, "u": u})

    def _answer(self, now_ns):
        loop = self.plant.loop
        stamp = loop.stamp_ns
        states = self._take_states()  # the state answered now (and any before it)
        c0 = time.thread_time_ns()
        try:
            u = self.chain.answer(stamp, loop.sim.x)
        except ChainFault as exc:
            for name in ("slow_controller", "fast_controller", "torque_summer"):
                if name == exc.source:
                    self.nodes[name].report_fault(exc.reason)
            loop.on_fault(exc.reason, exc.source, now_ns)
            self._queue(states, stamp, None)
            return
        self.chain_work.add(time.thread_time_ns() - c0)
        last = self.chain.last
        self._book(stamp, last, loop.sim.x)
        loop.on_command(stamp, u, now_ns)  # lockstep: steps and publishes the next state
        self._queue(states, stamp, last)

    def _set_publish_rate(self, fifo: bool) -> None:
        """The DDS rate of the control topics: the plant's ``publish_rate``, or for 0 every
        period in lockstep and, in realtime, :data:`REALTIME_PUBLISH_RATE_FIFO` when the loop
        thread runs under SCHED_FIFO (``fifo``), else :data:`REALTIME_PUBLISH_RATE`."""
        plant = self.plant
        rate = float(plant.p("publish_rate"))
        if rate <= 0:
            rate = (0.0 if plant.lockstep
                    else REALTIME_PUBLISH_RATE_FIFO if fifo else REALTIME_PUBLISH_RATE)
        loop_rate = 1.0 / plant.control_period
        self.publish_rate = min(rate, loop_rate) if rate else loop_rate
        self.publish_every = max(1, int(round(loop_rate / self.publish_rate)))

    def run_loop(self) -> None:
        """The loop thread: start the plant loop, then one period per deadline (realtime)
        or as fast as publishing allows (lockstep), until the run ends or :meth:`stop`."""
        plant = self.plant
        loop = plant.loop
        try:
            apply_realtime(plant.p("rt_priority"), plant.p("cpu"), plant.get_logger())
            if not loop.lockstep:  # before the first period: the drain reads it each time
                self._set_publish_rate(fifo=_fifo())
            if loop.clock_stamps:  # hardware style: stamps from the plant's ROS clock
                loop.stamp_offset_ns = plant.get_clock().now().nanoseconds - time.monotonic_ns()
            period = plant.period_ns
            while not loop.running and not loop.ended and not self._stop.is_set():
                # An in-process recorder gets the records directly; it only has to hear
                # the diagnostics (the run's outcome travels in the plant's last ones).
                loop.on_graph(self._recorder_missing() if self.recorder is not None
                              else plant.missing(), time.monotonic_ns())
                if not loop.running:
                    time.sleep(0.02)
            self.chain.origin_ns = int(loop.stamp_ns)  # the Python chains' motion time
            self.nodes["trajectory"].origin_ns = int(loop.stamp_ns)
            if self.ring is not None and loop.running:
                self.ring.run(self)
                return
            if loop.lockstep:
                while loop.running and not self._stop.is_set():
                    c0 = time.thread_time_ns()
                    self._answer(time.monotonic_ns())
                    self.period_cpu.add(time.thread_time_ns() - c0)
                return
            self._answer(time.monotonic_ns())
            deadline = time.monotonic_ns()
            while loop.running and not self._stop.is_set():
                deadline += period
                now = time.monotonic_ns()
                if deadline - now > SPIN_NS:
                    time.sleep((deadline - now - SPIN_NS) * 1e-9)
                while time.monotonic_ns() < deadline:
                    pass
                t0 = time.monotonic_ns()
                c0 = time.thread_time_ns()
                if t0 - deadline > period:  # overrun: do not try to catch up
                    deadline = t0
                loop.tick(t0)
                if loop.running:
                    self._answer(time.monotonic_ns())
                self.period_cpu.add(time.thread_time_ns() - c0)
                self.loop_work.add(time.monotonic_ns() - t0)
        except Exception as exc:  # noqa: BLE001 - reported by the owner; the loop must end
            self.error = exc
            loop.stop(time.monotonic_ns(), f"chained loop failed: {one_line(exc)}")
        finally:
            if self.compiled and self.ring is None:
                self.chain.sync_back()
            self._done.set()

    def _recorder_missing(self) -> list:
        """The in-process recorder's subscription to the diagnostics, until it is matched."""
        sub = self.recorder.subscription(self.plant.resolve_topic_name("diagnostics"))
        if sub is None or sub.get_publisher_count() < 1:
            return ["the recorder on diagnostics"]
        return []

    def start(self) -> None:
        """Start the loop thread."""
        sys.setswitchinterval(1e-4)
        self._thread = threading.Thread(target=self.run_loop, name="chained_loop",
                                        daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the loop thread (the plant loop ends as stopped if it was running)."""
        self._stop.set()
        if self.ring is not None:
            self.ring.ctrl[0] = 1
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.plant.loop.stop(time.monotonic_ns())

    @property
    def alive(self) -> bool:
        """True while the loop thread runs."""
        return self._thread is not None and self._thread.is_alive()

    def stats(self) -> dict:
        """The publisher side's and the loop's figures (for the run's summary)."""
        if self.ring is not None:
            self.records_dropped = int(self.ring.stats[_L.S_DROPPED])
        out = {"compiled_chain": self.compiled, "compiled_loop": self.ring is not None,
               "publish_rate_hz": self.publish_rate,
               "published_periods": self.published, "publish_dropped": self.dropped,
               "records_written": self.records, "records_dropped": self.records_dropped,
               "recorded_in_process": self.recorder is not None}
        if self.chain_work.count:
            out["chain_us"] = {k: v * 1e3 for k, v in self.chain_work.summary_ms().items()
                               if k in ("p50", "p99", "max")}
        if self.period_cpu.count:
            out["period_cpu_us"] = {k: v * 1e3 for k, v in self.period_cpu.summary_ms().items()
                                    if k in ("p50", "p99", "max")}
        if self.loop_work.count:
            out["loop_work_ms"] = self.loop_work.summary_ms()
        return out



class _Ring:
    """The chained loop compiled end to end (:func:`chain_kernels.chained_loop`): its
    records ring and the Python around it.

    The loop thread calls the kernel once for the whole run; the kernel keeps the deadlines
    with the monotonic clock and steps the plant and the chain without the GIL, so nothing
    in Python (the bag's chunk flushes, publishing, the executor) can make it late. The
    executor thread drains the ring (:meth:`drain`) into the bag, DDS, the nodes' histories
    and the plant loop's statistics; when the kernel returns, the loop thread waits for the
    drain and ends the plant loop with the outcome, in the words of PlantLoop.
    """

    def __init__(self, stack, capacity: int | None = None):
        plant = stack.plant
        nx = plant.model.nx
        # lockstep: a short ring couples the loop to the publisher side (it waits: the
        # run's pace is what writing and publishing allow, within LOCKSTEP_RING periods)
        self.cap = int(capacity or (LOCKSTEP_RING if plant.lockstep else RING_RECORDS))
        self.SX = np.zeros((self.cap + 1, nx))
        self.SUA = np.zeros((self.cap + 1, 2))
        self.SR = np.full((self.cap + 1, _L.OUT_SIZE), np.nan)
        self.ST = np.zeros((self.cap + 1, _L.ST_SIZE), dtype=np.int64)
        est = stack.estimation
        ny = est.sensors.ny if est is not None else 0
        self.SXH = np.full((self.cap + 1, nx), np.nan)
        self.SY = np.full((self.cap + 1, ny), np.nan)
        # two trajectory programs of one length and the one that runs (goals at run time)
        from flex_trajectory.kernels import SEGMENTS_CAPACITY

        self._capacity = SEGMENTS_CAPACITY
        first = self._program(stack.nodes["trajectory"].trajectory)
        self.progs = np.zeros((2, first.size))
        self.progs[0] = first
        self.psel = np.zeros(1, dtype=np.int64)
        self.head = np.zeros(1, dtype=np.int64)
        self.tail = np.zeros(1, dtype=np.int64)
        self.ctrl = np.zeros(1, dtype=np.int64)
        self.stats = np.zeros(_L.S_SIZE)
        self.taken = 0  # records drained
        self.ended = None  # (end, code, k) once the kernel returned
        self.origin = 0  # stamp of the motion's start [ns] (set when the kernel starts)

    def _program(self, trajectory) -> np.ndarray:
        """A trajectory's program at the buffers' fixed length (a piecewise trajectory
        padded to the segment capacity)."""
        try:
            return np.ascontiguousarray(trajectory.program(capacity=self._capacity),
                                        dtype=np.float64)
        except TypeError:  # a trajectory without segments (a quintic): its own program
            return np.ascontiguousarray(trajectory.program(), dtype=np.float64)

    def swap_program(self, trajectory) -> None:
        """Write ``trajectory``'s program into the buffer that does not run, then switch to
        it (the loop reads the selector at every period: it sees one whole program)."""
        prog = self._program(trajectory)
        if prog.size != self.progs.shape[1]:
            raise ValueError(f"trajectory program of {prog.size} values, the loop's buffers "
                             f"hold {self.progs.shape[1]}")
        other = 1 - int(self.psel[0])
        self.progs[other] = prog
        self.psel[0] = other  # an aligned 8-byte store: after the program (x86-64 order)

    def pending(self) -> range:
        """Records written and not yet drained (a sized range)."""
        return range(self.taken, int(self.head[0]))

    # ------------------------------------------------------------------ the loop thread
    def run(self, stack) -> None:
        """Run the kernel for the whole run, then end the plant loop (the loop thread)."""
        from flex_chain.compiled import kernels

        plant = stack.plant
        loop, sim = plant.loop, plant.sim
        env = loop.cfg.envelope
        stop = env.stop_on_saturation
        env_arr = np.array([env.torque if stop else np.inf, env.theta, env.speed,
                            env.deflection, env.tip_deflection,
                            env.slew_limited_s if stop else np.inf, 0.0])
        self.SUA[self.cap] = loop.u_applied
        self.stats[_L.S_SLEW_RUN] = loop._slewed_run
        x = np.ascontiguousarray(sim.x, dtype=np.float64).copy()
        loop_dt = loop.dt
        steps = loop.cfg.steps if loop.cfg.steps is not None else 2**62
        limit = sim.torque_limit
        stack.chain.arrays.load()
        est = _est_args(stack.estimation, steps, x, loop.u_applied, plant.model.nx,
                        self.SXH, self.SY)
        stamp0 = int(loop.stamp_ns)
        self.origin = stamp0
        stack.nodes["trajectory"].origin_ns = stamp0  # the motion's time is from here
        args = stack.chain.arrays.args()
        self.ended = kernels().chained_loop(
            not loop.lockstep, int(steps), int(loop.k), x, float(stack.chain.dt), loop_dt,
            int(loop.period_ns), int(SPIN_NS), int(CATCH_UP_PERIODS * loop.period_ns),
            sim.arm.p, int(sim.substeps),
            np.inf if limit is None else float(limit), float(loop.cfg.torque_max),
            float(loop.cfg.torque_rate_max) * loop_dt, env_arr, self.progs, self.psel,
            *args[1:], self.SX, self.SUA, self.SR, self.ST, self.head, self.tail, self.ctrl,
            self.stats, bool(loop.clock_stamps), stamp0, int(loop.stamp_offset_ns), *est)
        end, code, k = self.ended
        answered = [j % self.cap for j in range(int(self.head[0]))[-2:]
                    if self.ST[j % self.cap, _L.ST_ANSWERED]]
        if answered:  # the controllers' states and last outputs into their objects
            stack.chain.arrays.sync_back(self.SR[answered[-1]])
        deadline = time.monotonic() + 10.0  # the executor thread drains what is left
        while (self.taken < int(self.head[0]) and time.monotonic() < deadline
               and not self.ctrl[0]):  # a stop: the caller drains (ChainedStack.flush)
            time.sleep(0.002)
        self._finish(stack, end, code, k, x)

    def _finish(self, stack, end, code, k, x) -> None:
        """The plant loop's state and outcome after the kernel (PlantLoop's texts)."""
        plant = stack.plant
        loop, sim = plant.loop, plant.sim
        st = self.stats
        loop.k = int(k)
        sim.x = x.copy()
        row = (int(self.head[0]) - 1) % self.cap
        if loop.clock_stamps and self.head[0] > 0:  # the measured span is the sim time
            loop._stamp = int(self.ST[row, _L.ST_STAMP])
            loop.t_sim = (loop._stamp - self.origin) * 1e-9
        loop.u_applied = self.SUA[row].copy() if self.ST[row, _L.ST_HAS_STATE] else \
            loop.u_applied
        loop._slewed_run = int(st[_L.S_SLEW_RUN])
        for key, index in (("steps", _L.S_STEPS), ("overruns", _L.S_OVERRUNS),
                           ("missed_periods", _L.S_MISSED), ("slew_limited", _L.S_SLEWED),
                           ("limited", _L.S_LIMITED)):
            loop.counts[key] = int(st[index])
        if not loop.lockstep:
            loop._armed = True
            loop.t_start_ns = int(st[_L.S_T_FIRST])
        t_end = int(st[_L.S_T_END]) or time.monotonic_ns()
        env = loop.cfg.envelope
        cause = ""
        if end == _L.END_FINISHED:
            loop._end("finished", "", t_end)
            return
        if end == _L.END_STOPPED:
            loop.stop(t_end)
            return
        if end == _L.END_CHAIN:
            from flex_chain.compiled import fault

            exc = fault(code, stack.chain.arrays, x, plant.model.m, k * stack.chain.dt,
                        stack.chain.dt, env, stack.chain.summer, self.SR[row])
            node = stack.nodes.get(exc.source)
            if node is not None and exc.source != "plant":
                node.report_fault(exc.reason)
            loop.on_fault(exc.reason, exc.source, t_end)
            return
        if end == _L.END_TORQUE:
            last = (int(self.head[0]) - 1) % self.cap
            cause = env.check_torque(self.SR[last, 10:12])
        elif end == _L.END_SLEW:
            cause = (f"torque held by the {loop.cfg.torque_rate_max:g} N m/s slew-rate limit "
                     f"for {env.slew_limited_s:g} s (the loop is bounded only by the "
                     "actuator)")
        elif end == _L.END_SIMULATION:
            cause = (f"simulation: state became non-finite at t = "
                     f"{(k + 1) * loop.dt:.6f} s")
        elif end == _L.END_STATE:
            cause = env.check_state(x, plant.model.m, sim.tip_deflections(x))
        loop._end("diverged", cause, t_end)

    # ------------------------------------------------------------------ the executor
    def drain(self, stack, send: bool = True) -> None:
        """Write (and, with ``send``, publish) the records the kernel made since the last
        call, and note them where the Python loop would have: the nodes' histories and
        counters, the plant loop's latency, jitter, lags and published count."""
        plant = stack.plant
        loop = plant.loop
        outbox = plant.outbox
        while outbox:  # state 0, published by the plant loop before the kernel started
            stack._send_state(outbox.popleft(), not send)
        head = int(self.head[0])
        lockstep = plant.lockstep
        period_ns = plant.period_ns
        dt = stack.chain.dt
        keep = plant.keep_history
        estimator = stack.estimate_tap
        from flex_trajectory.core import Reference

        ua = loop.u_applied

        last_row = None
        for j in range(self.taken, head):
            row = j % self.cap
            st = self.ST[row]
            k = int(st[_L.ST_K])
            stamp = int(st[_L.ST_STAMP])
            behind = (not send) or (not lockstep and head - j > REALTIME_BACKLOG)
            sent = False
            if st[_L.ST_HAS_STATE]:
                x = self.SX[row].copy()
                ua = self.SUA[row].copy()
                if keep:
                    plant.history.append({"stamp": stamp, "x": x, "u_applied": ua})
                plant.last_stamp_ns = stamp
                loop.counts["published"] += 1
                if not lockstep:
                    interval = int(st[_L.ST_INTERVAL])
                    if interval:
                        loop.jitter.add(abs(interval - period_ns))
                    loop.lag_counts[0] += 1  # stepped with the answer to its state
                # on estimates the plant's sensors carry the reading the kernel made of it
                # (a state the loop ended on is not read there: its reading from the same
                # noise row, as the kernel would have made it)
                if estimator is None:
                    state = (k, stamp, x, ua, False)
                else:
                    y = self.SY[row].copy()
                    if not np.isfinite(y).all():
                        est = stack.estimation
                        y = est.read(x, k % len(est.W), ua)
                    state = (k, stamp, x, ua, False, y)
                sent |= stack._send_state(state, behind)
            else:  # the state the loop started from, published before (the kernel has a copy)
                x = plant.sim.x
                stack.stamp = stamp
                stack.send[0] = not behind
                stack.send[1] = not behind and k % stack.publish_every == 0
            if estimator is not None and np.isfinite(self.SXH[row, 0]):
                estimator.emit(stamp, self.SXH[row], self.SY[row], ua if st[
                    _L.ST_HAS_STATE] else loop.u_applied)
                # taken: the kernel writes these rows only on a good estimate, so a row it
                # reuses without one (a fault) must not show this period's values again
                self.SXH[row, 0] = np.nan
                self.SY[row, :] = np.nan
            if st[_L.ST_ANSWERED]:
                out = self.SR[row]
                t = (stamp - self.origin) * 1e-9 if loop.clock_stamps else k * dt
                ref = Reference._trusted(t, out[0:2].copy(), out[2:4].copy(),
                                         out[4:6].copy())
                last = (ref, out[6:8].copy(), out[8:10].copy(), out[10:12].copy())
                stack.chain.out[:] = out  # what _book reads
                stack._book(stamp, last, x)
                loop.latency.add(int(st[_L.ST_LATENCY]))
                stack.chain_work.add(int(st[_L.ST_CHAIN]))
                stack.period_cpu.add(int(st[_L.ST_WORK]))
                if not lockstep:
                    stack.loop_work.add(int(st[_L.ST_WORK]))
                sent |= stack._send_answer((stamp, *last), behind)
            stack.published += int(sent)
            stack.dropped += int(behind)
            last_row = row
        self.taken = head
        self.tail[0] = head  # the kernel may reuse these rows now
        if last_row is not None and self.ended is None:  # live figures for diagnostics
            loop.k = int(self.ST[last_row, _L.ST_K])
            loop.counts["steps"] = int(self.stats[_L.S_STEPS])
            loop.counts["overruns"] = int(self.stats[_L.S_OVERRUNS])


class _EstimateTap:
    """The state estimator's output in the chained loop: the kernel's estimate of a record,
    packed by the estimator node (``state_estimate``, the layout of ``joint_states``) and
    sent through its tap (recorded; to DDS when the record's control topics go)."""

    __slots__ = ("stack", "node")

    def __init__(self, stack, node):
        self.stack, self.node = stack, node

    def emit(self, stamp_ns: int, x_hat, y, u_applied) -> None:
        node = self.node
        node.last_stamp_ns = stamp_ns
        node.counts["processed"] += 1
        if np.isfinite(y).all():  # the residual diagnostics, as the node's own step keeps
            node.note_residual(y, x_hat)
        node.out_pub.publish(node.pack(stamp_ns, x_hat, u_applied))


#: Periods of sensor noise drawn before a run on estimates (then it repeats: 17 min at 1 kHz).
NOISE_ROWS_MAX = 2**20


def _estimation(nodes):
    """The plant's sensors and the estimator of a run on estimates, None without: from the
    plant's ``sensors_file`` parameter, on the slow controller's (the design) arm; the
    estimator node's estimator when there is one (its schedule is designed already)."""
    plant = nodes["plant"]
    if not plant.has_parameter("sensors_file") or not plant.p("sensors_file"):
        return None
    from flex_chain.estimation import Estimation
    from flex_plant_sim.model import ArmModel

    node = nodes.get("state_estimator")
    est = getattr(node, "estimator", None)
    design = ArmModel(nodes["slow_controller"].arm)
    allow = bool(node.p("allow_unobservable")) if node is not None and node.has_parameter(
        "allow_unobservable") else False
    return Estimation(plant.model, design, plant.p("sensors_file"), plant.control_period,
                      allow_unobservable=allow, estimator=est)


def _est_args(estimation, steps: int, x0, u0, nx: int, SXH, SY) -> tuple:
    """The chained loop's trailing arguments: on estimates the sensors' and the estimator's
    arrays (noise for the run, at most :data:`NOISE_ROWS_MAX` periods), else empty ones."""
    if estimation is None:
        z1, z2, z3 = np.zeros(1), np.zeros((1, 1)), np.zeros((1, 1, 1))
        return (False, np.zeros(1, dtype=np.int64), z2, z2, z1, z1, z1, z1, z1, False,
                np.zeros((1, 0)), z1, z3, z3, z3, z3, z2, z1, np.zeros(nx), SXH, SY)
    rows = int(min(int(steps) + 1, NOISE_ROWS_MAX))
    arrays = estimation.kernel_arrays(rows, x0, np.asarray(u0, float))
    s_arrays, SW, e_arrays, z0 = arrays[:8], arrays[8], arrays[9:16], arrays[16]
    s_arrays = (np.ascontiguousarray(s_arrays[0], dtype=np.int64), *s_arrays[1:])
    return (True, *s_arrays, bool(estimation.has_accel), SW, *e_arrays, z0, SXH, SY)


def _fifo() -> bool:
    """Whether the calling thread runs under SCHED_FIFO."""
    import os

    try:
        return os.sched_getscheduler(0) == os.SCHED_FIFO
    except (AttributeError, OSError):
        return False


def run_chained(controller: str = "sclc", gains: str = "tuned", duration: float = 6.0,
                mode: str = "lockstep", params_file=None, record_dir=None, context=None, *,
                control_period: float = 0.001, executor: str = "events",
                timeout: float | None = None, extra: dict | None = None,
                sensors: str = "", allow_unobservable: bool = False):
    """Run the chained deployment in this process and return its Samples (as
    :func:`flex_bringup.stack.run_in_process`; ``meta`` adds :meth:`ChainedStack.stats`:
    the publisher side's counts, the chain's CPU per period, the loop's work). ``sensors``:
    a sensor file, the run on estimates (the plant's sensors and the estimator inside the
    compiled loop)."""
    from .config import run_overrides
    from .stack import samples_from_nodes

    own = context is None
    if own:
        context = rclpy.context.Context()
        rclpy.init(context=context)
    overrides = run_overrides(controller, gains, mode, duration, str(params_file or ""),
                              control_period=control_period, executor=executor,
                              recorder=RECORDER if record_dir else "", bag=str(record_dir or ""),
                              deployment="chained", extra=extra, sensors=str(sensors or ""),
                              allow_unobservable=allow_unobservable)
    timeout = 60.0 + 0.05 * duration / control_period if timeout is None else timeout
    nodes, ex, stack = {}, None, None
    try:
        nodes = build_nodes(context, overrides, keep_history=True, chained=True,
                            recorder=bool(record_dir))
        ex = make_executor(executor, context)
        for node in nodes.values():
            ex.add_node(node)
        stack = ChainedStack(nodes)
        stack.start()
        t0 = time.monotonic()
        while stack.alive or nodes["plant"].outbox or stack.answers:
            ex.spin_once(timeout_sec=0.02)
            if time.monotonic() - t0 > timeout:
                raise TimeoutError(f"chained run not finished after {timeout:.0f} s")
        stack.drain()
        if stack.error is not None:
            raise stack.error
        meta = {"deployment": "chained", "controller": controller, "gains": gains,
                **stack.stats()}
        if record_dir:
            rec = nodes[RECORDER]
            settle_recorder(rec, nodes["plant"], ex)  # the records are written already
            meta["bag"] = rec.close()
        return samples_from_nodes(nodes, control_period, meta)
    finally:
        if stack is not None:
            stack.stop()
        for node in reversed(list(nodes.values())):
            if ex is not None:
                ex.remove_node(node)
            node.destroy_node()
        if ex is not None:
            ex.shutdown(timeout_sec=1.0)
        if own:
            rclpy.try_shutdown(context=context)


def _write_stats(plant, stats: dict) -> None:
    """Add the chained figures to the plant's run statistics file (``summary_file``)."""
    path = plant.p("summary_file")
    if not path:
        return
    try:
        with open(path, encoding="utf-8") as fh:
            summary = json.load(fh)
    except (OSError, ValueError):
        summary = {}
    summary["chained"] = stats
    with open(path, "w", encoding="utf-8") as fh:
        json.dump(summary, fh, indent=2, default=str)


def _chained(nodes, ex, stop, cleanup) -> int:
    from flex_msgs_util.bag import BagError
    from flex_msgs_util.node import EXIT

    plant = nodes["plant"]
    name = plant.p("recorder_node")
    if name and RECORDER not in nodes:  # record in this process, from the records
        from flex_msgs_util.recorder_node import RecorderNode

        try:
            nodes[RECORDER] = RecorderNode(name, context=plant.context)
        except (BagError, ValueError) as exc:
            plant.get_logger().error(f"recorder: {one_line(exc)}")
            return EXIT["config"]
        ex.add_node(nodes[RECORDER])
    stack = ChainedStack(nodes)
    cleanup.append(stack.stop)
    stack.start()
    while not stop.is_set() and rclpy.ok() and (stack.alive or plant.outbox or stack.answers):
        ex.spin_once(timeout_sec=0.05)
    if stop.is_set() and not plant.lockstep:
        stack.stop()
        stack.flush()  # the bag gets every record; DDS nothing more
    stack.drain()
    stats = stack.stats()
    if stack.dropped:
        plant.get_logger().warning(f"publisher side: {stack.dropped} periods not sent "
                                   f"(the bag has them: {stats['records_written']} messages "
                                   "written)")
    if stack.records_dropped:
        plant.get_logger().error(f"{stack.records_dropped} periods not written to the bag "
                                 "(the writer could not keep up)")
    _write_stats(plant, stats)
    if RECORDER in nodes:
        settle_recorder(nodes[RECORDER], plant, ex)
    return int(plant.exit_code)


def main(args=None) -> int:
    """``chained_stack``: the five nodes and the chained loop in one process, until the run
    ends or SIGINT/SIGTERM; exit code the plant's (0, 3 diverged; 2 on a bad parameter)."""
    return process_main("chained_stack", args, _chained, chained=True)


if __name__ == "__main__":
    sys.exit(main())
