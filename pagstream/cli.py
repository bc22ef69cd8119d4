"""The ``pagstream`` command line: the top-level parser, the table of commands, error -> exit code.

Each command's parser and runner live with the module that owns it (``pagstream.recorders.commands``,
``pagstream.analyzers.commands``); only the module of the command given is imported, so
``pagstream --help`` loads no adapter.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from . import __version__
from .errors import PagstreamError

__all__ = ["COMMANDS", "abandon_thread", "build_parser", "entry", "main"]

_abandoned: list[str] = []


def abandon_thread(what: str) -> None:
    """Say that a thread is left blocked in a library's native call that did not return in time
    (e.g. a server's stop waiting on a client that stopped reading). The executable then ends with
    ``os._exit`` once its output is flushed: such a thread returning while the interpreter shuts
    down would abort the process (a forced unwind through the library's frames)."""
    _abandoned.append(what)


_RECORDERS = "pagstream.recorders.commands"
_ANALYZERS = "pagstream.analyzers.commands"
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": (_ANALYZERS, "the bundled recordings to pagstream-demo.rrd, with a per-run summary"),
    "review": (_ANALYZERS, "recordings to Rerun: a .rrd file, a viewer by URL, or a web viewer on 127.0.0.1"),
    "encode": (_ANALYZERS, "print (or write) the grammar of recordings"),
    "import": (_RECORDERS, "convert other formats (HIRO trial folders, ROS 1/2 bags) to pagstream recordings"),
    "train": (_ANALYZERS, "train a behavior, outcome or failure-kind model on recordings"),
    "evaluate": (_ANALYZERS, "the paper's protocol, a trained model on unseen recordings, and the online metrics"),
    "replay": (_RECORDERS, "publish recordings on zenoh as live robots"),
    "record": (_RECORDERS, "write every pag/** stream seen on zenoh to MCAP"),
    "recover": (_RECORDERS, "salvage a recording that was killed before it finished"),
    "analyze": (_ANALYZERS, "encode and classify robots live (zenoh) or from MCAP; out to zenoh, MCAP and Rerun"),
    "status": (_ANALYZERS, "the live analyzers and analyzer groups, and the robots each member serves"),
    "router": (_RECORDERS, "a zenoh router for robots and analyzers on several machines"),
    "ros2": (_RECORDERS, "ROS 2 over rmw_zenoh: list the topics and types a ROS 2 system shows"),
    "bench": (_ANALYZERS, "throughput figures as ratios against a same-process baseline"),
}
"""Command name -> (module that owns it, one-line summary). The module has ``register(sub, name, summary)``."""


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; ``command``'s own options are declared (its module imported) only when named."""
    top = argparse.ArgumentParser(
        prog="pagstream",
        description="Action grammar (Frenet-frame Direct Curve Coding) of robot end-effector motion, "
        "from MCAP recordings or live zenoh streams, to zenoh, MCAP and Rerun.",
        epilog="Example: pagstream encode recordings/20121127-HIROSA-S-02.mcap --encoder ff --base 19; "
        "pagstream COMMAND --help for a command's options",
    )
    top.add_argument("--version", action="version", version=f"pagstream {__version__}")
    top.add_argument("-v", "--verbose", action="store_true", help="log debug messages")
    sub = top.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (module, summary) in COMMANDS.items():
        if name == command:
            importlib.import_module(module).register(sub, name, summary)
        else:
            sub.add_parser(name, help=summary, add_help=False)
    return top


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), None)
    try:  # a Ctrl-C while the command's modules load (seconds for some) is an interruption too
        args = build_parser(command if command in COMMANDS else None).parse_args(argv)
        logging.basicConfig(
            level=logging.DEBUG if args.verbose else logging.INFO, format="pagstream: %(levelname)s: %(message)s"
        )
        return int(args.run(args) or 0)
    except PagstreamError as err:
        print(f"pagstream: error: {err}", file=sys.stderr)
        return 2
    except BrokenPipeError:
        return 0
    except KeyboardInterrupt:
        return 130
    except OSError as err:  # a file or folder the user named: one line, never a traceback
        where = f"{err.filename}: " if err.filename else ""
        print(f"pagstream: error: {where}{err.strerror or err}", file=sys.stderr)
        return 2


def entry() -> None:
    """The ``pagstream`` executable: :func:`main` with stdout kept for what pagstream prints.

    zenoh's Rust logger writes to file descriptor 1, which would mix its log lines into the JSON
    and tables a user pipes on (``analyze --json | jq``); fd 1 becomes stderr and ``sys.stdout``
    keeps the original stdout, so every log line goes to stderr."""
    try:
        sys.stdout.flush()
        out = os.dup(1)
        os.dup2(2, 1)
    except (OSError, ValueError, AttributeError):  # stdout or stderr closed: nothing to keep apart
        sys.exit(main())
    line = 1 if os.isatty(out) else -1
    sys.stdout = open(out, "w", buffering=line, encoding=sys.stdout.encoding, errors=sys.stdout.errors)
    code = main()
    try:
        sys.stdout.flush()
    except BrokenPipeError:  # the reader left (``| head``): as main says, not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), out)  # so the flush at exit has nowhere to fail
    except OSError as err:  # a full disk: what was printed is not all there
        os.dup2(os.open(os.devnull, os.O_WRONLY), out)
        if not code:  # else main has said why already
            print(f"pagstream: error: stdout: {err.strerror or err}", file=sys.stderr)
            code = 2
    if _abandoned:
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    entry()
