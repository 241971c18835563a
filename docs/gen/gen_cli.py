"""The CLI reference, from the argparse parsers themselves (`formation_mj.cli._parser` and the
gap table's own parser): one source for what `--help` prints and what this page says."""

from __future__ import annotations

import argparse

import common


def gap_module():
    return common.module("formation_mj.studies.gap")


def _cell(text) -> str:
    return common.escape_html(str(text).replace("|", "\\|").replace("\n", " "))


def _options(parser: argparse.ArgumentParser) -> list[str]:
    rows = ["| option | default | meaning |", "| --- | --- | --- |"]
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        if action.option_strings:
            name = ", ".join(action.option_strings)
            if action.nargs != 0:
                metavar = action.metavar or (
                    "{" + ",".join(map(str, action.choices)) + "}" if action.choices else action.dest.upper())
                name += f" {metavar}"
        else:
            name = action.metavar or action.dest
            if action.choices:
                name += " {" + ",".join(map(str, action.choices)) + "}"
        if action.default is None or action.default is argparse.SUPPRESS or action.nargs == 0:
            default = "" if action.nargs == 0 else "not set"
        else:
            default = f"`{action.default}`"
        help_text = (action.help or "") % {"default": action.default, "prog": parser.prog} \
            if action.help and "%(" in action.help else (action.help or "")
        rows.append(f"| `{_cell(name)}` | {default} | {_cell(help_text)} |")
    return rows


def _section(title: str, parser: argparse.ArgumentParser, summary: str | None) -> list[str]:
    lines = [f"## `{title}`", ""]
    if summary:
        lines += [summary[0].upper() + summary[1:] + ".", ""]
    if parser.description:
        lines += [common.escape_html(parser.description), ""]
    lines += ["```text", parser.format_usage().strip(), "```", ""]
    lines += _options(parser) + [""]
    if parser.epilog:
        lines += [parser.epilog, ""]
    return lines


def generate() -> list:
    from formation_mj import cli

    parser = cli._parser()
    doc = (cli.__doc__ or "").split("\n\n", 1)  # the title paragraph, then outputs and exit status
    lines = ["# Command line", "",
             "Every `formation-mj` command with its options, as `formation-mj COMMAND --help` prints "
             "them (this page is generated from the same argparse parser). `python -m formation_mj` "
             "and `.venv/bin/formation-mj` are the same program.", "",
             "```text", parser.format_usage().strip(), "```", ""]
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help for c in sub._choices_actions}
    for name, child in sub.choices.items():
        if name == "gap":
            child = gap_module()._parser()
        lines += _section(f"formation-mj {name}", child, helps.get(name))
    if len(doc) > 1:
        lines += ["## Outputs and exit status", "", "From `formation_mj.cli`'s docstring:", "",
                  common.escape_html(doc[1].strip().replace("``", "`")), ""]
    lines.append(common.footer("docs/gen/gen_cli.py"))
    return [common.write("cli.md", "\n".join(lines))]
