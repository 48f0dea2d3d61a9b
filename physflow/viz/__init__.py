"""Looking at runs: the run-folder layout and an interactive viser viewer.

Modules (nothing heavy is imported here; viser loads only when a viewer starts):
    run_files         the run folder (results.json, scene.npz, flows/, sim.npz, robot.npz), load/write
    robot_trajectory  RobotTrajectory: executed joints, base pose, planned EE waypoints (robot.npz)
    scene_layers      the viewer's layers: point cloud, flow candidates, spring-mass object, robot
    viewer            RunViewer: the viser app with timeline, play/pause and layer toggles
    cli_view          ``physflow view RUN_DIR_OR_FILE [--port P]``
    headless_browser  headless Chromium over DevTools
    screenshot        a viewer page loaded, waited for and measured (``physflow view --screenshot``)
The spring-mass trajectory file (sim.npz) is ``physflow.sim.recording.SpringMassTrajectory``.
"""
