"""Parsers of command-line option values and output helpers shared by the commands."""

from __future__ import annotations

import argparse

__all__ = ["float_list", "name_list", "print_listing"]


def float_list(text: str) -> tuple[float, ...]:
    """``"1, 2.5 3"`` → ``(1.0, 2.5, 3.0)``: numbers separated by commas and/or spaces; ``""`` → ``()``.

    Raises :class:`argparse.ArgumentTypeError` (so argparse reports it as a usage error naming the option) with the
    text that failed.
    """
    try:
        return tuple(float(v) for v in str(text).replace(",", " ").split())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None


def name_list(text: str) -> tuple[str, ...]:
    """``"a, b,,c"`` → ``("a", "b", "c")``: comma-separated names, blanks dropped."""
    return tuple(s.strip() for s in str(text).split(",") if s.strip())


def print_listing(items: dict[str, str]) -> int:
    """Print ``name  description`` lines, names padded to one width (``skinoptics phantoms``, ``gallery lesions``);
    returns the exit status 0."""
    width = max((len(k) for k in items), default=0)
    for name, desc in items.items():
        print(f"{name:<{width}}  {desc}")
    return 0
