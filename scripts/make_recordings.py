#!/usr/bin/env python3
"""Regenerate the bundled recording: same as ``ar-relight make-recordings [ARGS]``."""

import sys

from ar_relight.cli import main

if __name__ == "__main__":
    sys.exit(main(["make-recordings", *sys.argv[1:]]))
