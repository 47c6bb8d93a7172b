"""The Python API of flexarm, for notebooks and scripts.

Four calls cover what the ``flexarm`` commands do, and each returns data, not files to
parse:

* :func:`simulate` runs the closed loop offline (no ROS) and returns its
  :class:`~flex_chain.samples.Samples`;
* :func:`run_stack` runs the ROS 2 stack through the run script (every node its own process
  in the ``separate`` deployment), records it, and returns the run's summary, bag path and
  samples (:class:`StackRun`);
* :func:`load_bag` turns a recorded bag back into :class:`~flex_chain.samples.Samples`;
* :func:`study` runs the study of the paper and returns ``study.json``'s content.

``flex_bringup`` re-exports :func:`simulate`, :func:`run_stack`, :func:`load_bag`,
:class:`StackRun` and :class:`~flex_chain.samples.Samples`, imported on first use so that
``import flex_bringup`` stays cheap and ROS-free; :func:`study` is ``flex_bringup.api.study``
(``flex_analysis.study`` is the study's package) and is re-exported as ``run_study``. Nothing
here imports rclpy until :func:`run_stack` or :func:`load_bag` needs it.

Example (offline, a second of sim time)::

    >>> from flex_bringup import simulate                       # doctest: +SKIP
    >>> s = simulate("sclc", duration=1.0)                      # doctest: +SKIP
    >>> s.outcome, len(s), s.t[-1]                              # doctest: +SKIP
    ('finished', 1001, 1.0)
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from flex_msgs_util.names import DEFAULT_GAINS

__all__ = ["StackRun", "load_bag", "run_stack", "simulate", "study"]


def _params(params):
    """ArmParams from None (Table I), an ArmParams or a YAML path (ParamError names the
    field)."""
    from flex_plant_sim.params import ArmParams, load_params

    if params is None or isinstance(params, ArmParams):
        return params
    return load_params(str(params))


def simulate(controller: str = "snhc", gains: str = DEFAULT_GAINS, duration: float = 6.0, *,
             dt: float = 1e-3, params=None, **stack_options):
    """Run the closed loop offline (no ROS) and return every signal.

    The plant, trajectory and controllers are the objects the ROS nodes wrap
    (:func:`flex_chain.closed_loop.build_stack`), run in the lockstep stack's order by
    :func:`flex_chain.closed_loop.run_offline`: the same numbers as a lockstep run of the
    stack.

    Parameters
    ----------
    controller : {'snhc', 'sclc'}
        SNHC (NN slow part + H∞ fast part) or SCLC (computed torque + LQR).
    gains : {'paper', 'tuned'}
        Parameter set of the controllers (docs/PARAMETER_SETS.md).
    duration : float
        Sim time [s].
    dt : float
        Control period [s].
    params : ArmParams or path, optional
        The arm: parameters, or an arm parameter YAML file (default: the paper's Table I).
    **stack_options
        Passed to :func:`~flex_chain.closed_loop.build_stack`: ``slow``, ``fast``
        (ablations), ``feedback``, ``tracking_error_max``, ``substeps``, ``slow_options``,
        ``design_params``, ``trajectory``, ...

    Returns
    -------
    Samples
        One row per control period; ``outcome`` says whether the run finished or left its
        envelope (``cause``, ``t_event_s``).

    Raises
    ------
    ValueError
        A bad choice (the message names it and the allowed values).
    flex_plant_sim.params.ParamError
        A bad parameter file (the message names the field).

    Examples
    --------
    >>> s = simulate("sclc", duration=0.5)                      # doctest: +SKIP
    >>> float(abs(s.theta_d - s.x[:, :2]).max()) < 0.01        # doctest: +SKIP
    True
    """
    from flex_chain.closed_loop import build_stack, run_offline

    stack = build_stack(controller, gains, params=_params(params), **stack_options)
    return run_offline(stack, duration=duration, dt=dt)


@dataclasses.dataclass
class StackRun:
    """What :func:`run_stack` returns.

    Attributes
    ----------
    summary : dict
        The run's ``summary.json`` (schema ``flexarm.run/1``, docs/RUNNING.md, "JSON schemas"):
        ``outcome``, ``metrics``, ``stack`` (steps, rtf, latency, ...), ``config``.
    bag : pathlib.Path
        The recorded bag (a rosbag2 MCAP folder).
    run_dir : pathlib.Path
        The run's folder (``bag/``, ``summary.json``, ``samples.npz``, ``logs/``, ``env.sh``,
        and ``figures/`` if asked for).
    samples : Samples
        The recording as :class:`~flex_chain.samples.Samples` (what :func:`load_bag` of
        ``bag`` gives).
    """

    summary: dict
    bag: Path
    run_dir: Path
    samples: object

    @property
    def outcome(self) -> str:
        """'finished', 'diverged', 'stalled' or 'stopped'."""
        return self.summary["outcome"]


def run_stack(controller: str = "snhc", gains: str = DEFAULT_GAINS, mode: str = "lockstep",
              duration: float = 6.0, *, deployment: str = "separate", out="out",
              run_dir=None, force: bool = False, params=None, plant_params=None,
              control_period: float | None = None, timeout: float | None = None,
              executor: str = "events", rt_priority: int | None = None,
              cpu: int | None = None, domain: int | None = None,
              foxglove: int | None = None, foxglove_host: str | None = None,
              figures: bool = False, progress: bool = False, on_start=None,
              plant: str = "sim", source: str = "", wait: float | None = None,
              stamps: str = "sim", jitter: float = 0.0, drop_rate: float = 0.0,
              repeat_rate: float = 0.0, theta0=None, sensors=None,
              allow_unobservable: bool = False) -> StackRun:
    """Run the ROS 2 stack (as ``flexarm run`` does), record it and summarise it.

    The run script starts the recorder and the nodes (:mod:`flex_bringup.runner`), waits
    for the plant to end the run, and stops everything; the bag is then read back, held to
    the plant's own account (:func:`flex_bringup.runs.check_bag_against_plant`) and
    summarised into ``summary.json``. No node outlives the call, also on an exception or
    Ctrl-C. ``flexarm run`` is a parser over this function.

    Parameters
    ----------
    controller : {'snhc', 'sclc'}
    gains : {'paper', 'tuned', 'residual'}
    mode : {'lockstep', 'realtime'}
        Lockstep (the plant waits for every answer: the numbers of :func:`simulate`) or
        real time (a steady timer, late answers counted).
    duration : float
        Sim time [s].
    deployment : {'separate', 'composed', 'chained'}
        A process per node, one process over topics, or one chained loop.
    out : path
        Parent folder: the run goes to ``out/<date-time>/`` (``out/latest`` points to it).
    run_dir : path, optional
        Write the run exactly here instead (must not exist or be empty, unless ``force``).
    force : bool
        Replace a non-empty ``run_dir``.
    params : path, optional
        Arm parameter YAML file of every node (default: Table I).
    plant_params : path, optional
        The arm the plant simulates when it differs from ``params`` (model error).
    control_period : float, optional
        [s] (default 1 ms).
    timeout : float, optional
        Wall-clock limit [s] (default 120 s + 50 s per sim second).
    executor : {'events', 'single'}
        rclpy executor of the nodes.
    rt_priority, cpu : int, optional
        SCHED_FIFO priority and CPU of the control loop (None: the defaults of
        :func:`flex_bringup.config.realtime_defaults`).
    domain : int, optional
        ROS domain (default ``ROS_DOMAIN_ID`` if set, else a free one).
    foxglove : int, optional
        Also start the Foxglove bridge on this port (0 = any free port): watch the run live.
    foxglove_host : str, optional
        Its address (default 127.0.0.1).
    figures : bool
        Also draw the paper-style figures into ``run_dir/figures`` (a few seconds).
    progress : bool
        The run script's log and the progress line on stderr.
    on_start : callable, optional
        ``on_start(run_dir)`` once the run's folder exists (the command prints it).
    plant : {'sim', 'external'}
        ``external``: the stack without the simulator, on the arm of the node ``source``
        (a driver publishing ``joint_states`` and reading ``torque_cmd``): the run waits up
        to ``wait`` s (default 30) for its first state, runs the paper motion from the
        measured posture for ``duration`` s of state time, then deactivates the controllers
        (zero torque). Real time and the separate deployment only (docs/HARDWARE.md).
    stamps : {'sim', 'clock'}
        The simulator's stamps: ``clock`` makes it behave as a driver (its ROS clock, its
        own timer, the newest command); ``jitter``, ``drop_rate``, ``repeat_rate`` make it
        misbehave as drivers do.
    theta0 : sequence of float, optional
        The simulator's initial link angles [rad] (default [0, 0]).
    sensors : path, optional
        A sensor YAML (``src/flex_plant_sim/config/sensors_*.yaml``): the stack on
        estimates. The plant (or the external arm's driver) publishes what the arm
        measures, the state estimator turns it into the state the trajectory and the
        controllers read; the metrics stay on the true state and ``summary['estimate']``
        says how good the estimate was (docs/SENSORS.md). Separate and composed
        deployments.
    allow_unobservable : bool
        Run the estimator even when the sensors cannot see the modes the controllers need
        (encoders only), on the model alone; else such a file is refused.

    Returns
    -------
    StackRun
        ``summary``, ``bag``, ``run_dir``, ``samples``. A run that left its envelope or
        stalled returns normally, with ``outcome`` 'diverged' or 'stalled'.

    Raises
    ------
    flex_bringup.runner.RunError
        The run script failed (``code``: 1 a node died, 2 a bad argument, 124 timeout); the
        text names the log folder.
    flex_bringup.runs.RunInputError
        ``run_dir`` exists and is not empty, ``plant_params`` has another mode count, or
        ``sensors`` is a bad sensor file or cannot see the modes (one line, code 2).
    flex_plant_sim.params.ParamError
        A bad arm parameter file (the message names the field).
    flex_msgs_util.params.ConfigError
        ``foxglove``: a port in use or a host that cannot be bound.
    TypeError
        ``params`` is not a path.
    KeyboardInterrupt
        Interrupted; the stack was stopped and the bag finalised.

    Examples
    --------
    >>> r = run_stack("sclc", duration=1.0, deployment="chained")  # doctest: +SKIP
    >>> r.outcome, r.summary["metrics"]["e1_rms_rad"] < 0.01       # doctest: +SKIP
    ('finished', True)
    """
    import json
    import os

    from flex_analysis.recording import bag_to_samples
    from flex_foxglove.options import DEFAULT_HOST, check_endpoint
    from flex_plant_sim.params import ArmParams

    from . import runner
    from .config import realtime_defaults
    from .runs import check_bag_against_plant, domain_of, prepare_run_dir, run_summary
    from .runs import plant_params as plant_arm

    for name, value in (("params", params), ("plant_params", plant_params)):
        if value is not None and not isinstance(value, str | os.PathLike):
            raise TypeError(f"{name}: expected the path of an arm parameter YAML file (the "
                            f"nodes read it), got {type(value).__name__}")
    arm = _params(params) or ArmParams()  # a bad file stops here, before any process starts
    plant_model = plant_arm(plant_params, arm)
    if sensors is not None:
        from .config import check_sensors
        from .runs import RunInputError

        if not isinstance(sensors, str | os.PathLike):
            raise TypeError(f"sensors: expected the path of a sensor YAML file, got "
                            f"{type(sensors).__name__}")
        try:
            check_sensors(str(sensors), str(params or ""),
                          control_period=control_period or 1e-3,
                          allow_unobservable=allow_unobservable)
        except ValueError as exc:  # SensorError, UnobservableError: one line
            text = str(exc).replace("or allow_unobservable to", "or --allow-unobservable to")
            raise RunInputError(f"--sensors: {text}") from None
    if foxglove is not None:
        check_endpoint(foxglove_host or DEFAULT_HOST, foxglove, port_field="foxglove",
                       host_field="foxglove_host")
    folder = prepare_run_dir(str(out), None if run_dir is None else str(run_dir), force)
    if on_start is not None:
        on_start(folder)
    rate = 1.0 / (control_period or 1e-3)
    config = {"controller": controller, "gains": gains, "mode": mode,
              "deployment": deployment, "duration_s": float(duration),
              "params_file": str(params or ""), "plant_params_file": str(plant_params or ""),
              "executor": executor, "rate_hz": rate, "plant": plant}
    if plant == "external":
        config["source"] = source
    if stamps != "sim" or jitter or drop_rate or repeat_rate:
        config.update(stamps=stamps, jitter=float(jitter), drop_rate=float(drop_rate),
                      repeat_rate=float(repeat_rate))
    if theta0 is not None:
        config["theta0"] = [float(v) for v in theta0]
    if sensors is not None:
        config["sensors"] = str(Path(sensors).resolve())
        config["allow_unobservable"] = bool(allow_unobservable)
    config["rt_priority"], config["cpu"] = realtime_defaults(mode, deployment, rt_priority,
                                                             cpu)
    bag = runner.run_experiment(
        controller, gains, mode, duration, params, folder, deployment=deployment,
        control_period=control_period, timeout=timeout, executor=executor,
        rt_priority=rt_priority, cpu=cpu, domain=domain, progress=progress,
        foxglove=foxglove, foxglove_host=foxglove_host, plant_params_file=plant_params,
        plant=plant, source=source, wait=wait, stamps=stamps, jitter=jitter,
        drop_rate=drop_rate, repeat_rate=repeat_rate, theta0=theta0, sensors=sensors,
        allow_unobservable=allow_unobservable)
    samples = bag_to_samples(bag, plant_model)  # tips and energy of the simulated arm
    check_bag_against_plant(samples, folder)
    samples.to_npz(folder / "samples.npz")
    drawn = []
    if figures and len(samples):
        from flex_analysis.compare import plot_figures

        drawn = plot_figures({controller.upper(): samples}, folder / "figures")
    dom = domain_of(folder)
    if dom is not None:
        config["domain_id"] = dom
    summary = run_summary(samples, config, folder, drawn)
    (folder / "summary.json").write_text(json.dumps(summary, indent=2))
    return StackRun(summary=summary, bag=Path(bag), run_dir=folder, samples=samples)


def load_bag(path, params=None):
    """Read a recorded run back into :class:`~flex_chain.samples.Samples`.

    Parameters
    ----------
    path : path
        The bag folder (or its ``.mcap`` file), or a run folder that holds ``bag/``.
    params : ArmParams or path, optional
        The arm that made the recording (for ``tip``, ``tip_deflection`` and ``energy``;
        default: Table I with the bag's number of modes).

    Returns
    -------
    Samples
        One row per recorded state (a resent state once); outcome and cause from the
        plant's last diagnostics.

    Raises
    ------
    FileNotFoundError, flex_msgs_util.bag.BagError
        No bag there (the message says what was expected).

    Examples
    --------
    >>> s = load_bag("out/latest")                              # doctest: +SKIP
    >>> s.outcome                                               # doctest: +SKIP
    'finished'
    """
    from flex_analysis.recording import bag_to_samples

    path = Path(path)
    if path.is_dir() and not (path / "metadata.yaml").exists() and (path / "bag").is_dir():
        path = path / "bag"  # a run folder
    return bag_to_samples(path, _params(params))


def study(out_dir, *, quick: bool = False, jobs: int | None = None,
          progress: bool = False, scheduler: str | None = None, cache=True,
          figures: bool = True) -> dict:
    """Run the study of the paper (``flexarm study``) and return ``study.json``'s content.

    Parameters
    ----------
    out_dir : path
        Where ``study.json``, ``study.md`` and the figures go (created if missing).
    quick : bool
        The reduced plan (87 jobs), same schema; the full plan has 3398 (a 1000-plant Monte
        Carlo).
    jobs : int, optional
        Worker processes (default: every core; 1 runs in this process).
    progress : bool
        Progress on stderr.
    scheduler : str, optional
        Run on Dask: ``tcp://HOST:PORT`` or ``local:N`` (docs/CLUSTER.md).
    cache : bool or path
        The result cache (True: ``out_dir/cache``; False: run everything); a rerun runs only
        what is missing.
    figures : bool
        Draw the figures (default; ``flexarm study --no-figures`` is False).

    Returns
    -------
    dict
        JSON-ready: the configurations, their metrics and the claims tables
        (docs/STUDY.md explains every number).

    Examples
    --------
    >>> res = study("out/study", quick=True)                    # doctest: +SKIP
    >>> sorted(res)[:3]                                         # doctest: +SKIP
    """
    import os

    from flex_analysis.study import study as run

    return run(out_dir, quick=quick, jobs=jobs or os.cpu_count(), progress=progress,
               scheduler=scheduler, cache=cache, figures=figures)
