"""The ``dsip`` command line.

Each verb lives in its own module under ``dsip_ros.commands`` and exposes
``register(subparsers)``; ``dsip bench`` targets live in ``dsip_ros/commands/bench_<target>.py``
and expose ``register_bench(bench_subparsers)``. Modules are discovered, so adding a verb never
touches this file. Verbs import their heavy dependencies (torch, rclpy, libsumo) lazily.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import signal
import sys

from dsip_ros import __version__, commands


class CliError(Exception):
    """A user-facing error: printed as ``dsip: <message>`` with exit code 2, no traceback."""


def _default_text(value: object) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if value is None or value == []:
        return "none"
    if isinstance(value, list | tuple):
        return " ".join(str(v) for v in value)
    return str(value)


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Every option's help ends with its default, unless the help already names it (many say how
    a default is chosen, e.g. "default: 10 with dsip"); flags show theirs as on / off. The help
    column starts far enough right that every verb's name fits before it (one line per verb)."""

    def __init__(self, prog: str, indent_increment: int = 2, max_help_position: int = 32,
                 width: int | None = None) -> None:
        super().__init__(prog, indent_increment, max_help_position, width)

    def add_argument(self, action: argparse.Action) -> None:
        super().add_argument(action)
        # argparse measures a verb's name at its group's indent, but prints it one indent deeper:
        # the longest name then wraps its help to the next line; measure it where it is printed
        if action.help is not argparse.SUPPRESS and isinstance(action, argparse._SubParsersAction):
            indent = self._current_indent + self._indent_increment
            for verb in action._get_subactions():
                self._action_max_length = max(self._action_max_length,
                                              len(self._format_action_invocation(verb)) + indent)

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (not action.option_strings or action.default is argparse.SUPPRESS or "default" in text.lower()
                or isinstance(action, argparse._VersionAction | argparse._HelpAction)):
            return text
        shown = _default_text(action.default).replace("%", "%%")
        return f"{text} (default: {shown})" if text else f"(default: {shown})"


class Parser(argparse.ArgumentParser):
    """The parser of ``dsip`` and of every verb (sub-parsers inherit the class): the help formatter
    above unless a verb names another."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)


def _modules(prefix: str = "") -> list[str]:
    names = sorted(m.name for m in pkgutil.iter_modules(commands.__path__))
    return [n for n in names if n.startswith(prefix) and not n.startswith("_")]


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="dsip", description="dsip-ros: signal-free intersections on ROS 2",
                    epilog="`dsip COMMAND --help` lists every option of a command")
    parser.add_argument("--version", action="version", version=f"dsip-ros {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True, parser_class=Parser)
    bench_modules = _modules("bench_")
    if bench_modules:
        bench = sub.add_parser("bench", help="benchmarks: speed, latency, quality, overheads")
        bench_sub = bench.add_subparsers(dest="target", metavar="TARGET", required=True)
        for name in bench_modules:
            importlib.import_module(f"dsip_ros.commands.{name}").register_bench(bench_sub)
    for name in _modules():
        if name.startswith("bench_"):
            continue
        importlib.import_module(f"dsip_ros.commands.{name}").register(sub)
    return parser


def _reset_interrupt_signals() -> None:
    """Ctrl-C and SIGTERM must reach the command whatever its parent left behind: a parent
    process may pass on SIGINT ignored or blocked (both are inherited across exec), and a ``dsip
    run`` that never sees its SIGINT cannot stop its children."""
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT, signal.SIGTERM})
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


EXIT_BROKEN_PIPE = 141      # 128 + SIGPIPE, what a shell reports for a C tool in the same place


def _silence_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's flush at exit does not fail again and print
    a traceback."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, fd)
    os.close(devnull)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    _reset_interrupt_signals()
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()          # a closed pipe shows here, inside the handler, not at exit
        return code
    except BrokenPipeError:
        # whoever read stdout stopped (``dsip movements A B | head``): not the command's failure
        _silence_stdout()
        return EXIT_BROKEN_PIPE
    except CliError as exc:
        print(f"dsip: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dsip: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    # Run the imported module's main, not this __main__ copy: verbs raise dsip_ros.cli.CliError,
    # which is a different class from __main__.CliError.
    from dsip_ros.cli import main as _main

    raise SystemExit(_main())
