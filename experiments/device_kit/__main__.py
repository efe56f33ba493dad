"""``python -m experiments.device_kit pack|run``."""

import sys

from experiments.device_kit.cli import main

# The guard keeps the spawned workers, which import this module as __mp_main__, from running
# the command again; the jobs' functions live in the package's modules, which they unpickle by
# those modules' names.
if __name__ == "__main__":
    sys.exit(main())
