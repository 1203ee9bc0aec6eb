"""``python -m harvest_camera`` = ``harvest run camera``."""

import sys

from harvest_core.cli import main

if __name__ == "__main__":
    sys.exit(main(["run", "camera", *sys.argv[1:]]))
