# open the drawer with the panda. Keys and defaults: physflow/run/config.py.
task: PhysflowOpenDrawer-v1
robot: panda
seed: 0
output_dir: out/runs
camera: {width: 320, height: 240}
flow:
  candidates: 3
  implausible: [wrong_way]
  frame_count: 31
  fps: 12.0
  track_grid: 24
# more grasps drawn where none of the first gives a plan: only those from the front across the handle's bar are kept
rigid: {more_grasps_fallback: true}
execution: {video: true, video_size: 256, video_every: 2, video_fps: 10.0}
