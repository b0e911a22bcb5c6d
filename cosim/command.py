"""The ``cosim`` console script. Its modules take a second or two to import (numpy, scipy,
pyarrow, ...); a Ctrl-C or SIGTERM in that time ends the command with one line and its exit
status (130, 143), not a traceback from inside an import: nothing has been done yet."""

import os
import signal
import sys


def _stopped_while_starting(signum, frame):
    os.write(2, f"cosim: interrupted by {signal.Signals(signum).name} while starting; "
                "nothing was done\n".encode())
    os._exit(128 + signum)


def main():
    old = {s: signal.signal(s, _stopped_while_starting) for s in (signal.SIGINT, signal.SIGTERM)
           if signal.getsignal(s) is not signal.SIG_IGN}  # an ignored signal stays ignored
    from cosim.cli import main as cli_main

    for s, handler in old.items():
        signal.signal(s, handler)
    status = cli_main()
    for s in old:  # the work is done (and said so): a signal now would only lose the status
        signal.signal(s, signal.SIG_IGN)
    return status


if __name__ == "__main__":
    sys.exit(main())
