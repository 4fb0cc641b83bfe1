"""``python -m evf_rl.reproduce SPEC [--dry-run] [--only STEP] [--retrain] [--ship] [--root DIR]``."""

from __future__ import annotations

import argparse
import sys

from evf_rl.reproduce.runner import add_arguments, main, settings_from_namespace

if __name__ == "__main__":
    parser = add_arguments(argparse.ArgumentParser(prog="python -m evf_rl.reproduce",
                                                   description="run what a study's spec is missing, in order"))
    sys.exit(main(settings_from_namespace(parser.parse_args())))
