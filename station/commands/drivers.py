"""``station drivers``: every driver in the registry, whether it is available here and why not."""

from __future__ import annotations

import argparse
import json
from typing import Any


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print the list as JSON")


def run(args: argparse.Namespace) -> int:
    from drivers import registry

    rows: list[dict[str, Any]] = []
    for entry in registry.entries():
        ok, reason = registry.availability(entry.name)
        rows.append({"name": entry.name, "available": ok, "reason": reason, "summary": entry.summary})
    if args.json:
        print(json.dumps(rows, indent=1))
        return 0
    width = max(len(r["name"]) for r in rows) if rows else 4
    for r in rows:
        state = "available" if r["available"] else "UNAVAILABLE"
        print(f"{r['name']:<{width}}  {state:<11}  {r['summary']}")
        if not r["available"]:
            print(f"{'':<{width}}  {'':<11}  why: {r['reason']}")
    return 0
