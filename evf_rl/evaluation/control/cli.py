"""``evf-rl plan``: the arguments, derived from :class:`PlanSettings`, and the command."""

from __future__ import annotations

import argparse
import logging
from typing import Any

from evf_rl.evaluation.control.runner import run_control
from evf_rl.evaluation.control.settings import PlanSettings
from evf_rl.settings import add_arguments_from, settings_from_arguments

logger = logging.getLogger(__name__)

def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Adds the ``plan`` options to ``parser`` (used by ``evf-rl plan``): one per :class:`PlanSettings` field."""
    return add_arguments_from(parser, PlanSettings)


def main(args: argparse.Namespace) -> dict[str, Any]:
    """Runs :func:`run_control` from parsed :func:`add_arguments` options; returns its results."""
    results = run_control(settings_from_arguments(PlanSettings, args))
    logger.info("wrote %s", results["files"]["table"])
    return results
