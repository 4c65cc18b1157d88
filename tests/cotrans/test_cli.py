"""The ``cotrans`` command line's shape: every subcommand is listed, and a command names itself in its errors."""

from __future__ import annotations

import argparse

import pytest

import cotrans.cli as cli
from cotrans.cli import COMMANDS, build_parser, main


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    (sub,) = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    return dict(sub.choices)


def test_cotrans_help_lists_every_subcommand(capsys) -> None:
    with pytest.raises(SystemExit) as exit_:
        main(["--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    names = list(_subcommands(build_parser()))
    assert names == [c.name for c in COMMANDS] and len(names) == 22
    for name in names:
        assert f"    {name} " in out or f"    {name}\n" in out, f"cotrans --help does not list {name}"


def test_the_modules_docstring_names_every_subcommand_and_every_group_member() -> None:
    doc = cli.__doc__
    for command in COMMANDS:
        assert f"``{command.name}" in doc, f"cli.py's docstring leaves out {command.name}"
        for child in command.subcommands:
            assert f"``{command.name} {child.name}``" in doc


def test_every_leaf_command_runs_a_command_function_and_a_group_requires_its_subcommand() -> None:
    parser = build_parser()
    for command in COMMANDS:
        p = _subcommands(parser)[command.name]
        if command.subcommands:
            assert command.run is None
            with pytest.raises(SystemExit):
                parser.parse_args([command.name])
            for child in command.subcommands:
                assert _subcommands(p)[child.name].get_default("func") is child.run
        else:
            assert p.get_default("func") is command.run and command.run.__name__.startswith("cmd_")


@pytest.mark.parametrize("argv", [["record", "x.mcap"], ["monitor", "--foxglove"]])
def test_a_bad_view_profile_exits_naming_the_command_and_the_flag(argv, tmp_path) -> None:
    missing = tmp_path / "missing.toml"
    with pytest.raises(SystemExit) as exit_:
        main([*argv, "--profile", str(missing)])
    assert str(exit_.value).startswith(f"cotrans {argv[0]}: --profile ") and str(missing) in str(exit_.value)


def test_the_zenoh_flags_are_the_same_on_every_operator_tool() -> None:
    parser = build_parser()
    for name in ("record", "monitor", "reset"):
        extra = ["x.mcap"] if name == "record" else []
        args = parser.parse_args([name, *extra, "--connect", "tcp/10.0.0.1:7447", "--mode", "client",
                                  "--zenoh-config", "z.json5", "--robot", "arm2"])
        assert (args.connect, args.mode, args.zenoh_config, args.robot) == (
            ["tcp/10.0.0.1:7447"], "client", "z.json5", "arm2")
        defaults = parser.parse_args([name, *extra])
        assert (defaults.connect, defaults.mode, defaults.zenoh_config, defaults.robot) == ([], "peer", None, "sawyer")
