# hang the mug on the rack with the panda. Keys and defaults: physflow/run/config.py.
task: PhysflowHangMug-v1
robot: panda
seed: 0
output_dir: out/runs
camera: {width: 640, height: 480}
flow:
  candidates: 3
  implausible: [wrong_way]
  frame_count: 81
  fps: 32.0
  track_grid: 48
  min_visible: 0.3
  reseed: 0.5
  track_mask_motion: true
rigid:
  more_grasps_fallback: true
execution: {video: true, video_size: 256, video_every: 2, video_fps: 10.0}
