"""``flexarm study``: the whole study (claims per configuration, learning, trade-offs, Monte
Carlo, scenarios), without ROS."""

from __future__ import annotations

import argparse
import json
import os
from pathlib import Path

from .common import add_common, add_runner_options, make_runner, note, subparser

__all__ = ["add_commands", "cmd_study", "summary_lines"]


def _sizes(text: str) -> dict:
    try:
        v = json.loads(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}") from None
    if not isinstance(v, dict):
        raise argparse.ArgumentTypeError(f"expected a JSON object, got {text!r}")
    return v


def summary_lines(data: dict) -> list[str]:
    """The human summary of a study: per configuration the claims that hold, then the
    generated conclusions."""
    m = data.get("meta", {})
    lines = [f"study ({'quick' if m.get('quick') else 'full'}): {m.get('n_jobs')} jobs, "
             f"{(m.get('wall_s') or 0):.0f} s"]
    for name, c in (data.get("claims") or {}).items():
        if not c or not c.get("claims"):
            continue
        held = [x["id"] for x in c["claims"] if x["holds"]]
        lines.append(f"  {name}: {c['n_holds']}/{c['n_applicable']} claims hold"
                     + (f" ({', '.join(held)})" if held else ""))
    lines.append("conclusions:")
    lines += [f"  - {c}" for c in data.get("conclusions", [])]
    if data.get("errors"):
        lines.append(f"{len(data['errors'])} job(s) failed: see study.md")
    return lines


def cmd_study(a) -> int:
    """Run :func:`flex_analysis.study.study` and print its summary (or its JSON)."""
    from flex_analysis import study

    out = Path(a.out)
    with make_runner(a, out) as runner:
        note(a, f"study: writing {out} ({'quick' if a.quick else 'full'} plan, on "
                f"{runner.describe()})")
        data = study.study(out, quick=a.quick, progress=not a.quiet, runner=runner,
                           sizes=a.sizes, figures=not a.no_figures)
    if a.json:
        print(json.dumps(data, indent=2, ensure_ascii=False))
    else:
        print("\n".join(summary_lines(data)))
        print(f"report: {out / 'study.md'}")
    return 1 if data.get("errors") else 0


def add_commands(sub) -> None:
    """Register ``study``."""
    p = subparser(sub, "study", "the study: claims per configuration, NN learning, sensor "
                  "margins, trade-offs, Monte Carlo, scenarios (study.md, study.json)")
    p.add_argument("--out", default="out/study", metavar="DIR", help="report folder")
    p.add_argument("--quick", action="store_true",
                   help="reduced plan (one seed, fewer runs; a few minutes on 2 cores)")
    p.add_argument("--no-figures", action="store_true",
                   help="write study.json and study.md only (about 10 s less; the figures "
                        "can be drawn later from study_raw.pkl: "
                        "flex_analysis.study.rebuild_report(DIR))")
    add_runner_options(p, os.cpu_count() or 1)
    # Entries replacing the plan's sizes (a JSON object; for tests: a smaller plan through the
    # very same command).
    p.add_argument("--sizes", type=_sizes, default=None, help=argparse.SUPPRESS)
    add_common(p)
    p.set_defaults(func=cmd_study)
