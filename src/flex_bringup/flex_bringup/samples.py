"""One record type for a run: :class:`Samples` (arrays with units, time as rows).

The offline closed loop, the in-process and chained stacks and a recorded bag all give a
:class:`Samples`; the metrics, the figures and the study read nothing else. Row k belongs to
the plant state stamped ``k * control_period``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from flex_msgs_util.names import JOINTS

__all__ = ["UNITS", "Samples", "bag_to_samples"]

#: Unit of each array field of :class:`Samples`.
UNITS = {
    "t": "s", "stamps_ns": "ns", "x": "SI (state layout)", "theta_d": "rad",
    "theta_d_dot": "rad/s", "u_bar": "N m", "u_f": "N m", "u": "N m", "u_applied": "N m",
    "e_f": "rad/s", "z_norm": "-", "w_norm": "-", "v_norm": "-", "f_hat": "N m",
    "tip": "m", "tip_deflection": "m", "energy": "J",
}

_ROW_FIELDS = tuple(UNITS)


def _compiled(model):
    """A CompiledArm of ``model`` (same outputs, ~10x faster), else the model itself."""
    try:
        from flex_plant_sim.compiled import CompiledArm

        return CompiledArm(model)
    except Exception:  # noqa: BLE001 - numba missing or failing: the numpy model is exact
        return model


@dataclasses.dataclass
class Samples:
    """Every signal of one run, one row per control period.

    Attributes
    ----------
    t : ndarray (N,)
        Sim time [s] (``k * dt``).
    stamps_ns : ndarray (N,) int64
        State stamps [ns].
    x : ndarray (N, 8 + 4m)
        Plant states, layout ``[θ (2), q (2m), α (2), θ̇ (2), q̇ (2m), α̇ (2)]`` [SI].
    theta_d, theta_d_dot : ndarray (N, 2)
        Reference θd [rad], θ̇d [rad/s] at each state's stamp.
    u_bar, u_f, u : ndarray (N, 2)
        Slow, fast and commanded torque answering each state [N m] (NaN where none).
    u_applied : ndarray (N, 2)
        Motor torque applied over the period that ENDED at each state (after the motor
        limits, the watchdog) [N m]; row 0 is 0.
    e_f : ndarray (N, 2)
        The NN's filtered error [rad/s] (NaN for other controllers or from a bag).
    z_norm, w_norm, v_norm : ndarray (N,)
        ‖Ẑ‖_F, ‖Ŵ‖_F, ‖V̂‖_F of the NN after each step (NaN where unknown).
    f_hat : ndarray (N, 2)
        The NN's estimate f̂ in ū [N m] (NaN where unknown).
    tip, tip_deflection : ndarray (N, 2)
        End-effector position in the base frame [m]; link tip deflections v_i(l) [m].
    energy : ndarray (N,)
        Total energy T + V [J].
    modes : int
        Assumed modes per link of the plant.
    outcome : str
        'finished', 'diverged', 'stalled' or 'stopped'.
    cause : str
        Why the run ended early ('' when finished).
    t_event_s : float
        Sim time of the end event [s] (NaN when finished).
    meta : dict
        Where the samples come from and how the run was made (controller, gains, mode,
        deployment, wall time, steps per second, ...).
    """

    t: np.ndarray
    stamps_ns: np.ndarray
    x: np.ndarray
    theta_d: np.ndarray
    theta_d_dot: np.ndarray
    u_bar: np.ndarray
    u_f: np.ndarray
    u: np.ndarray
    u_applied: np.ndarray
    e_f: np.ndarray
    z_norm: np.ndarray
    w_norm: np.ndarray
    v_norm: np.ndarray
    f_hat: np.ndarray
    tip: np.ndarray
    tip_deflection: np.ndarray
    energy: np.ndarray
    modes: int
    outcome: str = "finished"
    cause: str = ""
    t_event_s: float = math.nan
    meta: dict = dataclasses.field(default_factory=dict)

    # ------------------------------------------------------------------ access
    @property
    def diverged(self) -> bool:
        """True when the run did not finish (it left the envelope, stalled or stopped)."""
        return self.outcome not in ("finished",)

    @property
    def divergence(self) -> str:
        """``'t = ... s: cause'`` for a run that did not finish, else ''."""
        if not self.diverged:
            return ""
        return f"{self.outcome} at t = {self.t_event_s:.3f} s: {self.cause}"

    def __len__(self) -> int:
        return len(self.t)

    def __getitem__(self, key):
        """Dict-style access to a field (the metrics read samples like a mapping)."""
        try:
            return getattr(self, key)
        except AttributeError:
            raise KeyError(key) from None

    def __contains__(self, key) -> bool:
        return hasattr(self, key)

    def get(self, key, default=None):
        """Dict-style ``get``."""
        return getattr(self, key, default)

    def rows(self, n: int) -> Samples:
        """The first ``n`` rows (the other fields unchanged)."""
        kw = {f: getattr(self, f)[:n] for f in _ROW_FIELDS}
        return dataclasses.replace(self, **kw)

    # ------------------------------------------------------------------ building
    @classmethod
    def from_rows(cls, rows: dict, modes: int, model=None, **kw) -> Samples:
        """Build from per-field lists of rows; missing fields become NaN.

        ``model`` (an ``ArmModel``): compute ``tip``, ``tip_deflection`` and ``energy`` from
        ``x`` where they are not given.
        """
        n = len(rows.get("t", ()))
        x = np.asarray(rows.get("x", np.zeros((0, 8 + 4 * modes))), float).reshape(
            n, 8 + 4 * modes)
        out = {"t": np.asarray(rows.get("t", []), float),
               "stamps_ns": np.asarray(rows.get("stamps_ns", []), dtype=np.int64), "x": x}
        for f in _ROW_FIELDS:
            if f in out:
                continue
            scalar = f in ("z_norm", "w_norm", "v_norm", "energy")
            given = rows.get(f)
            if given is None or len(given) != n:
                out[f] = np.full(n if scalar else (n, 2), np.nan)
            else:
                out[f] = np.asarray(given, float).reshape(n if scalar else (n, 2))
        if model is not None and n:
            arm = _compiled(model)  # the numba outputs when available (model's otherwise)
            if np.all(np.isnan(out["tip_deflection"])):
                out["tip_deflection"] = np.array([arm.tip_deflections(r) for r in x])
            if np.all(np.isnan(out["tip"])):
                out["tip"] = np.array([arm.tip_position(r) for r in x])
            if np.all(np.isnan(out["energy"])):
                out["energy"] = np.array([arm.energy(r) for r in x])
        return cls(modes=int(modes), **out, **kw)

    def to_npz(self, path) -> None:
        """Save every field to a ``.npz`` file (``meta`` as JSON text)."""
        import json

        arrays = {f: getattr(self, f) for f in _ROW_FIELDS}
        np.savez_compressed(path, **arrays, modes=self.modes, outcome=self.outcome,
                            cause=self.cause, t_event_s=self.t_event_s,
                            meta=json.dumps(self.meta, default=str))

    @classmethod
    def from_npz(cls, path) -> Samples:
        """Load what :meth:`to_npz` saved."""
        import json

        with np.load(path, allow_pickle=False) as z:
            kw = {f: z[f] for f in _ROW_FIELDS}
            return cls(modes=int(z["modes"]), outcome=str(z["outcome"]),
                       cause=str(z["cause"]), t_event_s=float(z["t_event_s"]),
                       meta=json.loads(str(z["meta"])), **kw)


def bag_to_samples(bag_dir, params=None) -> Samples:
    """Rebuild the samples of a run from its bag.

    Rows are the distinct ``joint_states`` stamps in increasing order (a resent state counts
    once): ``x`` by joint name, ``u_applied`` the rotor efforts; ``u_bar``, ``u_f``, ``u`` the
    torque messages stamped like the state (NaN where missing); ``theta_d``/``theta_d_dot``
    the reference with the same stamp (NaN where missing). ``tip``, ``tip_deflection`` and
    ``energy`` are computed from ``x`` with the arm model of ``params`` (default Table I).
    The outcome and cause come from the plant's last diagnostics.
    """
    from flex_msgs_util.bag import BagReader
    from flex_msgs_util.msgs import stamp_to_ns, unpack_by_name
    from flex_plant_sim.interface import state_vector_from_msg
    from flex_plant_sim.model import ArmModel
    from flex_plant_sim.params import ArmParams

    reader = BagReader(bag_dir)
    present = {t.name for t in reader.topics()}
    torque_topics = ("/slow_torque", "/fast_torque", "/torque_cmd")
    wanted = [t for t in ("/joint_states", "/reference", "/diagnostics", *torque_topics)
              if t in present]
    states, applied, refs, torques = {}, {}, {}, {t: {} for t in torque_topics}
    modes, last_plant = None, None
    for name, msg, _ in reader.decoded_messages(wanted):
        if name == "/diagnostics":
            for st in msg.status:
                if st.name == "plant":
                    last_plant = st
            continue
        stamp = stamp_to_ns(msg.header.stamp)
        if name == "/joint_states":
            if modes is None:
                modes = sum(1 for n in msg.name if n.startswith("link1_mode"))
            if stamp not in states:
                states[stamp] = state_vector_from_msg(msg, modes)
                applied[stamp] = unpack_by_name(msg, [f"{j}_rotor" for j in JOINTS], "effort")
        elif name == "/reference":
            idx = [list(msg.joint_names).index(j) for j in JOINTS]
            p = msg.points[0]
            refs[stamp] = ([p.positions[i] for i in idx], [p.velocities[i] for i in idx])
        else:
            torques[name].setdefault(stamp, unpack_by_name(msg, JOINTS, "effort"))
    stamps = sorted(states)
    nan2 = [math.nan, math.nan]
    rows = {"stamps_ns": stamps, "t": [s * 1e-9 for s in stamps],
            "x": [states[s] for s in stamps], "u_applied": [applied[s] for s in stamps],
            "theta_d": [refs.get(s, (nan2, nan2))[0] for s in stamps],
            "theta_d_dot": [refs.get(s, (nan2, nan2))[1] for s in stamps]}
    for key, topic in zip(("u_bar", "u_f", "u"), torque_topics, strict=True):
        rows[key] = [torques[topic].get(s, nan2) for s in stamps]
    modes = modes or 2
    params = params if params is not None else ArmParams(modes=modes)
    outcome, cause, t_event, values = "finished", "", math.nan, {}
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
                                   "undecodable": reader.undecodable})
