"""The `jaxslider` console script. Importing the package imports JAX (about a second); a Ctrl-C in
that window would otherwise end in a traceback from inside an import, or be lost. Until the command
line takes over (`jaxslider.cli.main`, which turns Ctrl-C into one line and exit code 130 and lets
`tune` checkpoint first), SIGINT ends the process at once with that line."""
import os
import signal
import sys


def _interrupted(signum, frame):
    sys.stderr.write("jaxslider: interrupted\n")
    sys.stderr.flush()
    os._exit(130)


def main():
    signal.signal(signal.SIGINT, _interrupted)
    from jaxslider.cli import main as cli_main  # imports JAX

    signal.signal(signal.SIGINT, signal.default_int_handler)
    return cli_main()


if __name__ == "__main__":
    sys.exit(main())
