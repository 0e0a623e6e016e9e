"""Where the benchmarks put their figures: one JSON file per script in ``benchmarks/results/``.

Every file holds the figures the script printed, under ``"figures"``, and what they were measured
on: the date (UTC), the machine (processor, logical cores, load average at the end), Python, numpy
and numba, the package's commit and the script's arguments. A figure without its machine and date
means nothing on a shared VM whose speed moves with the other jobs on it, so the prose of the docs
cites these files instead of copying numbers into itself.

``--results-dir DIR`` (every script takes it) writes elsewhere; ``--no-results`` writes nothing.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import platform
import subprocess
import sys
from pathlib import Path
from typing import Any

RESULTS = Path(__file__).resolve().parent / "results"
#: The real TEDS experiment, read in place from ``../shared/data/teds`` beside the checkout.
EXPERIMENT = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "teds" / "experiment_ghx_formatted.csv"


def experiment_missing(path: Path = EXPERIMENT) -> bool:
    """True, with one line on stderr saying where the data comes from, when the TEDS experiment at
    ``path`` is not there (the scripts then exit with status 2)."""
    if path.exists():
        return False
    print(f"TEDS data not found at {path} (see ../shared/data/teds/README.md)", file=sys.stderr)
    return True


def floats(text: str) -> list[float]:
    """The numbers of a comma-separated command-line value (``"1e-6,1e-3"``)."""
    return [float(v) for v in text.split(",") if v.strip()]


def add_arguments(parser) -> None:
    """Add ``--results-dir`` and ``--no-results`` to an :class:`argparse.ArgumentParser`."""
    parser.add_argument("--results-dir", type=Path, default=RESULTS,
                        help="folder for the JSON figures (default: benchmarks/results)")
    parser.add_argument("--no-results", action="store_true", help="print the figures only, write no file")


def _commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=Path(__file__).parent,
                             capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    info: dict[str, Any] = {"platform": platform.platform(), "processor": platform.processor() or None,
                            "logical_cores": os.cpu_count(), "python": platform.python_version()}
    try:
        with open("/proc/cpuinfo") as f:
            names = [line.split(":", 1)[1].strip() for line in f if line.startswith("model name")]
        if names:
            info["processor"] = names[0]
    except OSError:
        pass
    if hasattr(os, "getloadavg"):
        info["load_average"] = list(os.getloadavg())
    for mod in ("numpy", "numba", "scipy"):
        m = sys.modules.get(mod)
        if m is not None:
            info[mod] = getattr(m, "__version__", None)
    return info


def write(name: str, figures: dict[str, Any], args=None, *, directory: Path | None = None) -> Path | None:
    """Write ``figures`` with their context to ``<directory>/<name>.json`` and return the path.

    ``args`` is the script's parsed :class:`argparse.Namespace` (its ``results_dir`` and
    ``no_results`` choose the folder or turn the file off; the rest is recorded).
    """
    options = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args or {}).items()
               if k not in ("results_dir", "no_results")} if args is not None else {}
    if args is not None and getattr(args, "no_results", False):
        return None
    directory = Path(directory or getattr(args, "results_dir", None) or RESULTS)
    directory.mkdir(parents=True, exist_ok=True)
    doc = {"benchmark": name,
           "date_utc": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ"),
           "commit": _commit(), "machine": machine(), "arguments": options, "figures": figures}
    path = directory / f"{name}.json"
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(doc, indent=2) + "\n")
    os.replace(tmp, path)
    print(f"figures written to {path}", file=sys.stderr)
    return path
