"""Where the experiments read and write by default: beside the project checkout when there is one.

An installed package has no checkout: its figures then go to ``figures/`` in the working directory and the real
datasets must be given (``--data``).
"""

from __future__ import annotations

from pathlib import Path


def checkout_root() -> Path | None:
    """The project checkout this package runs from (``station/`` beside ``pyproject.toml`` and ``benchmarks/``),
    or None when the package is installed elsewhere."""
    root = Path(__file__).resolve().parents[2]
    if (root / "pyproject.toml").is_file() and (root / "benchmarks").is_dir():
        return root
    return None


def default_data_dir() -> Path | None:
    """``../shared/data`` beside the checkout (the ETH recordings), None without a checkout."""
    root = checkout_root()
    return None if root is None else root / ".." / "shared" / "data"


def default_figures_dir() -> Path:
    """``docs/figures`` of the checkout, else ``figures`` in the working directory."""
    root = checkout_root()
    return Path("figures") if root is None else root / "docs" / "figures"
