"""The ``cotrans`` command line.

Subcommands (more arrive with the daemon, controller process and emulator issues):

* ``cotrans paper dc-motor --out DIR [--json FILE]`` — the paper's §6 DC-motor study: figures like
  Figs. 4–6 and the table of outcomes per case;
* ``cotrans profile show [--profile FILE] [--set name=value …]`` — print a controller profile as it
  resolves (defaults, file, overrides), or the error naming the bad field.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import Any, Sequence

COLUMNS = (
    ("max_abs_error", "max|e| deg/s"),
    ("frac_outside", "t(|e|>emax)"),
    ("mean_gain", "mean u+ V"),
    ("max_gain", "max u+ V"),
    ("rms_control", "rms u V"),
    ("chattering_band", "band deg/s"),
    ("chattering_bound", "(20) deg/s"),
    ("frac_active", "t(active)"),
)


def format_table(rows: dict[str, dict[str, float]]) -> str:
    """A fixed-width text table of the DC-motor metrics."""
    head = f"{'case':<14}" + "".join(f"{label:>14}" for _, label in COLUMNS)
    lines = [head, "-" * len(head)]
    for name, m in rows.items():
        lines.append(f"{name:<14}" + "".join(f"{m[key]:>14.3f}" for key, _ in COLUMNS))
    return "\n".join(lines)


def cmd_paper_dc_motor(args: argparse.Namespace) -> int:
    from sim_backend.dc_motor import run_paper_cases
    from sim_backend.paper_figures import write_figures

    traces, table = run_paper_cases(duration_s=args.duration)
    paths = write_figures(traces, Path(args.out))
    print(format_table(table))
    for p in paths:
        print(f"wrote {p}")
    if args.json:
        jp = Path(args.json)
        jp.parent.mkdir(parents=True, exist_ok=True)
        jp.write_text(json.dumps({"cases": table}, indent=2) + "\n")
        print(f"wrote {jp}")
    return 0


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (tuple, list)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def profile_as_toml(config: Any) -> str:
    """Render a ControllerConfig as TOML (top-level fields first, then one table per section)."""
    top, sections = [], []
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if dataclasses.is_dataclass(value):
            body = "\n".join(f"{g.name} = {_toml_value(getattr(value, g.name))}" for g in dataclasses.fields(value))
            sections.append(f"[{f.name}]\n{body}")
        else:
            top.append(f"{f.name} = {_toml_value(value)}")
    return "\n".join(top) + "\n\n" + "\n\n".join(sections) + "\n"


def cmd_profile_show(args: argparse.Namespace) -> int:
    from controller.config import load_config, parse_override
    from controller.errors import ConfigError

    try:
        overrides = dict(parse_override(s) for s in args.set)
        config = load_config(args.profile, overrides)
    except ConfigError as exc:
        print(f"cotrans: {exc}", file=sys.stderr)
        return 2
    sys.stdout.write(profile_as_toml(config))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="cotrans", description="human-robot cooperative transport")
    sub = parser.add_subparsers(dest="command", required=True)

    paper = sub.add_parser("paper", help="reproductions of the paper's studies")
    paper_sub = paper.add_subparsers(dest="study", required=True)
    dc = paper_sub.add_parser("dc-motor", help="§6: one-side vs conventional SMC, FSG vs ASG on a DC motor")
    dc.add_argument("--out", required=True, help="directory for fig4.png, fig5.png, fig6.png")
    dc.add_argument("--json", help="also write the table as JSON here")
    dc.add_argument("--duration", type=float, default=6.0, help="simulated time per case (s), default 6")
    dc.set_defaults(func=cmd_paper_dc_motor)

    profile = sub.add_parser("profile", help="controller profiles")
    profile_sub = profile.add_subparsers(dest="action", required=True)
    show = profile_sub.add_parser("show", help="print a profile as it resolves")
    show.add_argument("--profile", help="a profile TOML file (default: the paper's §8.2 set)")
    show.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override one field")
    show.set_defaults(func=cmd_profile_show)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return int(args.func(args))


if __name__ == "__main__":
    raise SystemExit(main())
