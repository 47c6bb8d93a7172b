"""Offline plant demo: a torque pulse at joint 1 from rest (no ROS, no controller)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flex_plant_sim.model import ArmModel
from flex_plant_sim.params import ArmParams
from flex_plant_sim.sim import Simulator

__all__ = ["plot_pulse", "pulse_response"]


def pulse_response(params: ArmParams | None = None, torque: float = 0.1, width: float = 0.2,
                   duration: float = 3.0, dt: float = 1e-3) -> dict:
    """Open-loop response to a rectangular torque pulse at joint 1.

    Parameters
    ----------
    params : ArmParams
        Arm parameters (default Table I).
    torque : float
        Pulse height [N m] on joint 1 (joint 2 gets none).
    width : float
        Pulse length [s].
    duration : float
        Simulated time [s].
    dt : float
        Sample (and torque hold) period [s].

    Returns
    -------
    dict
        t [s], u [N m] (n, 2), delta [rad] (n, 2), tip_deflection [m] (n, 2), theta [rad].
    """
    model = ArmModel(params)
    sim = Simulator(model)
    sim.reset()
    n = int(round(duration / dt))
    t, u_log, delta, tip, theta = [], [], [], [], []
    for k in range(n + 1):
        tk = k * dt
        u = np.array([torque if tk < width else 0.0, 0.0])
        st = sim.state
        t.append(tk)
        u_log.append(u)
        delta.append(st.delta)
        tip.append(model.tip_deflections(sim.x))
        theta.append(st.theta)
        if k < n:
            sim.step(u, dt)
    return {k: np.asarray(v) for k, v in
            dict(t=t, u=u_log, delta=delta, tip_deflection=tip, theta=theta).items()}


def plot_pulse(out_dir, params: ArmParams | None = None, **kw) -> Path:
    """Write ``pulse_response.png`` (tip and joint deflections) into ``out_dir``."""
    from matplotlib.figure import Figure

    r = pulse_response(params, **kw)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    fig = Figure(figsize=(7.0, 5.2), layout="constrained")
    ax = fig.subplots(3, 1, sharex=True)
    ax[0].plot(r["t"], r["u"][:, 0], color="k")
    ax[0].set_ylabel("$u_1$ [N m]")
    ax[0].set_title("Torque pulse at joint 1 from rest (open loop)")
    for i, c in ((0, "tab:blue"), (1, "tab:red")):
        ax[1].plot(r["t"], 1e3 * r["tip_deflection"][:, i], color=c, label=f"$v_{i + 1}(l)$")
        ax[2].plot(r["t"], 1e3 * r["delta"][:, i], color=c, label=rf"$\delta_{i + 1}$")
    ax[1].set_ylabel("tip deflection [mm]")
    ax[2].set_ylabel("joint deflection [mrad]")
    ax[2].set_xlabel("time $t$ [s]")
    for a in ax:
        a.grid(True, ls=":")
    ax[1].legend(loc="upper right")
    ax[2].legend(loc="upper right")
    path = out / "pulse_response.png"
    fig.savefig(path, dpi=150)
    return path
