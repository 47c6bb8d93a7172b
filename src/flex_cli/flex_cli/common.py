"""What every ``flexarm`` command module shares: exit codes, the one-line user error, the
parser classes and the common options.

:mod:`flex_cli.main` (the entry point) and each ``cli_*`` command module import these from
here, so the command modules never import the entry point back (no import cycle).
"""

from __future__ import annotations

import argparse
import sys

__all__ = ["EXIT", "HelpFormatter", "Parser", "UserError", "add_common", "add_runner_options",
           "err", "make_runner", "note", "subparser"]

#: Exit codes of flexarm (and of the run script and the plant).
EXIT = {"ok": 0, "failed": 1, "usage": 2, "diverged": 3, "stalled": 4, "timeout": 124,
        "interrupted": 130}


class UserError(Exception):
    """Bad input from the user: printed as one line, exit code 2 (or ``code``)."""

    def __init__(self, text: str, code: int = 2):
        super().__init__(text)
        self.code = code


class HelpFormatter(argparse.HelpFormatter):
    """Shows each option's default (unless None, a flag, or the help already says it)."""

    def __init__(self, prog):
        super().__init__(prog, max_help_position=32, width=99)

    def _get_help_string(self, action):
        text = action.help or ""
        if ("default" in text or action.default in (None, False, argparse.SUPPRESS)
                or action.option_strings == [] or isinstance(action.default, bool)):
            return text
        return f"{text} (default: {action.default})"


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line (and exit code 2)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def err(msg: str) -> None:
    """Print one error line on stderr."""
    print(f"flexarm: error: {' '.join(str(msg).split())}", file=sys.stderr)


def note(args, msg: str) -> None:
    """Progress or information on stderr, unless ``--quiet``."""
    if not getattr(args, "quiet", False):
        print(msg, file=sys.stderr, flush=True)


def add_common(p: argparse.ArgumentParser, json_flag: bool = True) -> None:
    """Options every command takes: --domain-id, --quiet (and --json)."""
    p.add_argument("--domain-id", type=int, metavar="N", default=None,
                   help="ROS domain to use (default: $ROS_DOMAIN_ID, else 0; `run` picks a "
                        "free one)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress on stderr")
    if json_flag:
        p.add_argument("--json", action="store_true",
                       help="machine-readable JSON on stdout instead of the summary")


def subparser(sub, name: str, help_text: str, **kw) -> argparse.ArgumentParser:
    """A subcommand parser with the common options and defaults shown in --help."""
    p = sub.add_parser(name, help=help_text, description=help_text,
                       formatter_class=HelpFormatter, **kw)
    return p


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def _scheduler(text: str) -> str:
    from flex_analysis.jobs import JobsError, parse_scheduler

    try:
        return parse_scheduler(text)
    except JobsError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("--scheduler: ")) from None


def add_runner_options(p: argparse.ArgumentParser, jobs_default: int) -> None:
    """Where the jobs of compare, sweep and study run, and their result cache:
    --jobs, --scheduler, --cache, --no-cache (:mod:`flex_analysis.jobs`)."""
    p.add_argument("--jobs", type=_positive, default=jobs_default, metavar="N",
                   help="local worker processes (1: in this process)")
    p.add_argument("--scheduler", type=_scheduler, default=None, metavar="ADDRESS",
                   help="run the jobs on Dask: tcp://HOST:PORT (a running `dask scheduler`) "
                        "or local:N (a cluster of N processes on 127.0.0.1); default: the "
                        "local pool of --jobs processes")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--cache", default=None, metavar="DIR",
                   help="result cache folder (default: OUT/cache); a rerun runs only the "
                        "jobs missing there")
    g.add_argument("--no-cache", action="store_true",
                   help="run every job; read and store no result")


def make_runner(args, out_dir):
    """The job runner of ``args`` (:func:`add_runner_options`), checked before anything
    runs: a cache folder that cannot be written or a scheduler that does not answer is a
    :class:`UserError` (one line, exit code 2)."""
    from pathlib import Path

    from flex_analysis.jobs import Cache, JobsError, Runner

    folder = None if args.no_cache else Path(args.cache or Path(out_dir) / "cache")
    runner = None
    try:
        runner = Runner(workers=args.jobs, scheduler=args.scheduler,
                        progress=not getattr(args, "quiet", False))
        runner.n_workers()  # connects to (or starts) the Dask scheduler now
        if folder is not None:
            runner.cache = Cache(folder)
    except JobsError as exc:
        if runner is not None:
            runner.close()
        raise UserError(str(exc)) from None
    return runner
