# water the plant with the spot. Keys and defaults: physflow/run/config.py.
task: PhysflowWaterPlant-v1
robot: spot_arm
seed: 0
output_dir: out/runs
camera: {width: 640, height: 480}
flow:
  candidates: 3
  implausible: [wrong_way]
  frame_count: 61
  fps: 24.0
  track_grid: 32
rigid:
  side_grasp_fallback: true   # a top grip's 100 deg pour pose can be out of the arm's reach
  more_grasps_fallback: true  # from the stowed arm's look pose none of the first grasps may give a plan
  settle_steps: 10
  release_at_end: false
execution: {video: true, video_size: 256, video_every: 2, video_fps: 10.0}
