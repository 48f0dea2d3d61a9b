"""``physflow view RUN_DIR_OR_FILE [--port P]``: serve the interactive viewer of a run or a file.

``add_view_parser(subparsers)`` registers the sub-command on physflow's CLI, ``run_view(args)``
runs it; ``python -m physflow.viz.cli_view PATH`` works on its own. A missing or malformed input
prints one clear line to stderr and exits with code 2 before any server starts.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["add_view_parser", "run_view", "main"]

EXIT_BAD_INPUT = 2
DESCRIPTION = ("Serve the interactive 3D viewer (viser) of a run folder or of one .npz file, with a timeline, "
               "play/pause and layer toggles; or, with --screenshot, save a PNG of it from headless Chromium.")


def _configure(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    parser.add_argument("path", type=Path, help="a run folder (with results.json), or one .npz: a flow, a "
                                                "spring-mass trajectory/state, a robot trajectory or a scene cloud")
    parser.add_argument("--port", type=int, default=8080, help="TCP port (viser takes the next free one if busy)")
    parser.add_argument("--host", default="127.0.0.1", help="interface to bind; 0.0.0.0 to serve the network")
    parser.add_argument("--robot-meshes", choices=("visual", "collision"), default="visual",
                        help="draw the robot with its URDF's visual meshes or the lighter collision meshes")
    parser.add_argument("--no-shadows", action="store_true", help="no shadows (cheaper on software WebGL)")
    parser.add_argument("--screenshot", type=Path, default=None, metavar="PNG",
                        help="instead of serving: open the viewer in headless Chromium, save a PNG, exit")
    parser.add_argument("--time", type=float, default=None, metavar="SECONDS",
                        help="with --screenshot: the timeline position to show (default: the end)")
    parser.add_argument("--size", default="1280x800", help="with --screenshot: viewport WIDTHxHEIGHT [px]")
    parser.set_defaults(func=run_view)
    return parser


def add_view_parser(subparsers) -> argparse.ArgumentParser:
    """Add the ``view`` sub-command to an ``argparse`` sub-parsers object."""
    parser = subparsers.add_parser("view", help="interactive 3D viewer of a run (viser, in the browser)",
                                   description=DESCRIPTION)
    return _configure(parser)


def _fail(message: str) -> int:
    print(f"physflow view: error: {message}", file=sys.stderr)
    return EXIT_BAD_INPUT


def run_view(args: argparse.Namespace) -> int:
    """Load the input (errors: message + exit code 2), then serve until Ctrl-C or take a screenshot."""
    from .run_files import RunFormatError, load_view_input
    from .viewer import RunViewer, ViewerInputError

    if not 0 <= args.port <= 65535:
        return _fail(f"--port {args.port} is not a TCP port (0..65535)")
    try:
        record = load_view_input(args.path)
    except (RunFormatError, FileNotFoundError) as err:
        return _fail(str(err))
    if args.screenshot is not None:
        return _screenshot(record, args)
    try:
        viewer = RunViewer(record, host=args.host, port=args.port, robot_meshes=args.robot_meshes,
                           shadows=not args.no_shadows)
    except ViewerInputError as err:
        return _fail(str(err))
    except OSError as err:
        return _fail(f"could not serve on {args.host}:{args.port}: {err}")
    print(f"physflow view: {record.title} at {viewer.url}  (Ctrl-C to stop)", flush=True)
    viewer.run_forever()
    print("physflow view: stopped", flush=True)
    return 0


def _screenshot(record, args) -> int:
    import socket

    from .screenshot import inspect_viewer, save_png_atomic
    from .headless_browser import BrowserError
    from .viewer import TIMELINE_LABEL, RunViewer, ViewerInputError

    try:
        width, height = (int(v) for v in args.size.lower().split("x"))
    except ValueError:
        return _fail(f"--size {args.size!r}: expected WIDTHxHEIGHT, e.g. 1280x800")
    if args.screenshot.suffix.lower() != ".png":
        return _fail(f"--screenshot {args.screenshot}: expected a .png file name")
    with socket.socket() as sock:  # a free port, so a running viewer on --port is left alone
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    try:
        viewer = RunViewer(record, host="127.0.0.1", port=port, robot_meshes=args.robot_meshes,
                           shadows=not args.no_shadows)
    except ViewerInputError as err:
        return _fail(str(err))
    try:
        viewer.time_slider.value = record.duration if args.time is None else min(max(args.time, 0.0), record.duration)
        check = inspect_viewer(viewer.url, timeline_label=TIMELINE_LABEL, width=width, height=height, timeout=300)
    except BrowserError as err:
        return _fail(f"screenshot failed: {err}")
    finally:
        viewer.stop()
    save_png_atomic(args.screenshot, check.png)
    print(f"physflow view: wrote {args.screenshot} ({width}x{height}, scene covers "
          f"{100 * check.content_fraction:.1f} % of the canvas)")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = _configure(argparse.ArgumentParser(prog="python -m physflow.viz.cli_view",
                                                description=DESCRIPTION))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
