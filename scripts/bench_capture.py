"""Run ``ar-relight bench capture`` (probe sequence → 256 x 128 map, per stage, with error)."""

import sys

from ar_relight.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "capture", *sys.argv[1:]]))
