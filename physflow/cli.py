"""The ``physflow`` command."""

from __future__ import annotations

import argparse
import sys


def _demo(args) -> int:
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # no greeting or per-module load lines
    from physflow.demo_rope import main as demo

    s = demo(out_dir=args.out, frames=args.frames, device=args.device)
    print(f"rope: {s['particles']} particles, {s['springs']} springs; {s['frames']} frames at {s['fps']:.0f} fps "
          f"simulated in {s['sim_seconds']:.1f} s")
    print(f"dragged {s['rope_displacement_m']:.3f} m; lowest particle at z = {s['min_height_m'] * 1e3:.1f} mm")
    print(f"wrote {s['picture']}\nwrote {s['video']}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="physflow", description="Physics-centred manipulation from 3D object flow.")
    sub = ap.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="simulate the reference rope dragged across a table; write a picture and a video")
    demo.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    demo.add_argument("--frames", type=int, default=60, help="frames at 30 fps (default: 60)")
    demo.add_argument("--device", default="cpu", help='"cpu" or "cuda:N"')
    demo.set_defaults(func=_demo)
    return ap


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
