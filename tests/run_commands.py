"""Runs ``s2p-gym`` command lines one after another in one process: under ``torchrun``, every
multi-rank scenario of tests/test_distributed.py in a single launch, which pays the ranks'
start-up once and shows that commands in one process share its process group. Each argument
is one command line as a JSON list; a failing command stops the run with its exit status."""

import json
import sys

from s2p_gym.cli import main

if __name__ == "__main__":
    for command in sys.argv[1:]:
        status = main(json.loads(command))
        if status:
            sys.exit(status)
