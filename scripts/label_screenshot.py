"""A screenshot of the labelling screen: runs ``navsafe label`` in a real pseudo-terminal on a
queue, types the given keys, and draws what the terminal showed as a PNG (for docs/curation.md).

Usage::

    .venv/bin/python scripts/label_screenshot.py --db cur/queue.db --data-root W --keys 1 --out docs/img/curation/label_screen.png

The queue is changed by the keys like in any session (use a copy).
"""

from __future__ import annotations

import argparse
import os
import pty
import re
import select
import sys
import time
from pathlib import Path

ANSI = re.compile(r"\x1b\[[0-9;?]*[A-Za-z]|\x1b\][^\x07]*\x07|\x1b_G[^\x1b]*\x1b\\")


def capture(argv: list[str], keys: str, columns: int = 110, settle_s: float = 4.0) -> str:
    pid, fd = pty.fork()
    if pid == 0:
        os.environ.update({"COLUMNS": str(columns), "LINES": "60", "TERM": "xterm"})
        os.execvp(argv[0], argv)
    out = b""

    def drain(wait_s: float) -> None:
        nonlocal out
        end = time.time() + wait_s
        while time.time() < end:
            r, _, _ = select.select([fd], [], [], 0.1)
            if r:
                try:
                    out += os.read(fd, 65536)
                except OSError:
                    return

    drain(settle_s)
    for key in keys:
        os.write(fd, key.encode())
        drain(settle_s)
    os.write(fd, b"q")
    drain(2.0)
    try:
        os.waitpid(pid, 0)
    except ChildProcessError:
        pass
    return ANSI.sub("", out.decode(errors="replace")).replace("\r", "")


def draw(text: str, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from navsafe.render.figures import save_figure

    lines = text.rstrip("\n").splitlines()
    width = max(len(line) for line in lines)
    fig = plt.figure(figsize=(0.085 * width + 0.6, 0.19 * len(lines) + 0.6), dpi=110)
    fig.patch.set_facecolor("#1e1e1e")
    fig.text(0.01, 0.99, "\n".join(lines), family="monospace", fontsize=9, color="#e6e6e6", va="top", ha="left")
    return save_figure(plt, fig, out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--db", type=Path, required=True)
    ap.add_argument("--data-root", type=Path, required=True)
    ap.add_argument("--curator", default="alice")
    ap.add_argument("--keys", default="", help="Keys typed before q (each one screen).")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--first-screen", action="store_true", help="Draw only the first screen.")
    args = ap.parse_args()
    navsafe = str(Path(sys.executable).with_name("navsafe"))
    text = capture([navsafe, "label", "--db", str(args.db), "--curator", args.curator, "--data-root",
                    str(args.data_root)], args.keys)
    screens = [s for s in re.split(r"(?=──── navsafe label)", text) if s.strip()]
    shown = screens[0] if args.first_screen else "".join(screens[:2])
    print(draw(shown, args.out))


if __name__ == "__main__":
    main()
