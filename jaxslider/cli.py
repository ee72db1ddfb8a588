"""The `jaxslider` command line. Each verb lives in `jaxslider/commands/<verb>.py` and exposes
``register(subparsers)``; bad input exits with code 2 and a one-line message, no traceback."""
from __future__ import annotations

import argparse
import importlib
import sys

VERBS = ("simulate", "gains", "validate", "export", "tune", "robustness", "bench")


class CLIError(Exception):
    """Bad input: printed as one line, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="jaxslider", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    for verb in VERBS:
        try:
            module = importlib.import_module(f"jaxslider.commands.{verb}")
        except ModuleNotFoundError as exc:  # a verb not built yet
            if exc.name and exc.name.startswith("jaxslider.commands"):
                continue
            raise
        module.register(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    from .simulate import RolloutError
    try:
        return int(args.func(args) or 0)
    except (CLIError, ValueError, KeyError, OSError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f"jaxslider {args.verb}: error: {msg}", file=sys.stderr)
        return 2
    except RolloutError as exc:
        print(f"jaxslider {args.verb}: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"jaxslider {args.verb}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
