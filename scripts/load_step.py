#!/usr/bin/env python3
"""Thin wrapper for a checkout: the same program as the installed console script `mrairc-load-step`
(mrairc_rt/clients/load_step.py, where the code and its --help live)."""

import sys

from mrairc_rt.clients.load_step import main

if __name__ == "__main__":
    sys.exit(main())
