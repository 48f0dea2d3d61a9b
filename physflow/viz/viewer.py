"""``RunViewer``: a viser app that shows one run (or one bare file) with a timeline.

Everything that can fail on bad input (reading files, loading the URDF, matching joint names)
happens before the server starts, so a bad run never opens a port.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from .run_files import RunRecord, candidate_captions, flow_layer_labels
from .scene_layers import CloudLayer, FlowLayer, RobotLayer, SpringMassLayer, joint_column_map, load_robot_urdf

__all__ = ["RunViewer", "TIMELINE_LABEL", "ViewerInputError", "summary_markdown"]

TIMELINE_LABEL = "Time [s]"
_PLAY_TICK = 1.0 / 30.0  # [s] wall-clock interval of the playback thread


class ViewerInputError(ValueError):
    """The record cannot be shown (its robot URDF is missing or does not match the joints)."""


def _scene_bounds(record: RunRecord) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned (lo, hi) corners [m] of what the camera should frame: the manipulated object
    (flows, particles; else the scene cloud) and the robot's base, or the robot's base and
    waypoints alone; a 1 m box at the origin if nothing."""
    chunks = [flow.points[flow.visible] for flow in record.flows]
    if record.sim is not None:
        chunks.append(record.sim.particle_q.reshape(-1, 3))
    if record.scene is not None and not chunks:
        chunks.append(record.scene.points)
    if record.robot is not None and chunks:  # frame the robot's base too, with the arm's height
        base = record.robot.base_pose[:3, 3]
        chunks.append(np.stack([base, base + [0.0, 0.0, 0.6]]))
    elif record.robot is not None:
        chunks.append(record.robot.base_pose[None, :3, 3])
        chunks.append(record.robot.ee_waypoints[:, :3, 3])
    pts = np.concatenate([c.reshape(-1, 3) for c in chunks]) if chunks else np.zeros((0, 3))
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        return np.full(3, -0.5), np.full(3, 0.5)
    return pts.min(axis=0), pts.max(axis=0)


def summary_markdown(record: RunRecord) -> str:
    """The panel's text: what the record holds, each flow candidate's verdict, and the run's
    scalar results (each fact once: the robot's line already names it)."""
    r = record
    lines = [f"**{r.title}**", "", f"`{r.source}`", ""]
    if r.scene is not None:
        lines.append(f"- point cloud: {len(r.scene.points)} points")
    if r.flows:
        sel = "none" if r.selected_flow is None else str(r.selected_flow)
        lines.append(f"- flows: {len(r.flows)} candidates, selected {sel}")
    lines += [f"  - {' / '.join(caption)}" for caption in candidate_captions(r.results)]
    if r.sim is not None:
        lines.append(f"- spring-mass: {r.sim.particle_count} particles, {r.sim.spring_count} springs, "
                     f"{r.sim.frame_count} frames")
    shown = {"layout_version", "task", "selected_flow"}
    if r.robot is not None:
        lines.append(f"- robot: {r.robot.robot_name}, {r.robot.frame_count} frames, "
                     f"{len(r.robot.ee_waypoints)} EE waypoints")
        shown.add("robot")
    scalars = [(k, v) for k, v in sorted(r.results.items())
               if isinstance(v, (str, int, float, bool)) and k not in shown]
    lines += [f"- {k}: {v}" for k, v in scalars[:12]]
    return "\n".join(lines)


class RunViewer:
    """Serve ``record`` on http://HOST:PORT with layer toggles, a timeline slider and play/pause.

    Args:
        record: what to show (``physflow.viz.run_files.load_view_input``).
        host: interface to bind (default localhost only).
        port: TCP port; viser moves to the next free one if taken (see ``url``).
        verbose: let viser print its own banner.
        robot_meshes: "visual" (the URDF's visual meshes) or "collision" (its simpler collision
            meshes: much cheaper for software rendering, e.g. headless Chromium).
        shadows: let the default lights cast shadows (off: cheaper to render).
    """

    def __init__(self, record: RunRecord, *, host: str = "127.0.0.1", port: int = 8080, verbose: bool = False,
                 robot_meshes: str = "visual", shadows: bool = True):
        self.record = record
        self.robot_meshes = robot_meshes
        self.shadows = bool(shadows)
        urdf = None
        if record.robot is not None:
            try:
                urdf = load_robot_urdf(record.robot, record.robot_folder, robot_meshes)
                joint_column_map(urdf, record.robot.joint_names)
            except ValueError as err:
                raise ViewerInputError(f"{record.source}: {err}") from None

        import viser

        self.server = viser.ViserServer(host=host, port=port, label=f"physflow: {record.title}", verbose=verbose)
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._stopped = False
        self.layers: dict[str, object] = {}
        try:
            self._build_scene(urdf)
            self._build_gui()
            self.set_time(0.0)
        except BaseException:
            self.server.stop()
            raise
        self._player = threading.Thread(target=self._play_loop, name="physflow-viewer-playback", daemon=True)
        self._player.start()

    # -- scene -------------------------------------------------------------------------------
    def _build_scene(self, urdf) -> None:
        r = self.record
        scene = self.server.scene
        lo, hi = _scene_bounds(r)
        centre, size = 0.5 * (lo + hi), float(max(np.max(hi - lo), 0.5))
        scene.configure_default_lights(True, cast_shadow=self.shadows)
        extent = float(np.ceil(3.0 * size * 10) / 10)
        scene.add_grid("/ground", width=extent, height=extent, cell_size=0.1, section_size=0.5,
                       cell_color=(215, 215, 215), section_color=(170, 170, 170),
                       position=(float(centre[0]), float(centre[1]), 0.0))
        centre[2] = lo[2] + 0.3 * (hi[2] - lo[2])  # aim low: the object lies on the table
        self.server.initial_camera.look_at = centre
        # From the front (-y), a little to the right and above: a robot at -x stands on the left.
        self.server.initial_camera.position = centre + size * np.array([0.35, -1.05, 0.55])
        if r.scene is not None:
            self.layers["Point cloud"] = CloudLayer(self.server, r.scene)
        for i, (flow, label) in enumerate(zip(r.flows, flow_layer_labels(r))):
            selected = i == r.selected_flow
            self.layers[label] = FlowLayer(self.server, flow, name=f"/flows/candidate_{i:02d}", selected=selected)
        if r.sim is not None:
            self.layers["Spring-mass"] = SpringMassLayer(self.server, r.sim)
        if r.robot is not None:
            robot = RobotLayer(self.server, r.robot, urdf, meshes=self.robot_meshes)
            self.layers["Robot"] = robot
            self._waypoints = robot.waypoint_root

    # -- GUI ---------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        r = self.record
        gui.configure_theme(control_width="medium", show_share_button=False)
        gui.main_panel.dock_right()  # a docked panel takes its own strip instead of covering the scene
        gui.add_markdown(self._summary_markdown())
        self.duration = float(r.duration)
        step = 1.0 / r.max_fps
        with gui.add_folder("Timeline"):
            self.time_slider = gui.add_slider(TIMELINE_LABEL, min=0.0, max=round(self.duration, 6),
                                              step=step, initial_value=0.0)
            self.play_button = gui.add_button("Play", disabled=self.duration == 0.0)
            self.loop_checkbox = gui.add_checkbox("Loop", initial_value=True)
            self.speed_slider = gui.add_slider("Speed", min=0.1, max=2.0, step=0.1, initial_value=1.0)
        self.playing = False

        @self.time_slider.on_update
        def _(_event) -> None:
            self.set_time(self.time_slider.value)

        @self.play_button.on_click
        def _(_event) -> None:
            self.pause() if self.playing else self.play()

        with gui.add_folder("Layers"):
            self.layer_checkboxes = {}
            for label, layer in self.layers.items():
                self.layer_checkboxes[label] = self._toggle(label, layer)
            if r.robot is not None and len(r.robot.ee_waypoints):
                self.layer_checkboxes["EE waypoints"] = self._toggle("EE waypoints", self._waypoints)

    def _toggle(self, label: str, target):
        box = self.server.gui.add_checkbox(label, initial_value=True)

        @box.on_update
        def _(_event) -> None:
            target.visible = box.value

        return box

    def _summary_markdown(self) -> str:
        return summary_markdown(self.record)

    # -- time --------------------------------------------------------------------------------
    @property
    def url(self) -> str:
        """The address to open in a browser."""
        host = self.server.get_host()
        return f"http://{'localhost' if host in ('0.0.0.0', '') else host}:{self.server.get_port()}"

    def set_time(self, t: float) -> None:
        """Show every layer at time ``t`` [s] (clamped to [0, duration])."""
        t = float(min(max(t, 0.0), self.record.duration))
        with self._lock:
            self.time = t
            for layer in self.layers.values():
                layer.set_time(t)

    def play(self) -> None:
        """Start playback from the slider's time (from 0 if it is at the end)."""
        if self.duration == 0.0:
            return
        if self.time_slider.value >= self.duration:
            self.time_slider.value = 0.0
        self.playing = True
        self.play_button.label = "Pause"

    def pause(self) -> None:
        self.playing = False
        self.play_button.label = "Play"

    def _play_loop(self) -> None:
        last = time.monotonic()
        while not self._stop.wait(_PLAY_TICK):
            now = time.monotonic()
            elapsed, last = now - last, now
            if not self.playing:
                continue
            t = self.time_slider.value + elapsed * self.speed_slider.value
            if t > self.duration:
                if self.loop_checkbox.value:
                    t = 0.0
                else:
                    t = self.duration
                    self.pause()
            self.time_slider.value = t

    # -- lifecycle ---------------------------------------------------------------------------
    def stop(self) -> None:
        """Stop playback and the server (frees the port); calling it again does nothing."""
        self._stop.set()
        if self._player.is_alive():
            self._player.join(timeout=2.0)
        if not self._stopped:
            self._stopped = True
            self.server.stop()

    def run_forever(self) -> None:
        """Block until Ctrl-C or SIGTERM (or ``stop()`` from another thread), then stop."""
        import signal

        previous = None
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGTERM, lambda *_: self._stop.set())
        try:
            while not self._stop.wait(0.5):
                pass
        except KeyboardInterrupt:
            pass
        finally:
            self.stop()
            if previous is not None:
                signal.signal(signal.SIGTERM, previous)
