"""A recorded run read back as :class:`~flex_chain.samples.Samples` (the ROS side of the
analysis: it decodes the bag's messages with their ROS types)."""

from __future__ import annotations

import math

from flex_chain.samples import Samples
from flex_msgs_util.names import JOINTS

__all__ = ["bag_to_samples"]


def bag_to_samples(bag_dir, params=None) -> Samples:
    """Rebuild the samples of a run from its bag.

    Rows are the distinct ``joint_states`` stamps in increasing order (a resent state counts
    once), from the first one answered with a reference (the motion's start; ``t`` counts
    from it, whatever clock stamped the states): ``x`` by joint name, ``u_applied`` the
    rotor efforts; ``u_bar``, ``u_f``, ``u`` the torque messages stamped like the state
    (NaN where missing); ``theta_d``/``theta_d_dot`` the reference with the same stamp (NaN
    where missing). ``tip``, ``tip_deflection`` and
    ``energy`` are computed from ``x`` with the arm model of ``params`` (default Table I).
    The outcome and cause come from the plant's last diagnostics (an external arm's run:
    the lifecycle manager's).

    On estimates (``/state_estimate`` recorded): ``x_hat`` holds the estimate stamped like
    each state (NaN where missing), ``x`` stays the true state of ``joint_states``. A bag
    with estimates but no ``joint_states`` (an external arm whose driver publishes only
    its sensors) has no true state: its rows are the estimate's stamps, ``x`` is the
    estimate too and ``meta['x_is_estimate']`` says so. ``meta['estimator']`` holds the
    estimator's last diagnostics (what it could see, its residual, its counters).
    """
    from flex_msgs_util.bag import BagReader
    from flex_msgs_util.msgs import stamp_to_ns, unpack_by_name
    from flex_plant_sim.interface import state_vector_from_msg
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.params import ArmParams

    reader = BagReader(bag_dir)
    present = {t.name for t in reader.topics()}
    torque_topics = ("/slow_torque", "/fast_torque", "/torque_cmd")
    wanted = [t for t in ("/joint_states", "/state_estimate", "/reference", "/diagnostics",
                          *torque_topics) if t in present]
    states, applied, refs, torques = {}, {}, {}, {t: {} for t in torque_topics}
    estimates, est_applied = {}, {}
    modes, last_plant, last_manager, last_estimator = None, None, None, None
    for name, msg, _ in reader.decoded_messages(wanted):
        if name == "/diagnostics":
            for st in msg.status:
                if st.name == "plant":
                    last_plant = st
                elif st.name == "lifecycle_manager" and st.message.startswith("external"):
                    last_manager = st  # an external arm's run: the manager's account
                elif st.name == "state_estimator":
                    last_estimator = st
            continue
        stamp = stamp_to_ns(msg.header.stamp)
        if name in ("/joint_states", "/state_estimate"):
            if modes is None:
                modes = sum(1 for n in msg.name if n.startswith("link1_mode"))
            into, eff = (states, applied) if name == "/joint_states" else (estimates,
                                                                           est_applied)
            if stamp not in into:
                into[stamp] = state_vector_from_msg(msg, modes)
                eff[stamp] = unpack_by_name(msg, [f"{j}_rotor" for j in JOINTS], "effort")
        elif name == "/reference":
            idx = [list(msg.joint_names).index(j) for j in JOINTS]
            p = msg.points[0]
            refs[stamp] = ([p.positions[i] for i in idx], [p.velocities[i] for i in idx])
        else:
            torques[name].setdefault(stamp, unpack_by_name(msg, JOINTS, "effort"))
    x_is_estimate = not states and bool(estimates)
    if x_is_estimate:  # no true state recorded: the estimate is all there is
        states, applied = estimates, est_applied
    stamps = sorted(states)
    if refs and stamps and stamps[0] not in refs:
        # States before the motion's start (an external arm publishes before the stack is
        # active): the rows begin at the first state answered with a reference.
        origin = min(refs)
        stamps = [s for s in stamps if s >= origin]
    if last_manager is not None:
        # An external arm's run: the manager's account is the run's, even when the driver
        # is our own simulator (named plant, still running when the stack stops).
        last_plant = None
    if last_plant is None and last_manager is not None:
        # ... and they end with the experiment: the manager's last counted state (a driver
        # keeps publishing while the stack shuts down)
        end = {kv.key: kv.value for kv in last_manager.values}.get("last_stamp_ns")
        if end not in (None, "None"):
            stamps = [s for s in stamps if s <= int(end)]
    t0 = stamps[0] if stamps and refs else 0  # the motion's time origin (sim: 0)
    nan2 = [math.nan, math.nan]
    rows = {"stamps_ns": stamps, "t": [(s - t0) * 1e-9 for s in stamps],
            "x": [states[s] for s in stamps], "u_applied": [applied[s] for s in stamps],
            "theta_d": [refs.get(s, (nan2, nan2))[0] for s in stamps],
            "theta_d_dot": [refs.get(s, (nan2, nan2))[1] for s in stamps]}
    for key, topic in zip(("u_bar", "u_f", "u"), torque_topics, strict=True):
        rows[key] = [torques[topic].get(s, nan2) for s in stamps]
    modes = modes or 2
    if estimates:
        nan_x = [math.nan] * (8 + 4 * modes)
        rows["x_hat"] = [estimates.get(s, nan_x) for s in stamps]
    params = params if params is not None else ArmParams(modes=modes)
    outcome, cause, t_event, values = "finished", "", math.nan, {}
    if last_plant is None and last_manager is not None:
        last_plant = last_manager
    if last_plant is not None:
        values = {kv.key: kv.value for kv in last_plant.values}
        outcome = values.get("outcome", outcome)
        cause = values.get("cause", "")
        try:
            t_event = float(values.get("t_event_s", "nan"))
        except ValueError:
            pass
    if outcome in ("waiting", "running"):
        outcome, cause = "stopped", "the recording ends before the run did"
    return Samples.from_rows(rows, modes, model=ArmModel(params), outcome=outcome,
                             cause=cause, t_event_s=t_event,
                             meta={"source": str(bag_dir), "plant": values,
                                   "undecodable": reader.undecodable,
                                   **({"x_is_estimate": True} if x_is_estimate else {}),
                                   **({"estimator": {kv.key: kv.value
                                                     for kv in last_estimator.values}}
                                      if last_estimator is not None else {})})
