"""The task runner: everything the ``physflow`` command runs.

The only package that combines ``physflow.flow``, ``physflow.plan`` and ``physflow.tasks``:
``config`` (TaskConfig from YAML), ``runner`` (one run: observe, flow, plan, execute, evaluate),
``observe`` (what the robot's camera and joints give the executors), ``oracle`` (the simulator
truths a run may read and the record of those it did), ``perception`` (the run's camera and its
answers about the scene: ``robot_camera``, ``self_mask``, ``targets``, ``goal_rules``,
``flow_request``), ``rigid`` and ``rope`` (the
executors wired to the env), ``plants`` (the env-facing TCP driver and the rope plant),
``joint_plan`` (a joint-space plan executed in the env), ``rope_video`` (the imagined rope
motions), ``outputs`` (run-folder files), ``evaluate`` (``physflow eval``), ``demo`` (the
simulator alone), ``custom`` (your own rigid object through the pipeline).
"""
