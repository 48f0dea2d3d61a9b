# Fold the towel in half with the Panda. Keys and defaults: physflow/run/config.py.
task: PhysflowFoldCloth-v1
robot: panda
seed: 0
output_dir: out/runs
camera: {width: 640, height: 480}
flow:
  candidates: 2
  frame_count: 65  # a 4 s fold: the edge lifted over the fold line along an arc, laid down, let go, at rest
  fps: 16.0
  track_grid: 48
  min_visible: 0.2  # the moving half turns its back to the camera halfway: its tracks end there
deformable:
  planner: mppi
  cost: correspondence
  num_samples: 32
  iterations: 3
  horizon: 4
  max_step: 0.05
  env_steps_per_mpc_step: 2
  extra_steps: 4
  max_steps: 44  # the 4 s flow is 40 MPC steps of 0.1 s, then extra_steps
  model_stiffness: 3000.0  # the planning twin's stretch springs (its bending ones SHEET_BEND of it)
  model_dt: 0.00025  # its substep
execution: {video: true, video_size: 256, video_every: 2, video_fps: 10.0}
