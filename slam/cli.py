"""The `slam` command line. Each command is a thin wrapper over a library function.

Commands live in ``slam/commands/<name>.py``, each with ``register(app)``; heavy libraries are
imported inside the command bodies so that ``slam --help`` stays instant.
"""

from __future__ import annotations

import importlib
import logging
import sys

import typer

from slam.errors import SlamError

COMMAND_MODULES = (
    "slam.commands.eval_traj",
    "slam.commands.datasets",
    "slam.commands.render",
    "slam.commands.odometry",
    "slam.commands.vpr",
    "slam.commands.train",
    "slam.commands.session",
)

app = typer.Typer(
    name="slam",
    help="Long-term SLAM with DeepSeqSLAM place recognition, any odometry and a GTSAM pose graph.",
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)

_STATE = {"debug": False}


@app.callback()
def _root(
    debug: bool = typer.Option(False, "--debug", help="Show tracebacks and debug logs."),
    verbose: bool = typer.Option(False, "--verbose", "-v", help="Info-level logs."),
) -> None:
    _STATE["debug"] = debug
    level = logging.DEBUG if debug else (logging.INFO if verbose else logging.WARNING)
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s")


def _register_commands() -> None:
    for mod in COMMAND_MODULES:
        importlib.import_module(mod).register(app)


_register_commands()


def main(argv: list[str] | None = None) -> int:
    """Entry point: SlamError (and bad input in general) becomes one line on stderr and exit 1."""
    args = sys.argv[1:] if argv is None else list(argv)
    debug = "--debug" in args
    try:
        rv = app(args=args, prog_name="slam", standalone_mode=False)
        # typer 0.29 turns Ctrl-C inside a command into Exit(130), which non-standalone mode
        # *returns* (the commands themselves return None)
        if isinstance(rv, int) and not isinstance(rv, bool) and rv:
            if rv == 130:
                print("slam: interrupted; finished stages are kept and the next run resumes", file=sys.stderr)
            return rv
    # typer 0.29 vendors click (typer._click): its exceptions derive from typer's, not click's.
    except typer.Exit as exc:
        return exc.exit_code
    except typer.Abort:
        print("slam: aborted", file=sys.stderr)
        return 130
    except typer.TyperException as exc:  # usage errors: missing argument, unknown option or command
        if debug:
            raise
        if type(exc).__name__ == "NoArgsIsHelpError":  # bare `slam`: the help is already printed
            return exc.exit_code
        ctx = getattr(exc, "ctx", None)
        where = ctx.command_path if ctx is not None else "slam"
        print(f"slam: error: {exc.format_message()} (see `{where} --help`)", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        print("slam: interrupted; finished stages are kept and the next run resumes", file=sys.stderr)
        return 130
    except SlamError as exc:
        if debug:
            raise
        print(f"slam: error: {exc}", file=sys.stderr)
        return 1
    except (OSError, ValueError) as exc:
        # Unexpected but user-facing (unreadable file, bad value): still one line, unless --debug.
        if debug:
            raise
        print(f"slam: error: {type(exc).__name__}: {exc} (run with --debug for the traceback)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
