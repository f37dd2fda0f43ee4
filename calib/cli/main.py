"""The command line's entry point: parse, dispatch to a command, and map errors to exit statuses.

Exit status: 0 success, 1 calibration not successful (the status says why),
2 bad input or usage (one line on stderr, no traceback), 70 internal error.
With ``--json`` stdout holds exactly one JSON object per record; everything
else goes to stderr.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Sequence

from calib.core.errors import InputError

from .commands import COMMANDS, EXIT_INTERNAL, EXIT_USAGE
from .parser import build_parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``calib`` with ``argv`` (default: the process's arguments); the exit status."""
    from calib.core.progress import configure

    try:
        args = build_parser().parse_args(argv)
        configure(quiet=args.quiet, verbose=args.verbose)
        return COMMANDS[args.command](args)
    except InputError as exc:
        print(f"calib: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except OSError as exc:
        print(f"calib: error: {exc.strerror or exc}: {exc.filename or ''}".rstrip(": "), file=sys.stderr)
        return EXIT_USAGE
    except MemoryError:
        print("calib: error: out of memory: the capture is too large for this machine", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print("calib: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: say so in one line, traceback on request
        if os.environ.get("CALIB_DEBUG"):
            raise
        print(f"calib: internal error: {type(exc).__name__}: {exc} (set CALIB_DEBUG=1 for the traceback)",
              file=sys.stderr)
        return EXIT_INTERNAL


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
