# Lay the rope into a U with the Panda. Keys and defaults: physflow/run/config.py.
task: PhysflowRopeToShape-v1
robot: panda
seed: 0
output_dir: out/runs
goal: {shape: U}  # or S: its laying loses its tracks (README, "RopeToShape")
camera: {width: 640, height: 480}
flow:
  candidates: 2
  frame_count: 81  # a 5 s laying: at 41 (2.5 s) the tracks on the strand sliding through the fold were lost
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
  max_steps: 60  # the 5 s flow is 50 MPC steps of 0.1 s, then extra_steps
  model_stiffness: 3000.0  # planning chain: at 1e3 it stretches 15-20 % when dragged (the env's rope ~1 %)
execution: {video: true, video_size: 256, video_every: 2, video_fps: 10.0}
