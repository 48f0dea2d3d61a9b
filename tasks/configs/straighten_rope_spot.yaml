# Straighten a rope with Spot. Keys and defaults: physflow/run/config.py.
task: PhysflowStraightenRope-v1
robot: spot_arm
seed: 0
output_dir: out/runs
camera: {width: 640, height: 480}
flow:
  candidates: 2
  frame_count: 41
  fps: 16.0
  track_grid: 48
deformable:
  plant: volumetric  # the rope the scene simulates, perceived from three depth sensors (chain: its particles read)
  planner: mppi
  cost: correspondence
  num_samples: 32
  iterations: 3
  horizon: 4
  max_step: 0.05
  env_steps_per_mpc_step: 2
  extra_steps: 4
  max_steps: 40
  model_stiffness: 3000.0  # planning chain: at 1e3 it stretches 15-20 % when dragged (the env's rope ~1 %)
execution: {video: true, video_size: 256, video_every: 2, video_fps: 10.0}
