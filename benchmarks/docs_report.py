"""What the benchmark scripts share: the machine in words, and a table written into a docs page.

Imported by the scripts beside it (they run as ``python benchmarks/NAME.py``, so this folder is on
``sys.path``).
"""

from __future__ import annotations

import os
import platform
from pathlib import Path


def cpu_model() -> str:
    """The CPU's model name from ``/proc/cpuinfo`` (else what :mod:`platform` says, else ``?``)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def machine() -> str:
    """E.g. ``Linux x86_64, 2 cores (AMD EPYC), 24 GiB``."""
    mem = ""
    try:
        kib = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f", {kib / 2**20:.0f} GiB"
    except (OSError, ValueError, IndexError):
        pass
    return f"{platform.system()} {platform.machine()}, {os.cpu_count()} cores ({cpu_model()}){mem}"


def write_between_markers(page: Path, start: str, end: str, text: str, heading: str) -> None:
    """Put ``text`` between the ``start`` and ``end`` markers of ``page``; where the page has none,
    append a section ``heading`` holding them."""
    doc = page.read_text()
    block = f"{start}\n{text}{end}"
    if start in doc and end in doc:
        doc = doc[: doc.index(start)] + block + doc[doc.index(end) + len(end):]
    else:
        doc = doc.rstrip("\n") + f"\n\n## {heading}\n\n" + block + "\n"
    page.write_text(doc)
