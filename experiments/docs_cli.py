"""Write the command-line reference of the docs site from the parser itself.

    python experiments/docs_cli.py            # writes docs/cli/<command>.md
    python experiments/docs_cli.py --check    # exit 1 where a page differs from the parser

One page a subcommand: its ``--help`` as the parser prints it (88 columns), so the pages
list exactly the options the command takes. ``tests/test_docs.py`` checks that the pages
are fresh.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PAGES = ROOT / "docs" / "cli"
WIDTH = 88


def pages() -> dict[str, str]:
    """``{file name: Markdown}``: an index and one page a subcommand."""
    os.environ["COLUMNS"] = str(WIDTH)  # argparse wraps to the terminal's width
    from inerjax.cli import SUBCOMMANDS, build_parser

    parser = build_parser()
    (commands,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    out = {}
    index = ["# The command line", "", "```text", parser.format_help().rstrip(), "```", ""]
    helps = {a.dest: a.help for a in commands._choices_actions}  # the one-line summaries
    for module in SUBCOMMANDS:
        name = module.__name__.rsplit(".", 1)[1]
        sub = commands.choices[name]
        index.append(f"- [`inerjax {name}`]({name}.md): {helps[name]}")
        out[f"{name}.md"] = "\n".join(
            [f"# inerjax {name}", "", "```text", sub.format_help().rstrip(), "```", ""]
        )
    out["index.md"] = "\n".join(index) + "\n"
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="only compare; exit 1 on a stale page")
    args = ap.parse_args(argv)
    stale = []
    for name, text in pages().items():
        path = PAGES / name
        if args.check:
            if not path.exists() or path.read_text() != text:
                stale.append(name)
        else:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
    if stale:
        print(f"stale: {' '.join(stale)} (python experiments/docs_cli.py rewrites them)")
    return 1 if stale else 0


if __name__ == "__main__":
    sys.exit(main())
