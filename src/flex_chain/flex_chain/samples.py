"""One record type for a run: :class:`Samples` (arrays with units, time as rows).

The offline closed loop, the in-process and chained stacks and a recorded bag
(:func:`flex_analysis.recording.bag_to_samples`) all give a :class:`Samples`; the metrics,
the figures and the study read nothing else. Row k belongs to
the plant state stamped ``k * control_period``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["UNITS", "Samples"]

#: Unit of each array field of :class:`Samples`.
UNITS = {
    "t": "s", "stamps_ns": "ns", "x": "SI (state layout)", "theta_d": "rad",
    "theta_d_dot": "rad/s", "u_bar": "N m", "u_f": "N m", "u": "N m", "u_applied": "N m",
    "e_f": "rad/s", "z_norm": "-", "w_norm": "-", "v_norm": "-", "f_hat": "N m",
    "tip": "m", "tip_deflection": "m", "energy": "J", "x_hat": "SI (state layout)",
}

#: Optional row fields of the state's width (NaN when absent).
_STATE_FIELDS = ("x_hat",)
_ROW_FIELDS = tuple(f for f in UNITS if f not in _STATE_FIELDS)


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
    x_hat : ndarray (N, 8 + 4m)
        The state estimate the controllers read at each state, on estimates (layout of
        ``x``) [SI]; NaN when the run was on the true state (or the estimate is unknown).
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
    x_hat: np.ndarray | None = None

    def __post_init__(self):
        if self.x_hat is None:
            self.x_hat = np.full(np.shape(self.x), np.nan)

    @property
    def estimated(self) -> bool:
        """True when the run was on estimates (some ``x_hat`` row is known)."""
        return bool(len(self.x_hat)) and bool(np.isfinite(self.x_hat).any())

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
        kw = {f: getattr(self, f)[:n] for f in (*_ROW_FIELDS, *_STATE_FIELDS)}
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
        for f in _STATE_FIELDS:
            given = rows.get(f)
            out[f] = (np.asarray(given, float).reshape(x.shape)
                      if given is not None and len(given) == n else np.full(x.shape, np.nan))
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

        arrays = {f: getattr(self, f) for f in (*_ROW_FIELDS, *_STATE_FIELDS)}
        np.savez_compressed(path, **arrays, modes=self.modes, outcome=self.outcome,
                            cause=self.cause, t_event_s=self.t_event_s,
                            meta=json.dumps(self.meta, default=str))

    @classmethod
    def from_npz(cls, path) -> Samples:
        """Load what :meth:`to_npz` saved."""
        import json

        with np.load(path, allow_pickle=False) as z:
            kw = {f: z[f] for f in _ROW_FIELDS}
            kw.update({f: z[f] for f in _STATE_FIELDS if f in z})  # older files: NaN
            return cls(modes=int(z["modes"]), outcome=str(z["outcome"]),
                       cause=str(z["cause"]), t_event_s=float(z["t_event_s"]),
                       meta=json.loads(str(z["meta"])), **kw)
