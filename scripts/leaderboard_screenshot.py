"""Draw docs/img/leaderboard/report_screenshot.png (1400 px wide) and report_screenshot_500.png
(500 px, headless Chromium's narrowest window; the browser test checks 390 px in a frame): the
HTML report of the test helper's board (a tiny synthetic world, the human and constant-velocity
agents, a hand-made 3-seed entry and a stale one), screenshotted in headless Chromium.

Run from the repository root: ``.venv/bin/python scripts/leaderboard_screenshot.py [--keep DIR]``.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from leaderboard.board import load_board  # noqa: E402
from leaderboard.report import build_report, write_report  # noqa: E402
from tests.test_leaderboard_html_browser import chromium  # noqa: E402
from tests.test_leaderboard_report import make_world, world_board  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "img" / "leaderboard" / "report_screenshot.png")
    ap.add_argument("--keep", type=Path, default=None, help="also copy the report folder here")
    ap.add_argument("--height", type=int, default=2800)
    args = ap.parse_args()
    browser = next((shutil.which(b) for b in ("chromium", "chromium-browser", "google-chrome") if shutil.which(b)), None)
    if browser is None:
        sys.exit("no Chromium on PATH (apt-get install chromium)")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        world, runs = make_world(root)
        board = load_board(world_board(root / "board", world, runs))
        paths = write_report(build_report(board), root / "report", gallery_k=1)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        for width, out in ((1400, args.out), (500, args.out.with_name(args.out.stem + "_500.png"))):
            run = chromium(browser, paths["html"].as_uri(), f"--screenshot={out}",
                           f"--window-size={width},{args.height}", "--hide-scrollbars", tmp=root)
            if run.returncode != 0 or not out.is_file():
                sys.exit(run.stderr[-2000:])
            print(out)
        if args.keep:
            shutil.copytree(root / "report", args.keep, dirs_exist_ok=True)


if __name__ == "__main__":
    main()
