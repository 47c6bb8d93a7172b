"""The controllers on estimates: the plant's sensors and the state estimator, composed (ROS-free).

:class:`Estimation` is what a run on sensors puts between the plant and the chain: each
period the plant's true state is measured by the sensors of a sensor file (seeded noise,
quantisation: :class:`flex_plant_sim.sensors.SensorModel` on the *plant's* model), and the
estimator (:class:`flex_estimator.core.StateEstimator` on the *controllers'* design model)
turns the reading and the torque applied over the period into the state the chain answers.
It is the ``measure`` of :func:`flex_chain.closed_loop.run_offline`; the compiled offline
loop and the chained loop call the same kernels (``measure_into``, ``estimator_step``)
with :meth:`Estimation.kernel_arrays`.

The estimate starts at the first reading: the link and rotor angles that best explain it
(least squares on the measurement map's angle columns, the arm at rest, q = 0), so a run
that starts where the arm is starts from what the sensors say (the trajectory then holds
that posture: its first reference is the measured posture).
"""

from __future__ import annotations

import numpy as np

from flex_estimator.core import StateEstimator
from flex_plant_sim.sensors import SensorConfig, SensorModel, load_sensors
from flex_plant_sim.types import state_slices

__all__ = ["Estimation"]


class Estimation:
    """The sensors of the plant and the estimator of the controllers (module docstring).

    Parameters
    ----------
    plant_model : ArmModel
        The arm the plant simulates (the sensors read its physics: its mode shapes).
    design_model : ArmModel
        The arm the controllers are designed on (the estimator's model).
    sensors : SensorConfig or path
        The sensor file (or its content).
    dt : float
        Control period [s].
    allow_unobservable : bool
        Run even when the estimator's observability check refuses the sensors (the loss is
        in :attr:`estimator`'s ``observability``).
    noise : flex_estimator.core.ProcessNoise, optional

    Raises
    ------
    flex_plant_sim.sensors.SensorError
        A bad sensor file (names the field), or a sample rate other than 1/dt.
    flex_estimator.core.UnobservableError
        The sensors cannot see the modes the controllers need (one line naming them).
    """

    estimates = True  # run_offline passes the applied torque to __call__

    def __init__(self, plant_model, design_model, sensors, dt: float, *,
                 allow_unobservable: bool = False, noise=None, estimator=None):
        config = sensors if isinstance(sensors, SensorConfig) else load_sensors(sensors)
        self.config = config
        self.sensors = SensorModel(plant_model, config)
        # ``estimator``: a StateEstimator already designed for these sensors (a study
        # worker reuses one: the schedule's Riccati solves take 0.5 s)
        self.estimator = estimator if estimator is not None else StateEstimator(
            design_model, config, float(dt), noise, allow_unobservable=allow_unobservable)
        self.dt = float(dt)
        self.nx = design_model.nx
        s = state_slices(design_model.m)
        C, _ = self.estimator.sensors.linear_map(0.0)
        self._angles = np.r_[np.arange(self.nx)[s["theta"]], np.arange(self.nx)[s["alpha"]]]
        self._C_angles = C[:, self._angles]
        self.start(0)

    # ------------------------------------------------------------------ a run
    def start(self, rows: int) -> None:
        """Begin a run of ``rows`` periods: the noise of every reading drawn at once from
        the sensor file's seed (row k is period k's, the same in every engine)."""
        self.W = self.sensors.rng().standard_normal((max(int(rows), 1), self.sensors.ny))
        self.estimator.reset()
        self._started = False

    def initial_estimate(self, y) -> np.ndarray:
        """The state the first reading ``y`` says: angles by least squares, at rest."""
        x0 = np.zeros(self.nx)
        b = np.asarray(y, float) - self.estimator.bias
        sol, *_ = np.linalg.lstsq(self._C_angles, b, rcond=None)
        x0[self._angles] = sol
        return x0

    def read(self, x, k: int, u) -> np.ndarray:
        """The sensors' reading of the true state ``x`` at period ``k`` with the torque
        ``u`` [N m] applied over the period that ended at it."""
        return self.sensors.from_noise(x, u, self.W[k]) if self.sensors._kernel is None \
            else self._measure(x, u, self.W[k])

    def _measure(self, x, u, w):
        x = np.ascontiguousarray(x, dtype=np.float64)
        u = np.ascontiguousarray(u, dtype=np.float64)
        xdot = self.sensors._arm.accel(x, u) if self.sensors.has_accel else x
        y = np.empty(self.sensors.ny)
        self.sensors._kernel(*self.sensors.kernel_arrays(), x,
                             np.ascontiguousarray(xdot, dtype=np.float64), u,
                             np.ascontiguousarray(w, dtype=np.float64), y)
        return y

    def __call__(self, x, k: int, u) -> np.ndarray:
        """The estimate the chain answers at period ``k`` (the Python reference path)."""
        y = self.read(x, k, u)
        if not self._started:
            self.estimator.reset(self.initial_estimate(y))
            self._started = True
        return self.estimator.step(y, np.asarray(u, float))

    def first_estimate(self, x0, u0) -> np.ndarray:
        """The estimate the chain answers at the first state ``x0`` (torque ``u0``): the
        first reading's, corrected once (what every engine computes first; the trajectory
        starts from its posture)."""
        self.start(1)
        return self(x0, 0, u0)

    # ------------------------------------------------------------------ compiled
    def kernel_arrays(self, rows: int, x0, u0) -> tuple:
        """The arrays the compiled loops take: the sensors' (``measure_into``), the noise
        of ``rows`` periods, the estimator's schedule (``estimator_step``) and its initial
        state from the reading of the first state ``x0`` (torque ``u0``)."""
        self.start(rows)
        z0 = np.zeros(self.estimator.nz)
        z0[:self.nx] = self.initial_estimate(self.read(x0, 0, u0))
        return (*self.sensors.kernel_arrays(), np.ascontiguousarray(self.W),
                *(np.ascontiguousarray(a) for a in self.estimator.kernel_arrays()), z0)

    @property
    def has_accel(self) -> bool:
        """True when a channel is an accelerometer (the loops compute the accelerations)."""
        return bool(self.sensors.has_accel)
