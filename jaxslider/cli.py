"""The `jaxslider` command line. Each verb lives in `jaxslider/commands/<verb>.py` and exposes
``register(subparsers)``; bad input exits with code 2 and a one-line message, no traceback.

Exit codes (`EXIT_CODES`, the help's epilog): 0 done; 1 the rollout diverged (RolloutError); 2 bad
input (nothing written); 3 a requirement not met (`tune`); 70 an internal error (a bug: one line, the
traceback only with JAXSLIDER_TRACEBACK=1); 130 interrupted.
"""
from __future__ import annotations

import argparse
import importlib
import os
import re
import sys

VERBS = ("simulate", "gains", "stage", "identify", "excite", "compare", "validate", "export", "tune", "robustness", "study", "bench")
EXIT_INTERNAL = 70  # EX_SOFTWARE
EXIT_CODES = """exit codes: 0 done; 1 the rollout diverged; 2 bad input (nothing written); 3 a requirement
not met (tune: the best gains are still written); 70 an internal error; 130 interrupted"""

# '-1e-4', '-.5', '-3', '-inf', '-nan' are values, not options (argparse's own matcher misses the
# exponent form, so `--dt -1e-4` read as an option); the value is then refused by its range
_NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)


class CLIError(Exception):
    """Bad input: printed as one line, exit code 2."""


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (`jaxslider VERB: error: ...`), exit code 2.
    Its subparsers are of the same class (add_subparsers passes it on)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBER

    def error(self, message):
        message = " ".join(str(message).split())
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="jaxslider", epilog=EXIT_CODES, formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Simulate, tune, study and export the sliding-mode controller of a linear-motor stage.\n"
                    "jaxslider VERB --help: each verb's options.")
    sub = parser.add_subparsers(dest="verb", required=True, metavar="VERB")
    parser.verbs = sub.choices  # {verb: its parser}
    for verb in VERBS:
        try:
            module = importlib.import_module(f"jaxslider.commands.{verb}")
        except ModuleNotFoundError as exc:  # a verb not built yet
            if exc.name and exc.name.startswith("jaxslider.commands"):
                continue
            raise
        module.register(sub)
    return parser


def _verb(argv) -> str:
    """The verb named in argv, for messages printed before argparse has run."""
    args = sys.argv[1:] if argv is None else list(argv)
    return next((a for a in args if a in VERBS), "")


def main(argv=None) -> int:
    label = "jaxslider"
    try:  # Ctrl-C while JAX and the verbs are imported is an interrupt too, not a traceback
        label = f"jaxslider {_verb(argv)}".rstrip()
        parser = build_parser()
        args, extra = parser.parse_known_args(argv)
        if extra:  # said by the verb's parser, so the message names the verb
            parser.verbs[args.verb].error(f"unrecognized arguments: {' '.join(extra)}")
        label = f"jaxslider {args.verb}"
        from .loop import RolloutError
        try:
            return int(args.func(args) or 0)
        except BrokenPipeError:
            raise
        except (CLIError, ValueError, KeyError, OSError) as exc:
            msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            msg = " ".join(str(msg).split())  # one line, whatever the message held
            print(f"{label}: error: {msg}", file=sys.stderr)
            return 2
        except RolloutError as exc:
            print(f"{label}: {' '.join(str(exc).split())}", file=sys.stderr)
            return 1
    except KeyboardInterrupt:
        print(f"{label}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # the reader of stdout went away (`| head`): nothing more to say
        try:
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        except OSError:
            pass
        return 0
    except Exception as exc:  # a bug: one line for the user; the traceback on request
        if os.environ.get("JAXSLIDER_TRACEBACK"):
            raise
        text = " ".join(str(exc).split())
        text = text if len(text) <= 300 else text[:297] + "..."
        print(f"{label}: internal error: {type(exc).__name__}: {text} "
              f"(please report it; JAXSLIDER_TRACEBACK=1 shows the traceback)", file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
