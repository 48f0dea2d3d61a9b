"""The task runner: everything the ``physflow`` command runs.

The only package that combines ``physflow.flow``, ``physflow.plan`` and ``physflow.tasks``:
``config`` (TaskConfig from YAML), ``runner`` (one run: observe, flow, plan, execute, evaluate),
``folders`` (what a run may write and replace: run folders, ``--force``, partial folders),
``observe`` (what the robot's camera and joints give the executors), ``oracle`` (the simulator
truths a run may read and the record of those it did), ``perception`` (the run's camera and its
answers about the scene: ``robot_camera``, ``self_mask``, ``targets``, ``goal_rules``,
``flow_request``), ``look_pose`` (the arm out of the camera's view before the first look),
``rigid`` and ``rope`` (the
executors wired to the env), ``plants`` (the env-facing TCP driver and the rope plant),
``rope_sensing`` (the volumetric rope's state from three depth sensors, for the rope plant),
``joint_plan`` (a joint-space plan executed in the env), ``rope_video`` (the imagined rope
motions), ``flow_sources`` (the NovaFlow server or artifact folder as the video source, and the
configured selector), ``outputs`` (run-folder files), ``evaluate`` (``physflow eval``, with
``eval_trials``: trial identity and resume, ``eval_sweep``: ``--set`` grids, ``eval_tables``:
summary files, ``eval_progress``: the bar, ``eval_folders``: run folders on disk, ``eval_ray``:
trials as Ray tasks), ``demo`` (the simulator alone), ``custom`` (your own rigid object through
the pipeline).
"""
