"""``flexarm``: one command for the experiment, the ROS tools and the analyses.

Conventions (docs/RUNNING.md, "Commands"): every command prints a short human summary on
stdout; ``--json`` (where a command has it) prints machine output with a stable schema
instead; progress and logs go to stderr (``--quiet`` silences progress). A bad argument,
file or value stops with one line ``flexarm: error: ...`` naming it and what is expected,
exit code 2, never a traceback.
Exit codes: 0 ok, 1 failure, 2 usage or input error, 3 the run diverged (left its
envelope), 4 the run stalled, 124 timeout, 130 interrupted.
"""

from __future__ import annotations

import argparse
import os
import sys

from .common import EXIT, HelpFormatter, Parser, UserError, err

__all__ = ["DESCRIPTION", "EPILOG", "EXIT", "UserError", "build_parser", "main"]

#: What ``flexarm --help`` says above and below the commands: plain text (argparse prints
#: it as it is, so no reStructuredText markup from the module docstring).
DESCRIPTION = "flexarm: one command for the experiment, the ROS tools and the analyses."
EPILOG = ("Each command has --help. Every command prints a short summary on stdout; --json "
          "(where a command has it) prints machine output instead; progress goes to stderr "
          "(--quiet silences it). "
          "Exit codes: 0 ok, 1 failure, 2 usage or input error, 3 the run diverged, 4 the "
          "run stalled, 124 timeout, 130 interrupted. Reference: docs/RUNNING.md.")


def build_parser() -> argparse.ArgumentParser:
    """The ``flexarm`` argument parser (every command module registers its commands)."""
    from . import analysis as cli_analysis
    from . import bag as cli_bag
    from . import run as cli_run
    from . import study as cli_study

    ap = Parser(prog="flexarm", description=DESCRIPTION, epilog=EPILOG,
                formatter_class=HelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    cli_run.add_commands(sub)
    try:
        from . import ros as cli_ros
    except ImportError:  # pragma: no cover - the ROS tools are part of the package
        cli_ros = None
    if cli_ros is not None:
        cli_ros.add_commands(sub)
        from . import goal as cli_goal
        from . import lifecycle as cli_lifecycle

        cli_goal.add_commands(sub)
        cli_lifecycle.add_commands(sub)
    cli_bag.add_commands(sub)
    cli_analysis.add_commands(sub)
    cli_study.add_commands(sub)
    return ap


def _quiet_warnings() -> None:
    """No library warnings on the user's terminal (numpy/matplotlib RuntimeWarnings)."""
    import warnings

    warnings.simplefilter("ignore")
    os.environ.setdefault("PYTHONWARNINGS", "ignore")


def main(argv=None) -> int:
    """Entry point of ``flexarm``."""
    _quiet_warnings()
    ap = build_parser()
    a = ap.parse_args(argv)
    if getattr(a, "domain_id", None) is not None:
        if not 0 <= a.domain_id <= 232:
            err(f"--domain-id: expected 0..232, got {a.domain_id}")
            return EXIT["usage"]
        os.environ["ROS_DOMAIN_ID"] = str(a.domain_id)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    from flex_analysis.animate import AnimateError
    from flex_bringup.runs import RunInputError
    from flex_msgs_util.bag import BagError
    from flex_msgs_util.params import ConfigError
    from flex_plant_sim.params import ParamError

    try:
        return int(a.func(a) or 0)
    except (UserError, RunInputError, AnimateError) as exc:
        err(str(exc))
        return exc.code
    except (ParamError, ConfigError, BagError, FileNotFoundError, IsADirectoryError,
            NotADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        err(str(exc))
        return EXIT["usage"]
    except KeyboardInterrupt:
        err("interrupted")
        return EXIT["interrupted"]
    except BrokenPipeError:  # e.g. `flexarm modes --json | head`
        sys.stdout = open(os.devnull, "w")  # noqa: SIM115 - silence the interpreter's flush
        return 0


if __name__ == "__main__":
    # Run the package's module, not this __main__ copy (one module object per name).
    from .main import main as _main

    sys.exit(_main())
