"""A README figure from a ``physflow run`` folder: its selected flow candidate, then the first,
middle and last frame of its execution video, side by side (two thirds size, 128 colours)::

    python benchmarks/run_strip.py out/eval_plush_panda/runs/PlushToBin_panda_8abcc0a9_seed100 \\
        docs/images/plush_to_bin_panda.png
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def strip(run: Path, dest: Path) -> dict:
    """Write the figure of ``run`` to ``dest``; returns the run's ``results.json``."""
    import imageio.v3 as iio
    from PIL import Image

    results = json.loads((run / "results.json").read_text())
    flow = Image.open(run / "images" / f"candidate_{results['selection']['choice']}.png").convert("RGB")
    frames = iio.imread(run / "video.mp4")
    h = flow.height
    tiles = [flow] + [Image.fromarray(frames[i]).resize((h, h)) for i in (0, len(frames) // 2, len(frames) - 1)]
    out = Image.new("RGB", (sum(t.width for t in tiles), h))
    x = 0
    for tile in tiles:
        out.paste(tile, (x, 0))
        x += tile.width
    out.resize((out.width * 2 // 3, out.height * 2 // 3)).quantize(colors=128).save(dest, optimize=True)
    return results


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", type=Path, help="a run folder (results.json, images/, video.mp4)")
    p.add_argument("dest", type=Path, help="the PNG to write")
    args = p.parse_args()
    if not (args.run / "results.json").is_file() or not (args.run / "video.mp4").is_file():
        raise SystemExit(f"run_strip: {args.run} has no results.json and video.mp4 (a run with execution.video)")
    r = strip(args.run, args.dest)
    print(f"{args.dest}: success={r['success']} metrics={r['metrics']}")


if __name__ == "__main__":
    main()
