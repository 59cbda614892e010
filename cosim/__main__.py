"""``python -m cosim``: see :mod:`cosim.cli`."""

import sys

try:
    from cosim.cli import main
except KeyboardInterrupt:   # Ctrl-C while the modules load: one line and 130, as later on
    from cosim.defaults import EXIT_INTERRUPTED

    print("error: interrupted", file=sys.stderr)
    sys.exit(EXIT_INTERRUPTED)

if __name__ == "__main__":
    sys.exit(main())
