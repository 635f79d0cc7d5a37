"""The bundle's entry point: the ``mocapsearch`` command, as the console script runs it."""

import multiprocessing
import sys

from mocapsearch.core.cli import main

if __name__ == "__main__":
    # Indexing from the window uses forkserver/spawn worker processes; in a frozen program
    # those start the bundle's own executable, which must hand over to multiprocessing here.
    multiprocessing.freeze_support()
    sys.exit(main())
