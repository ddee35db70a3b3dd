"""The ``quadnav`` subcommands, one module each, and the argument types they share."""

from __future__ import annotations

import argparse


def seed_argument(text: str) -> int:
    """argparse type of a random seed: an integer >= 0 (numpy's generators take no other)."""
    try:
        seed = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}") from None
    if seed < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {seed}")
    return seed
